"""Smoke test of the benchmark command: each piece runs on tiny sizes and gives the
keys the JSON report is made of. Nothing here is timed: speed is measured by the
benchmark itself, never asserted."""
from __future__ import annotations

import cProfile
import json
import math

import numpy as np
import pytest

from robot_impedance import benchmark as B

STAT_KEYS = {'n', 'p50_us', 'p99_us', 'max_us', 'mean_us'}
VERDICTS = {'MET', 'NOT MET', 'NOT MEASURED'}


@pytest.fixture(scope='module')
def states():
    return B.realistic_states(0.1)  # 51 states of the seed-1 ball run (2 ms)


def test_compute_rows_have_figures_and_floors(states):
    res = B.compute_benchmark(states, ticks=20)
    assert res['ticks'] == 20
    assert set(res['states']) >= {'scenario', 'robot', 'states', 'contact_fraction'}
    assert set(res['rows']) == set(B.LAW_NAMES) | {'momentum_observer_update', 'torque_observer_tick'}
    for row in res['rows'].values():
        assert STAT_KEYS <= set(row) and {'cpu_p50_us', 'cpu_p99_us', 'ratio_p50', 'ratio_p99', 'what'} <= set(row)
        assert row['n'] == 20
        assert STAT_KEYS <= set(row['floor']) and row['floor']['calls']
    assert {'simulator_step_1ms', 'fill_joint_state', 'joint_index_read', 'jointstate_serialize'} <= set(res['extras'])


def test_supervisor_figures_or_not_available(states):
    res = B.supervisor_benchmark(states, ticks=10)
    assert 'available' in res
    if res['available']:
        assert {'supervisor_step', 'supervisor_qp', 'proxsuite_solve', 'nullspace_terms'} == set(res['rows'])
        assert STAT_KEYS <= set(res['rows']['supervisor_step'])
        assert sum(res['statuses'].values()) == 10
    else:
        assert res['reason']


def test_inprocess_and_goals():
    ip = B.inprocess_benchmark(['gravity_lwr4'], seconds=0.01)
    r = ip['gravity_lwr4']
    assert {'steps', 'steps_per_s', 'rtf', 'wall_s', 'setup_s', 'rate_hz'} <= set(r)
    assert r['steps'] == 5 and r['rate_hz'] == 500      # the LWR4 at its paper's rate
    goals = B.evaluate_goals({'inprocess': ip})
    assert {g['verdict'] for g in goals} <= VERDICTS
    # Nothing of the ROS part was measured: those goals say so, not MET.
    assert any(g['verdict'] == 'NOT MEASURED' for g in goals)
    assert 'Goals' in B.format_report({'inprocess': ip, 'goals': goals})


def test_scenarios_and_domain():
    names = B.scenario_names()
    assert 'seed1_case3' in names and 'gravity_panda' in names
    assert B.richest_scenario(names) in names
    assert set(B.REALTIME_GOAL_SCENARIOS) <= set(names)


def test_every_scenario_runs_at_its_robots_paper_rate():
    """Decision 1 of issue 18: the LWR4 at 500 Hz (seed 1), the Panda at 1 kHz (seed 2)."""
    from robot_impedance.experiments.scenario import load_scenario
    rates = {n: B.scenario_rate(n) for n in B.scenario_names()}
    assert {r['robot'] for r in rates.values()} == {'lwr4', 'panda'}
    for name, r in rates.items():
        assert r['rate_hz'] == B.PAPER_RATE_HZ[r['robot']] == r['paper_rate_hz'], (name, r)
        # and the scenario says so in its description
        assert f'{r["rate_hz"]} Hz' in load_scenario(name)['description'], name
        sup = load_scenario(name)['nodes'].get('scbf_supervisor')
        if sup is not None and 'control_period' in sup:
            assert sup['control_period'] == 1.0 / r['rate_hz']
    assert rates['seed1_case3']['hops'] == 3 and rates['gravity_lwr4']['hops'] == 2
    assert rates['seed2_ns_qp']['hops'] == 3


