"""Seed 1, §2.4, in process (the same cores the nodes run), on a shortened hold: the
per-sample reading of eq. (6) with the printed gains gives Case II's claims and the
continuous reading does not; the ball of lwr4_ball loads joints 1–4 with Case I
errors of millimetres, the lateral variant essentially joint 1; on the real loop
(elastic joints, 30 Hz torque loop) Case II keeps its claims and Case III oscillates
as Case I does; the claims table follows the results it is given and lands between
the docs' markers."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robot_impedance.experiments import seed1
from robot_impedance.experiments.closed_loop import run_closed_loop
from robot_impedance.sim.scene import load_scene

pytestmark = pytest.mark.timeout(600)

HOLD = 3.0   # s (the scene's 10 s hold shortened: the same approach and retreat)


def _run(case: str, scene_name: str = 'lwr4_ball', scene_options: dict | None = None, **params):
    sc = seed1._scenario(seed1.CASES[case])
    p = seed1.controller_params(sc)
    p.update(params)
    scene = load_scene(scene_name, **(scene_options or {}))
    b = scene.ball
    ball = replace(b, hold=HOLD)
    dur = b.t_start + 2 * b.travel / b.speed + HOLD + 2.0
    scene = replace(scene, ball=ball, duration=dur)
    tr = run_closed_loop(scene, p['law'], p, observer_gain=8.0)
    return seed1.metrics(tr, p, scene)


@pytest.fixture(scope='module')
def runs():
    return {'I': _run('I'), 'II': _run('II'), 'II_cont': _run('II', observer_discretization='continuous'),
            'I_lateral': _run('I', 'lwr4_ball_lateral'),
            **{f'{c}_real': _run(c, scene_options=seed1.REAL_LOOP) for c in ('I', 'II', 'III')}}


def _ratios(a, b):
    return a['task_error_peak_mm'] / b['task_error_peak_mm'], a['task_error_rms_mm'] / b['task_error_rms_mm']


def test_per_sample_reading_gives_case_II_claims(runs):
    I, II = runs['I'], runs['II']
    pk, rms = _ratios(I, II)
    assert pk >= 3.0 and rms >= 3.0, (pk, rms)                                   # "more than three times lower"
    assert II['task_error_end_of_hold_mm'] < 0.01 * I['task_error_end_of_hold_mm']   # → 0 while the push is constant
    assert II['task_error_final_mm'] < 0.1 * I['task_error_final_mm']            # → 0 after release, friction on


def test_continuous_reading_does_not(runs):
    pk, rms = _ratios(runs['I'], runs['II_cont'])
    assert pk < 2.0 and rms < 2.0, (pk, rms)
    # τ̂ barely adapts (time constants 15-133 s): the hold error stays of Case I's order
    assert runs['II_cont']['task_error_end_of_hold_mm'] > 0.3 * runs['I']['task_error_end_of_hold_mm']


def test_ball_loads_joints_1_to_4_with_millimetre_errors(runs):
    I = runs['I']
    tau = np.abs(I['tau_ext_hold_Nm'])
    assert (tau[:4] > 0.3).all() and (tau[4:] == 0).all(), tau                 # distal joints carry nothing
    assert I['task_error_peak_mm'] > 1.0 and I['task_error_end_of_hold_mm'] > 1.0, I
    lat = np.abs(runs['I_lateral']['tau_ext_hold_Nm'])
    assert lat[0] > 2 * lat[1:].max(), lat                                      # the variant: essentially joint 1
    assert runs['I_lateral']['task_error_peak_mm'] < 1.0


def test_real_loop_keeps_case_II_and_case_III_oscillates_as_case_I(runs):
    """Elastic joints and a 30 Hz torque loop (seed1.REAL_LOOP): Case II keeps its
    claims; the joint-elastic mode oscillates in every case, in the hold too (the
    rigid arm's oscillating part there is ~1e-5 mm), and Case III's oscillating part
    while the push changes stays that of Case I (within 25 %: above K_I the
    residual adds only K_I/K_v ≈ 9 % of Case I's task damping), so Case III's
    "high-frequency oscillations" are not this loop's (docs/SEED1.md)."""
    I, II, III = runs['I_real'], runs['II_real'], runs['III_real']
    pk, rms = _ratios(I, II)
    assert pk >= 3.0 and rms >= 3.0, (pk, rms)
    # (the elastic loop slows Case II's convergence: 5 % of Case I after this 3 s hold,
    # 0.14 % after the scene's 10 s, the claims block of docs/SEED1.md)
    assert II['task_error_end_of_hold_mm'] < 0.1 * I['task_error_end_of_hold_mm']
    hf = 'task_error_hf_changing_rms_mm'
    assert 0.8 < III[hf] / I[hf] < 1.25, (III[hf], I[hf])
    assert III['task_error_hf_hold_rms_mm'] > 10 * runs['I']['task_error_hf_hold_rms_mm'], III
    row = seed1._oscillation({'I': I, 'III': III})
    assert row[1] is False and 'Case I' in row[0]


def test_claims_follow_the_results(runs, tmp_path):
    I, II = dict(runs['I']), dict(runs['II'])
    for m in (I, II):
        m['friction_off'] = dict(m, task_error_final_mm=1e-6, joint_offset_final_max_deg=0.01,
                                 residual_vs_filtered_max_rel=0.001)
    III = dict(II)
    doc = {'cases': {'I': I, 'II': II, 'III': III}, 'case_II_continuous': runs['II_cont'],
           'checks': {'II_vs_I_peak_ratio': _ratios(I, II)[0], 'II_vs_I_rms_ratio': _ratios(I, II)[1],
                      'III_residual_vs_filtered_friction_off': 0.001,
                      'III_residual_non_external_friction_on_rms_Nm': 0.3,
                      'joint_offset_friction_on_max_deg': I['joint_offset_final_max_deg'],
                      'joint_offset_friction_off_max_deg': 0.01}}
    rows = seed1.claims(doc)
    assert all(set(r) == {'paper', 'claim', 'paper_value', 'ours', 'verdict', 'note'} for r in rows)
    assert not any(r['note'] == seed1.REAL_LOOP_READING for r in rows)         # no real-loop runs: no rows
    real = seed1.claims(dict(doc, real_loop={c: runs[f'{c}_real'] for c in ('I', 'II', 'III')}))
    assert len(real) == len(rows) + 2
    osc = [r for r in real if r['note'] == seed1.REAL_LOOP_READING]
    assert len(osc) == 1 and osc[0]['verdict'] == 'not reproduced' and 'oscillat' in osc[0]['claim']
    keep = real[real.index(osc[0]) + 1]                                        # Cases I, II keep their claims
    rI, rII = runs['I_real'], runs['II_real']
    held = (min(_ratios(rI, rII)) >= 3 and rII['task_error_end_of_hold_mm'] < 0.01 * rI['task_error_end_of_hold_mm']
            and rII['task_error_final_mm'] < 0.1 * rI['task_error_final_mm'])
    assert keep['verdict'] == ('reproduced' if held else 'not reproduced') and '(ours)' in keep['claim']
    first = rows[0]
    assert first['verdict'] == 'reproduced' and 'per control sample' in first['note']
    # the same claim against the continuous reading's numbers
    bad = dict(doc, cases=dict(doc['cases'], II=dict(runs['II_cont'], friction_off=II['friction_off'])))
    bad['checks'] = dict(doc['checks'], II_vs_I_peak_ratio=_ratios(I, runs['II_cont'])[0],
                         II_vs_I_rms_ratio=_ratios(I, runs['II_cont'])[1])
    assert seed1.claims(bad)[0]['verdict'] == 'not reproduced'
    # the docs' block is replaced between the markers, the rest kept; twice gives the same
    path = tmp_path / 'SEED1.md'
    path.write_text(f'head\n{seed1.MARK[0]}\nSTALE-BLOCK\n{seed1.MARK[1]}\ntail\n')
    md = '\n'.join(seed1.claims_markdown(rows))
    seed1.write_docs(md, path)
    once = path.read_text()
    seed1.write_docs(md, path)
    assert path.read_text() == once and 'STALE-BLOCK' not in once
    assert once.startswith('head\n') and once.endswith('tail\n') and md in once


def test_dead_band_margin():
    sc = seed1._scenario(seed1.CASES['I'])
    p = seed1.controller_params(sc)
    scene = load_scene('lwr4_ball')
    q_d = np.asarray(p['q_d'])
    assert seed1.dead_band_margin(scene, p, q_d) == pytest.approx(0.0, abs=1e-12)
    small = seed1.dead_band_margin(scene, p, q_d + np.radians([0.5, 0, 0.3, 0, 0.2, 0, 0]))
    big = seed1.dead_band_margin(scene, p, q_d + np.radians([10.0, 0, 6.0, 0, 4.0, 0, 0]))
    assert 0 < small < 1 < big
    assert seed1.dead_band_margin(replace(scene, friction={}), p, q_d + 0.01) == float('inf')


def test_observer_adapts_at_the_rates_of_the_analysis():
    """A constant force at the tool (friction off, no ball): the task-space part of
    τ̃ = τ_ext − τ̂, ‖J#ᵀ τ̃‖, decays at the rates (Γ/K)·eig(J#ᵀJ#) of docs/SEED1.md,
    Γ = Γ_f/T per sample (late: the slowest mode, 3.76 1/s at q_d) and Γ = Γ_f for
    the continuous reading (between its slowest and fastest, 0.0075-0.069 1/s)."""
    from robot_impedance.model.dynamics import Dynamics
    from robot_impedance.model.robots import load_robot
    from robot_impedance.sim.scene import ToolForceConfig
    scene = replace(load_scene('lwr4_ball'), ball=None, friction={}, duration=1.6,
                    tool_force=ToolForceConfig(force=(2.0, -1.5, 3.0), t_start=0.1))
    p = seed1.controller_params(seed1._scenario(seed1.CASES['II']))
    dyn = Dynamics(load_robot('lwr4'))

    def task_terms(q):
        dyn.update(q, np.zeros(7))
        _, J, _ = dyn.position_task_terms('tool')
        Minv = dyn.mass_inverse()
        return Minv @ J.T @ np.linalg.inv(J @ Minv @ J.T)          # J#

    Js = task_terms(np.asarray(p['q_d']))
    eig = np.linalg.eigvalsh(Js.T @ Js)
    T = scene.control_period
    rates = {}
    for disc in ('per_sample', 'continuous'):
        tr = run_closed_loop(scene, p['law'], dict(p, observer_discretization=disc), observer_gain=None)
        rel = {}
        for t in (1.0, 1.5):
            i = int(np.searchsorted(tr.t, t))
            Js = task_terms(tr.q[i])
            rel[t] = np.linalg.norm(Js.T @ (tr.tau_ext[i] - tr.tau_hat[i])) / np.linalg.norm(Js.T @ tr.tau_ext[i])
        rates[disc] = np.log(rel[1.0] / rel[1.5]) / 0.5
    slow = p['Gamma_f'] / T / p['K'] * eig[0]
    assert 0.8 * slow < rates['per_sample'] < 1.3 * slow, (rates, slow)
    lo, hi = p['Gamma_f'] / p['K'] * eig[0], p['Gamma_f'] / p['K'] * eig[-1]
    assert lo < rates['continuous'] < hi, (rates, lo, hi)


def test_a_run_that_ends_inside_the_hold_gives_none_for_the_windows_it_never_reached():
    """Shortened to 4 s (contact from ~1.7 s, the hold to 12.6 s): the end of the hold and
    the release are not reached, so their figures are None (JSON null), never NaN, with no
    numpy warning; the figures of the windows reached are finite; the claims are "not
    measured"."""
    import warnings
    sc = seed1._scenario(seed1.CASES['I'])
    tr, p = seed1.run_inprocess('I', duration=4.0)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        m = seed1.metrics(tr, p, seed1._scene(sc, duration=4.0))
    for k in ('task_error_end_of_hold_mm', 'task_error_after_release_max_mm', 'tau_ext_hold_Nm'):
        assert m[k] is None, k
    for k in ('task_error_peak_mm', 'task_error_rms_mm', 'task_error_final_mm', 'task_error_hold_rms_mm',
              'task_error_changing_rms_mm'):
        assert np.isfinite(m[k]) and m[k] > 0, k
    rows = seed1.claims({'cases': {'I': m, 'II': m, 'III': m}, 'checks': {}})
    assert rows and all(r['verdict'] == 'not measured' for r in rows)
