"""Seed 2's acceptance, in process (the same core objects the nodes run): the SCBF
supervisor keeps h_min ≥ 0 where the same head trajectory drives it below zero
without the QP, the main task is not perturbed, the tank and the gains stay valid."""
from __future__ import annotations

import re

import numpy as np
import pytest

from robot_impedance.experiments import seed2, seed2_heads, seed2_report

pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope='module')
def traces():
    return {v: seed2.run_inprocess(v) for v in seed2.VARIANTS}


def test_supervisor_keeps_the_barrier_nonnegative_and_does_work(traces):
    c = seed2_report.checks(traces, traces['ns_qp']['delta'])
    assert c['h_min_with_qp_nonnegative_every_tick'], c
    assert c['h_min_without_qp_goes_negative'], c      # the supervisor is shown to do work
    m = seed2_report.metrics(traces['ns_qp'])
    assert m['constraint_active_interval_s'] is not None and m['active_ticks'] > 100
    assert not m['shutdown']


def test_main_task_unperturbed_and_passivity_kept(traces):
    c = seed2_report.checks(traces, traces['ns_qp']['delta'])
    assert c['pose_error_difference_max_mm'] < 1.0, c
    assert c['pose_error_difference_max_rad'] < 0.01, c
    assert c['tank_never_below_delta'] and c['gains_positive_always'], c
    assert c['both_ns_variants_below_no_ns_at_end'], c
    # The QP varied the gains: stiffness lowered and/or damping raised while active.
    qp = traces['ns_qp']
    assert qp['k_n'].min() < 10.0 - 1.0 or qp['d_n'].max() > 4.0 + 1.0


@pytest.mark.long
def test_random_head_set_subset():
    """A subset of the seeded random head set (seed2_heads.run_one, independent runs): every run
    completes with finite numbers, reports its table row, and no contact happens while
    the robot's closest point moves toward the head."""
    from robot_impedance.sim.head_trajectory import HEAD_PATH_KINDS
    results = [seed2_heads.run_one(i) for i in range(len(HEAD_PATH_KINDS))]
    assert {r['kind'] for r in results} == set(HEAD_PATH_KINDS)
    for r in results:
        assert np.isfinite(r['h_min']) and np.isfinite(r['clearance_min_m'])
        assert r['contact_toward_ticks'] == 0
    assert len(seed2_heads.heads_table(results)) >= 3


def test_random_head_paths_are_seeded_and_independent():
    from robot_impedance.sim.head_trajectory import random_head_path
    targets = {'a': np.array((0.0, 0.0, 0.5)), 'b': np.array((0.3, 0.0, 0.4))}
    A, B = np.array((0.3, 0.0, 0.5)), np.array((0.4, 0.0, 0.4))
    speeds = []
    for i in range(200):
        t1, d1 = random_head_path(7, i, targets, A, B)
        t2, d2 = random_head_path(7, i, targets, A, B)
        assert d1 == d2 and np.array_equal(t1.positions, t2.positions)
        assert 0.1 <= d1['speed'] <= 1.6
        assert t1.max_speed() <= d1['speed'] * (1 + 1e-9)
        speeds.append(d1['speed'])
    assert max(speeds) > 1.4 and min(speeds) < 0.2


@pytest.fixture(scope='module')
def paper():
    return {v: seed2.run_inprocess(v, 'paper') for v in ('ns', 'ns_qp')}


def test_paper_experiment_like_table_1(paper):
    """The seed's experiment: the head walks toward the elbow at 0.5 m/s while the tool
    moves. With the QP h ≥ 0 (without it h < 0), the constraint activates during the
    approach and the gains vary, no shutdown, D_min beyond the safety distance and a
    finite TTC at the highest-risk instant (Table I measured as the paper does), the
    main task unperturbed."""
    qp = seed2_report.metrics(paper['ns_qp'])
    assert qp['h_min_min'] >= 0.0 and seed2_report.metrics(paper['ns'])['h_min_min'] < 0.0
    iv = qp['constraint_active_interval_s']
    assert iv is not None and 1.0 < iv[0] < 2.1       # while the head approaches (0.8-2.06 s)
    assert qp['k_total_max'] > 10.5 or qp['k_total_min'] < 9.5
    assert not qp['shutdown']
    assert qp['D_min_m'] > 0.14 and 0.05 < qp['TTC_s'] < 2.0
    de = paper['ns_qp']['e'] - paper['ns']['e']
    assert 1e3 * np.linalg.norm(de[:, :3], axis=1).max() < 1.0 and np.linalg.norm(de[:, 3:], axis=1).max() < 0.01


