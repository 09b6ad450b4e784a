"""The scenario runner: every node a separate process, a bag and a report at the end.

    run_scenario <scenario> [--out DIR] [--mode lockstep|realtime] [--duration S] [--compose] [--no-record]
                 [--prediction synchronous|predictive]

A scenario (config/scenarios/<name>.yaml) names the nodes with their parameters, the
topics to record with their types, and the report to write. The runner

1. writes one ROS parameter file per node into ``<out>/params/`` and starts each node
   with the command line ``ros2 run robot_impedance <exe> --ros-args --params-file
   <file>`` would use (recorder first, the simulator last);
2. waits until the graph is connected: the recorder subscribed to every recorded
   topic and matched with each of its publishers (and they with it), the
   controller's publishers and subscriptions present; the simulator itself waits
   until its publishers have matched the required subscribers before the first step;
3. shows progress from ``sim/status`` until the simulator exits at the scenario's
   duration, stops the other nodes with SIGINT (the recorder flushes its bag), and
4. writes the report (plots and a metrics table) next to the bag.

With ``--compose`` the simulator, controller, observer, supervisor and head
publisher run as one ``compose`` process (robot_impedance.nodes.compose; one
``--params-file`` per node), the recorder as its own; the composed simulator waits,
besides its own matches, for the runner's START_GATE publisher, which appears once
step 2's matches hold for the composed nodes too.

Exit code 0 when every node exited cleanly and the simulator reported no fault.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Iterable
from datetime import datetime
from pathlib import Path

import yaml

from robot_impedance.nodes.procs import (  # noqa: F401  (seed2_prediction re-exported)
    COMPOSABLE, REPO_ROOT, NodeProcess, ros_isolation_env, run_domain, seed2_prediction, write_params_file)
from robot_impedance.model.resources import find_config

__all__ = ['Scenario', 'load_scenario', 'run', 'main']

START_ORDER = ('recorder', 'torque_observer', 'scbf_supervisor', 'head_pose_publisher', 'impedance_controller',
               'sim_bridge')
# The topics each node publishes, and its status topic (whose ``matched:<topic>``
# values are the subscriptions each of its publishers has matched).
PUBLISHES = {
    'sim_bridge': ('joint_states', 'sim/external_torque', 'ee_wrench', 'sim/status', 'clock'),
    'impedance_controller': ('joint_torque_command', 'ee_pose', 'task_observer/external_torque', 'controller/status'),
    'torque_observer': ('external_torque', 'external_wrench', 'contact', 'torque_observer/status'),
    'scbf_supervisor': ('scbf/nullspace_delta', 'scbf/state', 'scbf_supervisor/status'),
    'head_pose_publisher': ('head_pose', 'head_pose_publisher/status'),
}
STATUS_TOPICS = {'impedance_controller': 'controller/status', 'torque_observer': 'torque_observer/status',
                 'scbf_supervisor': 'scbf_supervisor/status', 'head_pose_publisher': 'head_pose_publisher/status'}


# The topic whose publisher (the runner's) a composed simulator waits for.
START_GATE = 'scenario_runner/connected'
# The composed process's nodes, in the order the hub dispatches a state to them: the
# supervisor before the observer (the seed-2 law waits for the supervisor's delta,
# not for the residual), the controller after both, the simulator last.
COMPOSE_ORDER = ('scbf_supervisor', 'torque_observer', 'head_pose_publisher', 'impedance_controller', 'sim_bridge')
assert set(COMPOSE_ORDER) == set(COMPOSABLE)


class Scenario(dict):
    @property
    def name(self) -> str:
        return self['name']


def scenario_path(name_or_path: str) -> Path:
    return find_config('scenarios', name_or_path)


def load_scenario(name_or_path: str) -> Scenario:
    path = scenario_path(name_or_path)
    with open(path) as f:
        data = yaml.safe_load(f) or {}
    allowed = {'name', 'description', 'mode', 'nodes', 'record', 'report'}
    unknown = set(data) - allowed
    if unknown:
        raise ValueError(f'{path}: unknown keys {sorted(unknown)}; allowed {sorted(allowed)}')
    data.setdefault('name', path.stem)
    data.setdefault('mode', 'lockstep')
    nodes = data.get('nodes') or {}
    if 'sim_bridge' not in nodes:
        raise ValueError(f'{path}: a scenario needs a sim_bridge node')
    unknown_nodes = set(nodes) - set(START_ORDER)
    if unknown_nodes:
        raise ValueError(f'{path}: unknown nodes {sorted(unknown_nodes)}; known {list(START_ORDER)}')
    data['nodes'] = {k: dict(v or {}) for k, v in nodes.items()}
    data['record'] = dict(data.get('record') or {})
    if data.get('report') is not None:
        from robot_impedance.experiments.report import check_kind
        try:
            check_kind(data['report'])
        except ValueError as exc:
            raise ValueError(f'{path}: report: {exc}') from None
    return Scenario(data)


def scenario_robot(sc: dict) -> str | None:
    """The robot a scenario simulates: its nodes' ``robot`` parameter, else its scene's."""
    for node in ('impedance_controller', 'torque_observer', 'scbf_supervisor'):
        r = sc['nodes'].get(node, {}).get('robot')
        if r:
            return r
    try:
        from robot_impedance.sim.scene import load_scene
        return load_scene(sc['nodes']['sim_bridge'].get('scene')).robot
    except Exception:   # noqa: BLE001  the report then infers it from the bag
        return None


def _node_params(sc: Scenario, out: Path, mode: str, duration: float | None, prediction: str | None = None) -> dict:
    """Per node: its parameters as the runner passes them."""
    params = {k: dict(v) for k, v in sc['nodes'].items()}
    sim = params['sim_bridge']
    sim['mode'] = mode
    if seed2_prediction(params, mode, prediction) == 'predictive' and mode == 'lockstep':
        # The controller never waits for the supervisor; the simulator steps once both the
        # command and the supervisor's answer (the delta for the next state) have come.
        sim.setdefault('lockstep_wait_delta', True)
    sim.setdefault('on_timeout', 'exit')
    sim.setdefault('summary_file', str(out / 'sim_summary.json'))
    if duration is not None:
        sim['duration'] = float(duration)
    record = sc['record']
    recorder = params.pop('recorder', {})   # a scenario's own recorder settings (qos_depth, ...)
    if record:
        params['recorder'] = {
            **recorder,
            'topics': [f'{t}:{ty}' for t, ty in record.items()],
            'output': str(out / 'bag'),
        }
    if mode == 'lockstep':
        # Lockstep: simulated time is the graph's clock (/clock from the simulator; the
        # nodes on it). The recorder keeps its receive times on the wall clock.
        sim.setdefault('publish_clock', True)
        for exe, p in params.items():
            if exe not in ('sim_bridge', 'recorder'):
                p.setdefault('use_sim_time', True)
    # The simulator starts stepping only when everyone who must hear its first state
    # is matched by its publishers: the controller (and observer / supervisor) on
    # joint_states, the recorder on each simulator topic it records, the nodes on
    # simulated time on /clock. (The recorder's match with the other nodes'
    # publishers the runner awaits before it starts the simulator: _Watcher.connected.)
    listeners = sum(1 for k in ('impedance_controller', 'torque_observer', 'scbf_supervisor') if k in params)
    counts = {'joint_states': listeners}
    for topic in record:
        if topic.lstrip('/') in PUBLISHES['sim_bridge']:
            topic = topic.lstrip('/')
            counts[topic] = counts.get(topic, 0) + 1
    if 'sim/status' in counts:
        counts['sim/status'] += 1   # the runner's own reader (_Watcher) is matched too
    if sim.get('publish_clock'):
        clocked = sum(1 for k, p in params.items() if k != 'sim_bridge' and p.get('use_sim_time'))
        if clocked:
            counts['/clock'] = clocked + counts.pop('clock', 0)
    sim.setdefault('require_subscribers', [f'{t}:{n}' for t, n in counts.items() if n > 0])
    sim.setdefault('require_publishers',
                   (['joint_torque_command:1'] if 'impedance_controller' in params else [''])
                   + (['scbf/nullspace_delta:1'] if sim.get('lockstep_wait_delta') else []))
    return params


def _compatible(publisher_qos, subscription_qos) -> bool:
    from rclpy.qos import QoSCompatibility, qos_check_compatible
    return qos_check_compatible(publisher_qos, subscription_qos)[0] != QoSCompatibility.ERROR


class _Watcher:
    """A small in-process node that watches the graph and the simulator's status."""

    def __init__(self, env):
        import os
        os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE') if k in env})
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.context import Context

        from robot_impedance.nodes.node_util import LATCHED_QOS
        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, args=[])
        self.node = rclpy.create_node('scenario_runner', context=self.context)
        from rclpy.executors import SingleThreadedExecutor
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.status = {}
        self.node.create_subscription(DiagnosticStatus, 'sim/status', self._on_status, LATCHED_QOS)
        # What the recorder's subscriptions and the nodes' publishers have matched.
        from std_msgs.msg import String
        self.recorder_status = {}
        self.node.create_subscription(String, 'recorder/status', self._on_recorder_status, 10)
        self.node_status = {}
        for exe, topic in STATUS_TOPICS.items():
            self.node.create_subscription(DiagnosticStatus, topic, lambda m, exe=exe: self.node_status.__setitem__(
                exe, {kv.key: kv.value for kv in m.values}), LATCHED_QOS)
        self.waiting = ''   # what connected() found missing last
        self.refused = 0    # status messages that were not our simulator's

    def _on_recorder_status(self, msg) -> None:
        self.recorder_status = json.loads(msg.data)

    def _on_status(self, msg) -> None:
        if msg.name != 'sim_bridge':   # not our simulator's status (a foreign graph): counted, never shown
            self.refused += 1
            return
        self.status = {kv.key: kv.value for kv in msg.values}
        self.status['_message'] = msg.message
        self.status['_level'] = int.from_bytes(msg.level, 'little') if isinstance(msg.level, bytes) else msg.level

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def connected(self, record: dict, params: dict) -> bool:
        """Whether the simulator may start: the graph is there and, on every recorded
        topic the other nodes publish, the recorder's subscription has matched each
        publisher and each publisher has matched every subscription in the graph. A
        publisher's messages reach only the readers it has matched when it sends them
        (a volatile reader matched later gets a gap for them), and endpoint matching
        follows graph discovery asynchronously, in each process on its own. The
        simulator waits for the matches on its own topics itself (require_subscribers)."""
        self.waiting = self._missing(record, params)
        return not self.waiting

    def _missing(self, record: dict, params: dict) -> str:
        n = self.node
        for topic in record:
            name = topic if topic.startswith('/') else '/' + topic
            mine = [i for i in n.get_subscriptions_info_by_topic(name) if i.node_name == 'recorder']
            if not mine:
                return f'the recorder\'s subscription on {name}'
            publishers = [exe for exe in params if exe != 'sim_bridge' and name[1:] in PUBLISHES.get(exe, ())]
            # the scenario's nodes, and any other publisher the subscription can match
            expected = max(len(publishers), sum(1 for i in n.get_publishers_info_by_topic(name)
                                                if _compatible(i.qos_profile, mine[0].qos_profile)))
            matched = self.recorder_status.get('matched', {}).get(name, 0)
            if matched < expected:
                return f'the recorder\'s subscription on {name} matched {matched} of {expected} publishers'
            missing = self._writers_missing(name, publishers)
            if missing:
                return missing
        if 'impedance_controller' in params:
            if n.count_publishers('joint_torque_command') < 1 or n.count_subscribers('joint_states') < 1:
                return 'the controller\'s joint_torque_command and joint_states'
        if 'torque_observer' in params and 'impedance_controller' in params:
            subs = n.get_subscriptions_info_by_topic('/external_torque')
            if not any(i.node_name == 'impedance_controller' for i in subs):
                return 'the controller\'s subscription on /external_torque'
            return self._writers_missing('/external_torque', ['torque_observer'])
        return ''

    def _writers_missing(self, name: str, publishers: list) -> str:
        """'' when the publisher of each node in ``publishers`` is in the graph and
        reports, on the node's status, that it has matched every subscription of the
        graph it can match."""
        n = self.node
        subs = n.get_subscriptions_info_by_topic(name)
        for exe in publishers:
            mine = [i for i in n.get_publishers_info_by_topic(name) if i.node_name == exe]
            if not mine:
                return f'{exe}\'s publisher on {name}'
            status = self.node_status.get(exe)
            if exe in STATUS_TOPICS and status is None:
                return f'the status of {exe}'
            matched = (status or {}).get(f'matched:{name[1:]}')
            readers = sum(1 for i in subs if _compatible(mine[0].qos_profile, i.qos_profile))
            if matched is not None and int(matched) < readers:
                return f'{exe}\'s publisher on {name} matched {matched} of {readers} subscriptions'
        return ''

    def open_gate(self) -> None:
        """A publisher on START_GATE: what a composed simulator waits for."""
        from std_msgs.msg import Empty

        from robot_impedance.nodes.node_util import LATCHED_QOS
        self._gate = self.node.create_publisher(Empty, START_GATE, LATCHED_QOS)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def run(name_or_path: str, *, out: Path | None = None, mode: str | None = None, duration: float | None = None,
        domain_id: int | None = None, timeout: float = 1800.0, report: bool = True, quiet: bool = False,
        compose: bool = False, record: bool = True, prediction: str | None = None) -> dict:
    """Run one scenario; returns a summary dict (also written to <out>/summary.json).
    With ``compose`` the simulator, controller, observer, supervisor and head publisher
    of the scenario run in one process (robot_impedance.nodes.compose), the recorder in its own.
    ``record`` False: no recorder and no bag (e.g. to time the graph without it).
    ``prediction``: seed 2's supervisor mode (synchronous, predictive) over the
    scenario's (`seed2_prediction`)."""
    sc = load_scenario(name_or_path)
    if not record:
        sc['record'] = {}
    mode = mode or sc['mode']
    stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
    out = Path(out) if out is not None else REPO_ROOT / 'out' / sc.name / stamp
    if (out / 'bag').exists():
        raise FileExistsError(f'{out / "bag"} exists; choose another --out')
    out.mkdir(parents=True, exist_ok=True)
    say = (lambda *a: None) if quiet else (lambda *a: print(*a, flush=True))
    # Isolated by default: a free domain claimed for this process (the same one for
    # every run of the process), never the environment's; --domain-id joins another.
    domain_id = run_domain(domain_id, say=lambda m: None)
    env = ros_isolation_env(domain_id)
    params = _node_params(sc, out, mode, duration, prediction)
    say(f'scenario {sc.name} ({mode}, ROS domain {domain_id}) -> {out}')
    procs: dict[str, NodeProcess] = {}
    watcher = _Watcher(env)
    summary = {'scenario': sc.name, 'mode': mode, 'out': str(out), 'domain_id': domain_id}
    t_wall = time.monotonic()
    composed = [exe for exe in COMPOSE_ORDER if exe in params] if compose else []
    if composed:
        # The composed simulator starts when the runner opens its gate (a publisher on
        # START_GATE), once the composed nodes have matched the recorder like the rest.
        sim_p = params['sim_bridge']
        sim_p['require_publishers'] = [t for t in sim_p['require_publishers'] if t] + [f'{START_GATE}:1']

    def wait_connected():
        deadline = time.monotonic() + 60.0
        while not watcher.connected(sc['record'], params):
            _check_alive(procs)
            if time.monotonic() > deadline:
                raise TimeoutError(f'the nodes did not connect within 60 s (waiting for {watcher.waiting}); '
                                   f'see the logs in {out / "logs"}')
            watcher.spin(0.05)
        watcher.spin(0.3)  # let the endpoints that appeared last finish matching

    try:
        for exe in START_ORDER:
            if exe not in params:
                continue
            pf = write_params_file(out / 'params' / f'{exe}.yaml', exe, params[exe])
            if exe in composed:
                continue
            if exe == 'sim_bridge':
                wait_connected()
            procs[exe] = NodeProcess(exe, params_file=pf, log_path=out / 'logs' / f'{exe}.log', env=env).start()
        if composed:   # all in one process, then the gate
            files = [out / 'params' / f'{e}.yaml' for e in composed]
            procs['compose'] = NodeProcess('compose', params_file=files,
                                           extra_args=[*composed, '--domain-id', str(domain_id)],
                                           log_path=out / 'logs' / 'compose.log', env=env).start()
            wait_connected()
            watcher.open_gate()
        sim = procs['compose' if composed else 'sim_bridge']
        if composed:
            summary['composed'] = composed
        total = float(params['sim_bridge'].get('duration', -1))
        if total < 0:
            from robot_impedance.sim.scene import load_scene
            total = load_scene(params['sim_bridge'].get('scene')).duration
        last_print = 0.0
        t_start = time.monotonic()
        while sim.poll() is None:
            _check_alive({k: p for k, p in procs.items() if p is not sim})
            watcher.spin(0.1)
            if time.monotonic() - t_start > timeout:
                raise TimeoutError(f'scenario did not finish within {timeout} s')
            if time.monotonic() - last_print > 1.0 and watcher.status:
                t = float(watcher.status.get('sim_time', 0))
                wall = time.monotonic() - t_start
                say(f'  t = {t:7.2f} / {total:g} s   real-time factor {t / max(wall, 1e-9):5.2f}')
                last_print = time.monotonic()
        summary['sim_exit_code'] = sim.poll()
        # The run's final counters: the file the bridge writes at exit (a last status
        # message can be lost when its publisher exits right after sending it).
        final = Path(params['sim_bridge']['summary_file'])
        summary['sim_status'] = json.loads(final.read_text()) if final.exists() else dict(watcher.status)
    finally:
        codes = {}
        for exe in reversed(START_ORDER):
            if exe in procs:
                codes[exe] = procs[exe].stop(timeout=5.0)
            if composed and exe == composed[-1] and 'compose' in procs:
                codes['compose'] = procs['compose'].stop(timeout=5.0)
        summary['watcher_refused'] = watcher.refused
        # The last status of each node that answers states (its published:* counts; the
        # head publisher runs on its own clock and keeps no such count).
        node_statuses = {k: v for k, v in watcher.node_status.items()
                         if k in ('impedance_controller', 'torque_observer', 'scbf_supervisor')}
        watcher.close()
        summary['exit_codes'] = codes
        summary['wall_time_s'] = round(time.monotonic() - t_wall, 3)
    ok = all(c == 0 for c in codes.values()) and not summary.get('sim_status', {}).get('fault')
    if 'recorder' in procs and (out / 'bag').exists():
        # Nothing lost: the bag holds every message the simulator says it published on
        # each topic it records (a recorder starved of CPU drops what overflows its
        # queues; a run whose bag misses messages is not ok, whatever else it did).
        summary['lost_messages'] = lost_messages(out / 'bag', sc['record'],
                                                 [summary.get('sim_status', {}), *node_statuses.values()])
        if summary['lost_messages']:
            say(f'scenario {sc.name}: the bag misses messages the simulator published: '
                f'{summary["lost_messages"]}')
            ok = False
    summary['ok'] = bool(ok)
    if report and 'recorder' in procs and (out / 'bag').exists():
        from robot_impedance.experiments import report as report_mod
        rep = report_mod.write_report(out / 'bag', out / 'report', kind=sc.get('report'), robot=scenario_robot(sc),
                                      params=params)
        summary['report'] = rep.as_dict()
        if not rep.ok:
            say(f'scenario {sc.name}: report check FAILED (see {rep.metrics_md})')
        ok = ok and rep.ok
        summary['ok'] = bool(ok)
    (out / 'summary.json').write_text(json.dumps(summary, indent=2, default=str))
    say(f'scenario {sc.name}: {"ok" if ok else "FAILED"}; exit codes {codes}; bag {out / "bag"}')
    return summary


