"""The benchmark: how fast the project runs on the machine at hand, in one command.

    python -m robot_impedance.benchmark [--quick] [--skip-ros] [--rt-seconds S]
                                        [--lockstep-seconds S] [--out FILE.json]

It measures, in one run, and prints a table with the goals beside the figures:

1. per-tick compute of each control law on the LWR4 (``dyn.update`` + ``law.compute``
   exactly as ``impedance_controller`` calls them), of the momentum observer update
   (and of the observer node's whole tick), and of the SCBF supervisor's step when
   ``robot_impedance.safety.supervisor`` provides one, over states of an in-process run of the
   seed-1 ball scenario (Case III, so contact states are included); beside each, the
   raw Pinocchio floor for the same dynamics terms (``computeAllTerms`` + frame
   placements + the Jacobian calls, called directly), interleaved tick by tick;
2. the lockstep real-time factor of every scenario, every node a separate process,
   at a 1 kHz and a 500 Hz control rate (scenario copies with the sim_bridge's
   ``control_period`` overridden are written into the output folder);
3. real-time mode at 1 kHz and 500 Hz for ``--rt-seconds`` with every node of the
   richest scenario: state→command latency (median, p99, max; sim_bridge's own
   counters) and the fraction of control periods whose command came late;
4. the in-process closed loop (no ROS): steps per second and real-time factor at 1 kHz;
5. peak resident memory (VmHWM) of every node process while the graph runs, and
   whether a node grew (VmRSS early in the real-time run against its end);

and, to explain the figures, what one ``publish()`` of a JointState costs (0, 1, 2
subscriber processes; the project's QoS and best effort) and the lockstep tick
budget (wall time per tick = state→command latency + the simulator's side).

Results go to ``out/benchmark/<time>.json`` (``--out``); scenario runs (logs, bags,
parameter files, the scenario copies) to the folder of the same name. ``--profile``
instead runs one lockstep scenario with every node under cProfile (see
docs/BENCHMARK.md). No node code is touched: nodes are started as the scenario
runner starts them; the profiler is put in front of their command line.

The parts live in robot_impedance/bench/ (common: goals, rates, helpers; compute:
part 1; scenarios: which scenarios at which rate, part 4; graphs: parts 0, 2, 3, 5
and messaging; report: verdicts and the table; profile: ``--profile``); this module
is the command and re-exports them.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from datetime import datetime
from pathlib import Path

from robot_impedance.bench.common import (  # noqa: F401  (re-exported)
    BENCH_WRENCH, GOALS, GROWTH_TOLERANCE_BYTES, LAW_NAMES, PAPER_RATE_HZ, RATES_HZ, REALTIME_GOAL_SCENARIOS,
    STATES_SCENARIO, SUPERVISOR_HEAD, _clean, _fmt, _indices, _json_default, _stats_us)
from robot_impedance.bench.compute import (  # noqa: F401
    States, compute_benchmark, qp_benchmark, realistic_states, seed2_loop, seed2_supervisor_benchmark,
    supervisor_benchmark)
from robot_impedance.bench.graphs import (  # noqa: F401
    GraphMonitor, floor_benchmark, lockstep_benchmark, publish_benchmark, realtime_benchmark)
from robot_impedance.bench.profile import _categorise, format_profile, profile_lockstep  # noqa: F401
from robot_impedance.bench.report import _budget, evaluate_goals, format_report  # noqa: F401
from robot_impedance.bench.scenarios import (  # noqa: F401
    inprocess_benchmark, richest_scenario, scenario_names, scenario_rate)
from robot_impedance.nodes.procs import REPO_ROOT, run_domain

__all__ = ['GOALS', 'realistic_states', 'compute_benchmark', 'supervisor_benchmark', 'inprocess_benchmark',
           'lockstep_benchmark', 'realtime_benchmark', 'publish_benchmark', 'richest_scenario', 'scenario_names',
           'seed2_loop', 'seed2_supervisor_benchmark', 'evaluate_goals', 'format_report', 'profile_lockstep',
           'format_profile', 'scenario_rate', 'floor_benchmark', 'qp_benchmark', 'PAPER_RATE_HZ', 'main']


# ============================================================ command


def _parse(argv):
    ap = argparse.ArgumentParser(prog='benchmark', description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='short durations and few ticks, the robot\'s rate only, '
                    'no composed runs (a smoke run, < 3 min)')
    ap.add_argument('--skip-ros', action='store_true', help='only the in-process parts (1 and 4)')
    ap.add_argument('--rt-seconds', type=float, help='real-time run length [s] (default 60; quick 5)')
    ap.add_argument('--lockstep-seconds', type=float, help='simulated seconds per lockstep run (default 5; quick 1)')
    ap.add_argument('--inprocess-seconds', type=float, help='simulated seconds of the in-process loop (default '
                    'the lockstep seconds)')
    ap.add_argument('--ticks', type=int, help='ticks per compute figure (default 9000; quick 1000)')
    ap.add_argument('--states-seconds', type=float, help='seconds of the seed-1 run the states come from '
                    '(default the scene\'s 18 s; quick 2.5)')
    ap.add_argument('--scenarios', nargs='+', help='scenarios for the lockstep and in-process parts (default all; '
                    'quick: gravity_panda and the richest)')
    ap.add_argument('--rates', nargs='+', type=int, help='control rates [Hz] for every scenario (default: each '
                    'scenario at its robot\'s rate, and in lockstep the other paper rate for information)')
    ap.add_argument('--no-other-rate', action='store_true', help='lockstep at the robot\'s rate only')
    ap.add_argument('--realtime-scenarios', nargs='+', help='scenarios of the real-time part (default: those the '
                    'goal names; quick: gravity_panda and the richest)')
    ap.add_argument('--floor-ticks', type=int, help='round trips of the floor (default 5000; quick 1000)')
    ap.add_argument('--no-compose', action='store_true', help='skip the composed runs (2b, 3b: the nodes in one '
                    'process, robot_impedance.nodes.compose)')
    ap.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a free one in 1..100)')
    ap.add_argument('--out', type=Path, help='JSON file (default out/benchmark/<time>.json); the runs go to the '
                    'folder of the same name')
    ap.add_argument('--profile', metavar='SCENARIO', nargs='?', const='', default=None,
                    help='instead: profile one lockstep run (default the richest scenario) at the first rate')
    return ap.parse_args(argv)


def main(argv=None) -> int:
    a = _parse(argv)
    q = a.quick
    ticks = a.ticks or (1000 if q else 9000)
    states_s = a.states_seconds if a.states_seconds is not None else (2.5 if q else None)
    lock_s = a.lockstep_seconds if a.lockstep_seconds is not None else (1.0 if q else 5.0)
    rt_s = a.rt_seconds if a.rt_seconds is not None else (5.0 if q else 60.0)
    ip_s = a.inprocess_seconds if a.inprocess_seconds is not None else lock_s
    stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
    if a.out is None:
        json_path = REPO_ROOT / 'out' / 'benchmark' / f'{stamp}.json'
    elif a.out.suffix == '.json':
        json_path = a.out
    else:
        json_path = a.out / 'benchmark.json'
    folder = json_path.with_suffix('')
    folder.mkdir(parents=True, exist_ok=True)
    say = lambda *x: print(*x, flush=True)  # noqa: E731
    all_names = scenario_names()
    if a.scenarios:
        names = a.scenarios
    elif q:
        names = list(dict.fromkeys(n for n in ('gravity_panda', richest_scenario(all_names)) if n in all_names))
    else:
        names = all_names
    rich = richest_scenario(all_names)
    if a.realtime_scenarios:
        rt_names = a.realtime_scenarios
    elif q:
        rt_names = list(dict.fromkeys(n for n in ('gravity_panda', rich) if n in all_names))
    else:
        rt_names = [n for n in REALTIME_GOAL_SCENARIOS if n in all_names]
    other = not (q or a.no_other_rate)
    compose = not (q or a.no_compose)
    floor_n = a.floor_ticks or (1000 if q else 5000)
    domain = None
    if not a.skip_ros or a.profile is not None:
        domain = run_domain(a.domain_id, say=say)
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

    if a.profile is not None:
        name = a.profile or richest_scenario(all_names)
        prof = profile_lockstep(name, lock_s, (a.rates or [scenario_rate(name)['rate_hz']])[0], folder, domain,
                                say=say)
        text = format_profile(prof)
        say(text)
        json_path.write_text(json.dumps(_clean({'profile': prof}), indent=1, default=_json_default))
        (folder / 'profile.txt').write_text(text + '\n')
        say(f'profile: {json_path}; pstats text per node in {prof["prof_dir"]}')
        return 0

    res = {'meta': {
        'time': stamp, 'host': platform.node(), 'cpus': os.cpu_count(), 'python': platform.python_version(),
        'command': ' '.join(['python -m robot_impedance.benchmark', *(argv if argv is not None else sys.argv[1:])]),
        'options': {'ticks': ticks, 'states_seconds': states_s, 'lockstep_seconds': lock_s, 'rt_seconds': rt_s,
                    'inprocess_seconds': ip_s, 'scenarios': names, 'rates_hz': a.rates, 'skip_ros': a.skip_ros,
                    'realtime_scenarios': rt_names, 'other_rate': other, 'floor_ticks': floor_n,
                    'compose': compose, 'quick': q, 'domain_id': domain},
        'loadavg_start': [round(x, 2) for x in os.getloadavg()], 'versions': _versions(), 'goals': GOALS,
    }}
    say(f'benchmark -> {json_path}')
    say('1. per-tick compute: states from an in-process seed-1 run ...')
    states = realistic_states(states_s)
    res['compute'] = compute_benchmark(states, ticks)
    res['supervisor'] = supervisor_benchmark(states, ticks)
    if any('scbf_supervisor' in _nodes_of(n) for n in all_names):
        say('   the seed-2 supervisor as its node runs it ...')
        res['supervisor_seed2'] = seed2_supervisor_benchmark(ticks)
    res['qp'] = qp_benchmark(500 if q else 2000)
    say('4. in-process closed loop ...')
    res['inprocess'] = inprocess_benchmark(names, ip_s)
    if not a.skip_ros:
        say('0. the floor: a bare two-process round trip ...')
        res['floor'] = floor_benchmark(floor_n, domain)
        say(f'   p50 {res["floor"].get("p50_us")} us, p99 {res["floor"].get("p99_us")} us')
        say('2. lockstep, every node a process ...')
        res['lockstep'] = lockstep_benchmark(names, lock_s, a.rates, folder, domain, say=say, other_rate=other,
                                             floor=res['floor'])
        seed2 = [n for n in names if 'scbf_supervisor' in _nodes_of(n)]
        if seed2:
            # Seed 2 with its supervisor predictive (beside the goal rows: the lockstep default is synchronous)
            say('2c. lockstep, seed 2 with the supervisor predictive ...')
            pick = ['seed2_ns_qp'] if 'seed2_ns_qp' in seed2 else seed2[-1:]
            res['lockstep_predictive'] = lockstep_benchmark(pick, lock_s, a.rates, folder, domain, say=say,
                                                            other_rate=False, floor=res['floor'],
                                                            prediction='predictive')
        say(f'3./5. real time, {", ".join(rt_names)} (seed 2: the supervisor predictive) ...')
        res['realtime'] = [r for n in rt_names for r in realtime_benchmark(n, rt_s, a.rates, folder, domain, say=say)]
        r1 = next((r for r in res['realtime'] if r['scenario'] == rich),
                  res['realtime'][0] if res['realtime'] else None)
        if r1 is not None:
            res['memory'] = dict(r1['memory'], run=f'{r1["scenario"]} real time at {r1["rate_hz"]} Hz, '
                                 f'{r1["sim_seconds"]:g} s')
        res['lockstep_budget'] = _budget(res)
        if compose:
            say('2b./3b. the same with the nodes composed in one process (the recorder in its own) ...')
            res['lockstep_composed'] = lockstep_benchmark(names, lock_s, a.rates, folder / 'composed', domain,
                                                          say=say, compose=True, other_rate=False)
            res['realtime_composed'] = realtime_benchmark(rich, rt_s, a.rates, folder / 'composed', domain, say=say,
                                                          compose=True)
        say('messaging: the cost of one publish() ...')
        res['messaging'] = publish_benchmark(200 if q else 1000, subscribers=(0, 1) if q else (0, 1, 2),
                                             domain_id=domain)
    res['meta']['loadavg_end'] = [round(x, 2) for x in os.getloadavg()]
    res['goals'] = evaluate_goals(res)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(_clean(res), indent=1, default=_json_default, allow_nan=False))
    text = format_report(res)
    (folder / 'table.txt').write_text(text + '\n')
    say('')
    say(text)
    say(f'\nJSON: {json_path}')
    return 0


def _nodes_of(name: str) -> dict:
    from robot_impedance.experiments.scenario import load_scenario
    try:
        return load_scenario(name)['nodes']
    except Exception:  # noqa: BLE001
        return {}


def _versions() -> dict:
    v = {}
    for mod in ('numpy', 'pinocchio', 'mujoco', 'proxsuite'):
        try:
            v[mod] = getattr(__import__(mod), '__version__', '?')
        except Exception:  # noqa: BLE001
            v[mod] = 'missing'
    v['rmw'] = os.environ.get('RMW_IMPLEMENTATION', 'default')
    return v


if __name__ == '__main__':
    sys.exit(main())