@pytest.mark.long
def test_paper_experiment_through_ros_equals_in_process_under_cpu_load(tmp_path):
    """The paper's experiment, NS + QP, through ROS (every node a process, lockstep)
    beside two CPU-hog processes: the same joint trajectory and supervisor record as in
    process (the head sampled by sim time: load cannot create gaps), no shutdown."""
    from rosutil import cpu_hogs
    from robot_impedance.model.robots import load_robot
    from robot_impedance.experiments.scenario import run
    with cpu_hogs(2):
        s = run('seed2_paper_ns_qp', out=tmp_path / 'ros', duration=2.5, quiet=True, report=False)
    assert s['ok'], s
    ros = seed2_report.ros_trace(tmp_path / 'ros' / 'bag', load_robot('panda').joint_names)
    ip = seed2.run_inprocess('ns_qp', 'paper', duration=2.5)
    n = min(len(ros['t']), len(ip['t']))
    assert n >= 2400
    assert np.array_equal(np.round(ros['t'][:n] * 1e9), np.round(ip['t'][:n] * 1e9))
    assert np.abs(ros['q'][:n] - ip['q'][:n]).max() < 1e-9
    h_ros, h_ip = ros['h_min'][:n], ip['h_min'][:n]
    ok = np.isfinite(h_ros)
    assert ok.mean() > 0.99 and np.abs(h_ros[ok] - h_ip[ok]).max() < 1e-9
    assert not ros['shutdown'][:n].any()


def test_claims_rows_from_a_report():
    """seed2_report.claims: one row per claim (claim, paper, ours, verdict) from main()'s report
    shape, ROS preferred over in process; the verdict follows the numbers."""
    qp = {'h_min_min': 0.01, 'D_min_m': 0.24, 'TTC_s': 0.5, 'constraint_active_interval_s': [1.8, 2.0],
          'feasible_while_active_s': 0.13, 'shutdown': False}
    chk = {'h_min_without_qp_min': -0.04, 'h_min_without_qp_goes_negative': True, 'pose_error_difference_max_mm': 0.01,
           'tank_min_J': 1.0, 'tank_never_below_delta': True}
    bad = dict(qp, h_min_min=-0.1, shutdown=True)
    rep = {'paper': {'inprocess': {'variants': {'ns_qp': qp}, 'checks': chk},
                     'ros': {'variants': {'ns_qp': bad}, 'checks': chk}}}
    rows = seed2_report.claims(rep)
    assert all(set(r) == {'paper', 'claim', 'paper_value', 'ours', 'verdict', 'note'} for r in rows)
    assert len(rows) >= 8
    v = {r['claim']: r['verdict'] for r in rows}
    assert v['h ≥ 0 throughout with the QP (Fig. 3)'] == 'not reproduced'
    assert v['no safety shutdown'] == 'not reproduced'
    del rep['paper']['ros']
    v = {r['claim']: r['verdict'] for r in seed2_report.claims(rep)}
    assert v['h ≥ 0 throughout with the QP (Fig. 3)'] == 'reproduced'
    assert v['QP feasible while active, k and d varying (Fig. 3)'] == 'not reproduced'


@pytest.mark.parametrize('kw, says', [
    (dict(prediction='bogus'), "prediction='bogus' is not one of"),
    (dict(supervisor={'no_such_param': 1}), "unknown parameters ['no_such_param']"),
    (dict(supervisor={'ssm': 'yes'}), 'ssm must be a bool'),
    (dict(controller={'k_n': -5.0}), 'k_n -5.0 is below the minimum'),
    (dict(supervisor={'alpha': float('nan')}), 'alpha nan is not finite'),
])
def test_the_inprocess_loop_refuses_parameters_the_nodes_refuse(kw, says):
    """seed2.run_inprocess builds the nodes' parameter snapshots without a node: what the
    node refuses at start (a choice it does not have, an unknown name, a string for a
    bool, a value out of its range, NaN) the loop refuses too (params.check_snapshot)."""
    with pytest.raises(ValueError, match=re.escape(says)):
        seed2.run_inprocess('ns_qp', 'paper', duration=0.01, **kw)