def test_qp_figures():
    """The ProxSuite solve time on supervisor-sized problems (the figure test_scbf
    once asserted): every problem solved, the keys there."""
    r = B.qp_benchmark(20)
    assert r['solved'] == r['n'] == 20 and r['solver'] == 'proxsuite'
    assert STAT_KEYS <= set(r['solve']) and STAT_KEYS <= set(r['proxsuite_solve'])


def test_a_claimed_domain_is_not_handed_to_another_process():
    """claim_domain_id: the id this test run holds is its own; another process
    searching from the same start gets another one while this one lives."""
    import os
    import subprocess
    import sys

    from robot_impedance.nodes.procs import claim_domain_id
    mine = int(os.environ['ROS_DOMAIN_ID'])
    assert claim_domain_id(mine) == mine   # held: the same again
    code = ('import sys; from robot_impedance.nodes.procs import claim_domain_id; '
            'print(claim_domain_id(int(sys.argv[1])))')
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    other = int(subprocess.run([sys.executable, '-c', code, str(mine)], env=env, capture_output=True, text=True,
                               check=True).stdout)
    assert 1 <= other <= 100 and other != mine


def test_main_without_ros_writes_the_json_and_the_table(tmp_path):
    out = tmp_path / 'bench.json'
    code = B.main(['--skip-ros', '--ticks', '10', '--states-seconds', '0.05', '--inprocess-seconds', '0.005',
                   '--scenarios', 'gravity_lwr4', '--out', str(out)])
    assert code == 0
    res = json.loads(out.read_text())  # strict JSON: no NaN
    assert {'meta', 'compute', 'supervisor', 'inprocess', 'goals'} <= set(res)
    assert 'lockstep' not in res and 'realtime' not in res
    assert {'command', 'options', 'cpus', 'loadavg_start', 'loadavg_end', 'versions'} <= set(res['meta'])
    assert {g['verdict'] for g in res['goals']} <= VERDICTS
    assert (tmp_path / 'bench' / 'table.txt').read_text().strip()


def test_profile_categories(tmp_path, states):
    pr = cProfile.Profile()
    pr.enable()
    B.compute_benchmark(states, ticks=5)
    pr.disable()
    path = tmp_path / 'x.prof'
    pr.dump_stats(str(path))
    d = B._categorise(path)
    assert {'total_s', 'running_s', 'categories_s', 'top_tottime'} <= set(d)
    text = B.format_profile({'scenario': 's', 'rate_hz': 1000, 'sim_seconds': 0.005, 'periods': 5,
                             'nodes': {'inprocess': d}})
    assert 'busy' in text