def lost_messages(bag_path: Path, recorded: Iterable[str], statuses: Iterable[dict]) -> dict[str, int]:
    """``{topic: published − recorded}`` for each recorded topic of which the bag holds
    fewer messages than a publisher says it published (``published:<topic>`` in the
    simulator's final counters and in each node's last status: a status is a lower
    bound of what its node published by the end, and everything published before it
    must be in the bag); ``{}`` when nothing is missing. A recorded topic absent from
    the bag, or an unreadable (incomplete) bag, counts as holding no message."""
    from robot_impedance.io import bag
    try:
        counts = {name.lstrip('/'): int(n) for name, n in bag.topic_counts(bag_path).items()}
    except Exception:   # an incomplete bag (bag.topic_counts refuses it)
        counts = {}
    topics = {t.lstrip('/') for t in recorded}
    published: dict[str, int] = {}
    for status in statuses:
        for key, n in (status or {}).items():
            topic = key.split(':', 1)[1].lstrip('/') if key.startswith('published:') else None
            if topic in topics:
                try:
                    published[topic] = max(published.get(topic, 0), int(n))
                except (TypeError, ValueError):
                    continue
    return {t: n - counts.get(t, 0) for t, n in sorted(published.items()) if n > counts.get(t, 0)}


def _check_alive(procs: dict) -> None:
    for name, p in procs.items():
        code = p.poll()
        if code is not None:
            tail = '\n'.join(p.log_text().splitlines()[-15:])
            raise RuntimeError(f'{name} exited early with code {code}:\n{tail}')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='run_scenario', description=__doc__.split('\n')[0])
    ap.add_argument('scenario', nargs='+', help='scenario name(s) in config/scenarios, or YAML paths')
    ap.add_argument('--out', type=Path, help='output folder (one scenario) or parent folder (several)')
    ap.add_argument('--mode', choices=('lockstep', 'realtime'))
    ap.add_argument('--duration', type=float, help='simulated seconds (overrides the scene)')
    ap.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID to join (default: a free one, claimed for the run '
                    'and printed)')
    ap.add_argument('--no-report', action='store_true')
    ap.add_argument('--prediction', choices=('synchronous', 'predictive'),
                    help="seed 2's supervisor mode (default: synchronous in lockstep, predictive in real time)")
    ap.add_argument('--no-record', action='store_true', help='no recorder, no bag (the report is skipped)')
    ap.add_argument('--compose', action='store_true',
                    help='run the simulator, controller, observer, supervisor and head publisher in one process '
                    '(robot_impedance.nodes.compose); the recorder stays a process of its own')
    a = ap.parse_args(argv)
    ok = True
    try:
        for name in a.scenario:
            load_scenario(name)   # every name and report kind checked before the first run
    except (ValueError, FileNotFoundError) as exc:
        print(f'run_scenario: {exc}', file=sys.stderr)
        return 2
    a.domain_id = run_domain(a.domain_id)
    for name in a.scenario:
        out = a.out if a.out is None or len(a.scenario) == 1 else a.out / Path(name).stem
        s = run(name, out=out, mode=a.mode, duration=a.duration, domain_id=a.domain_id, report=not a.no_report,
                compose=a.compose, record=not a.no_record, prediction=a.prediction)
        ok = ok and s['ok']
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
