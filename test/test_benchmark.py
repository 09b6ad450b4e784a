"""Smoke test of the benchmark command: each piece runs on tiny sizes and gives the
keys the JSON report is made of. Nothing here is timed: speed is measured by the
benchmark itself, never asserted."""
from __future__ import annotations

import cProfile
import json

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
    assert r['steps'] == 10 and r['rate_hz'] == 1000
    goals = B.evaluate_goals({'inprocess': ip})
    assert {g['verdict'] for g in goals} <= VERDICTS
    # Nothing of the ROS part was measured: those goals say so, not MET.
    assert any(g['verdict'] == 'NOT MEASURED' for g in goals)
    assert 'Goals' in B.format_report({'inprocess': ip, 'goals': goals})


def test_scenarios_and_domain():
    names = B.scenario_names()
    assert 'seed1_case3' in names and 'gravity_panda' in names
    assert B.richest_scenario(names) in names


def test_a_claimed_domain_is_not_handed_to_another_process():
    """claim_domain_id: the id this test run holds is its own; another process
    searching from the same start gets another one while this one lives."""
    import os
    import subprocess
    import sys

    from robot_impedance.procs import claim_domain_id
    mine = int(os.environ['ROS_DOMAIN_ID'])
    assert claim_domain_id(mine) == mine   # held: the same again
    code = 'import sys; from robot_impedance.procs import claim_domain_id; print(claim_domain_id(int(sys.argv[1])))'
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
    publish measurement: every key of the report is there (values not judged)."""
    ls = B.lockstep_benchmark(['gravity_lwr4'], seconds=1.5, rates=(500,), folder=tmp_path, say=lambda *a: None)
    rt = B.realtime_benchmark('gravity_lwr4', seconds=1.5, rates=(500,), folder=tmp_path, say=lambda *a: None)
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
    res = {'lockstep': ls, 'realtime': rt, 'memory': mem, 'messaging': pub, 'realtime_composed': rtc}
    res['goals'] = B.evaluate_goals(res)
    assert {g['verdict'] for g in res['goals']} <= VERDICTS
    assert '3b. Real time' in B.format_report(res)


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