@pytest.mark.timeout(300)
def test_graph_runs_give_their_keys(tmp_path):
    """One short lockstep and one short real-time run of the smallest graph, and the
    publish measurement: every key of the report is there (values not judged). The
    real-time factor is the simulator's own (periods over its stepping wall time), so a
    short run whose statuses the benchmark's monitor matched late still has one."""
    floor = B.floor_benchmark(ticks=50)
    assert floor['ok'], floor
    assert STAT_KEYS <= set(floor) and floor['state_bytes'] > floor['command_bytes'] > 0
    assert set(floor['floor_rtf']) == {'500', '1000'}
    ls = B.lockstep_benchmark(['gravity_lwr4'], seconds=1.5, folder=tmp_path, say=lambda *a: None, other_rate=False,
                              floor=floor)
    assert [r['rate_hz'] for r in ls] == [500] and ls[0]['at_robot_rate'] and ls[0]['hops'] == 2
    r = ls[0]
    assert r['floor_tick_us'] == pytest.approx(floor['p50_us'], abs=0.1)   # two hops: one round trip
    assert r['rtf_source'] == 'simulator' and math.isfinite(r['rtf']) and r['rtf'] > 0, r
    assert r['rtf'] == pytest.approx(750 / 500 / r['stepping_wall_s'], rel=2e-3)
    assert r['tick_us'] == pytest.approx(1e6 / (r['rtf'] * 500), rel=1e-3)
    assert r['x_floor'] == pytest.approx(r['tick_us'] / r['floor_tick_us'], rel=1e-2)
    if math.isfinite(r['rtf_monitor']):   # (NaN when the monitor saw fewer than two statuses)
        assert 1 / 3 < r['rtf_monitor'] / r['rtf'] < 3, r     # two clocks of one run: alike, not equal
    rt = B.realtime_benchmark('gravity_lwr4', seconds=1.5, folder=tmp_path, say=lambda *a: None)
    assert [r['rate_hz'] for r in rt] == [500] and rt[0]['period_us'] == 2000
    rtc = B.realtime_benchmark('gravity_lwr4', seconds=1.5, rates=(500,), folder=tmp_path / 'c', say=lambda *a: None,
                               compose=True)
    for r in ls + rt + rtc:
        assert r['ok'], r
        assert {'rtf', 'periods', 'late', 'late_fraction', 'latency_p50_us', 'latency_p99_us', 'latency_max_us',
                'memory'} <= set(r)
        assert r['periods'] == 750
    mem = rt[0]['memory']
    assert {'sim_bridge', 'impedance_controller', 'recorder'} <= set(mem['nodes'])
    for n in mem['nodes'].values():
        assert {'vmhwm_bytes', 'rss_start_bytes', 'rss_end_bytes', 'rss_growth_bytes', 'grew'} <= set(n)
    assert set(rtc[0]['memory']['nodes']) == {'compose', 'recorder'} and rtc[0]['composed']
    pub = B.publish_benchmark(n=5, subscribers=(0, 1))
    assert set(pub) == {'control_qos/0_subscribers', 'control_qos/1_subscribers', 'best_effort_1/0_subscribers',
                        'best_effort_1/1_subscribers'}
    res = {'lockstep': ls, 'realtime': rt, 'memory': mem, 'messaging': pub, 'realtime_composed': rtc,
           'floor': floor}
    res['goals'] = B.evaluate_goals(res)
    assert {g['verdict'] for g in res['goals']} <= VERDICTS
    text = B.format_report(res)
    assert '3b. Real time' in text and '0. The floor' in text
    goals = {g['goal']: g for g in res['goals']}
    assert any('the measured floor (two-hop graphs)' in k and g['verdict'] != 'NOT MEASURED' for k, g in goals.items())
    # 1.5 s of real time is not the goal's 60 s: a met goal is not judged, a missed one is missed
    for k, g in goals.items():
        if k.startswith('real time gravity_lwr4 at 500 Hz'):
            assert g['verdict'] in ('NOT MET', 'NOT MEASURED')


def test_seed2_supervisor_and_loop():
    res = B.seed2_supervisor_benchmark(ticks=10)
    assert 'available' in res
    if not res['available']:
        assert res['reason']
        return
    assert {'supervisor_step', 'supervisor_qp', 'proxsuite_solve', 'supervisor_tick', 'controller_tick',
            'simulator_step_1ms'} == set(res['rows'])
    assert sum(res['statuses'].values()) == res['ticks']
    ip = B.inprocess_benchmark([res['scenario']], seconds=0.01)
    assert ip[res['scenario']]['supervisor'] and ip[res['scenario']]['steps'] == 10
    goals = B.evaluate_goals({'supervisor_seed2': res})
    assert any('as the node' in g['goal'] for g in goals)
    goals = B.evaluate_goals({'inprocess': ip})
    assert any('in-process >= 10x' in g['goal'] and '(seed 2)' in g['goal'] for g in goals)


def test_seed2_loop_shared_model_gives_the_torques_of_separate_models(monkeypatch):
    """The in-process seed-2 loop with the controller's law on the supervisor's model
    (the in-process figure, as seed2.run_inprocess) commands the torques, bit for bit,
    that it commands with the controller on a model of its own (the nodes' form)."""
    from robot_impedance.sim.simulator import Simulator
    commands = []
    step = Simulator.step
    monkeypatch.setattr(Simulator, 'step', lambda self, tau: (commands.append(tau.copy()), step(self, tau))[1])
    runs = []
    for shared in (False, True):
        commands.clear()
        r = B.seed2_loop('seed2_ns_qp', 0.3, timed=False, shared_model=shared)
        runs.append((np.array(commands), r['statuses']))
    (own, st_own), (one, st_one) = runs
    assert own.shape == (300, 7) and np.array_equal(own, one) and st_own == st_one
