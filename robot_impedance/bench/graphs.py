"""Benchmark parts 0, 2, 3, 5 and messaging: the floor, the ROS graph runs
(lockstep, real time, memory) and the cost of one publish()."""
from __future__ import annotations

import copy
import math
import os
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import yaml

from robot_impedance.nodes.procs import EXECUTABLES, REPO_ROOT
from robot_impedance.bench.common import GROWTH_TOLERANCE_BYTES, PAPER_RATE_HZ, _stats_us
from robot_impedance.bench.scenarios import scenario_rate

_MODULE_TO_EXE = {m: e for e, m in EXECUTABLES.items()}


def _read_proc_status(pid: int) -> dict | None:
    try:
        text = Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return None
    out = {}
    for line in text.splitlines():
        k, _, v = line.partition(':')
        if k in ('VmRSS', 'VmHWM'):
            out[k] = int(v.split()[0]) * 1024
    return out


def _read_pss(pid: int) -> int | None:
    try:
        for line in Path(f'/proc/{pid}/smaps_rollup').read_text().splitlines():
            if line.startswith('Pss:'):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _node_children() -> dict[int, str]:
    """pid -> executable of this process's child node processes."""
    me = os.getpid()
    out = {}
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / 'stat').read_text()
            ppid = int(stat[stat.rindex(')') + 2:].split()[1])
            if ppid != me:
                continue
            argv = (d / 'cmdline').read_bytes().split(b'\0')
        except (OSError, ValueError):
            continue
        for i, a in enumerate(argv[:-1]):
            if a == b'-m' and argv[i + 1].decode(errors='replace') in _MODULE_TO_EXE:
                out[int(d.name)] = _MODULE_TO_EXE[argv[i + 1].decode()]
                break
    return out


class GraphMonitor:
    """Watches a graph run from the side: sim/status (wall arrival time, counters)
    through its own small node, and every child node process's VmRSS / VmHWM / Pss
    from /proc, both in a background thread. Starts before the runner, stops after."""

    def __init__(self, sample_period: float = 0.5):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from robot_impedance.nodes.node_util import LATCHED_QOS
        self.context = Context()
        rclpy.init(context=self.context, args=[])
        self.node = rclpy.create_node('benchmark_monitor', context=self.context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.status: list[tuple[float, dict]] = []
        self.mem: dict[int, dict] = {}
        self.sample_period = sample_period
        self.node.create_subscription(DiagnosticStatus, 'sim/status', self._on_status, LATCHED_QOS)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='benchmark_monitor', daemon=True)
        self._thread.start()

    def _on_status(self, msg) -> None:
        d = {kv.key: kv.value for kv in msg.values}
        d['_message'] = msg.message
        self.status.append((time.monotonic(), d))

    def _run(self) -> None:
        next_sample = 0.0
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                break
            now = time.monotonic()
            if now >= next_sample:
                self._sample(now)
                next_sample = now + self.sample_period

    def _sample(self, now: float) -> None:
        periods = None
        if self.status:
            try:
                periods = int(self.status[-1][1].get('periods', 0))
            except ValueError:
                periods = None
        for pid, exe in _node_children().items():
            st = _read_proc_status(pid)
            if not st:
                continue
            m = self.mem.setdefault(pid, {'exe': exe, 'samples': []})
            m['samples'].append((now, st.get('VmRSS', 0), st.get('VmHWM', 0), _read_pss(pid), periods))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        import rclpy
        rclpy.shutdown(context=self.context)

    # ------------------------------------------------------------ results
    def stepping(self) -> list[tuple[float, float, int]]:
        """(wall, sim_time, periods) of every status while the simulator stepped."""
        out = []
        for wall, d in self.status:
            try:
                out.append((wall, float(d['sim_time']), int(d['periods'])))
            except (KeyError, ValueError):
                continue
        return [x for x in out if x[2] > 0]

    def rtf(self) -> dict:
        s = self.stepping()
        if len(s) < 2 or s[-1][0] <= s[0][0]:
            return {'rtf': math.nan, 'status_samples': len(s)}
        (w0, t0, p0), (w1, t1, p1) = s[0], s[-1]
        return {'rtf': round((t1 - t0) / (w1 - w0), 3), 'stepping_wall_s': round(w1 - w0, 3),
                'stepping_sim_s': round(t1 - t0, 6), 'periods_per_s': round((p1 - p0) / (w1 - w0), 1),
                'status_samples': len(s)}

    def memory(self, warmup_s: float = 5.0) -> dict:
        """Per node: peak VmHWM, VmRSS after the warm-up and at the end of stepping."""
        s = self.stepping()
        nodes = {}
        if s:
            t_start, t_end = s[0][0] + warmup_s, s[-1][0]
        else:
            t_start, t_end = -math.inf, math.inf
        for pid, m in sorted(self.mem.items(), key=lambda kv: kv[1]['exe']):
            smp = m['samples']
            if not smp:
                continue
            during = [x for x in smp if t_start <= x[0] <= t_end] or smp
            first, last = during[0], during[-1]
            span = max(last[0] - first[0], 1e-9)
            growth = last[1] - first[1]
            # Trend: peak RSS of the last quarter of the window against that of the
            # first quarter. A bounded buffer (the recorder's chunk, queues) gives a
            # sawtooth whose peaks stay level; a leak raises them.
            qn = max(1, len(during) // 4)
            trend = max(x[1] for x in during[-qn:]) - max(x[1] for x in during[:qn])
            pss = [x[3] for x in during if x[3] is not None]
            nodes[m['exe']] = {
                'pid': pid, 'vmhwm_bytes': max(x[2] for x in smp), 'rss_start_bytes': first[1],
                'rss_end_bytes': last[1], 'rss_growth_bytes': growth,
                'rss_growth_mib_per_min': round(growth / 2 ** 20 / span * 60.0, 3),
                'rss_trend_bytes': trend, 'pss_end_bytes': pss[-1] if pss else None, 'window_s': round(span, 1),
                'samples': len(during),
                'grew': bool(growth > GROWTH_TOLERANCE_BYTES and trend > GROWTH_TOLERANCE_BYTES),
            }
        total_hwm = sum(n['vmhwm_bytes'] for n in nodes.values())
        total_pss = sum(n['pss_end_bytes'] or 0 for n in nodes.values())
        return {'nodes': nodes, 'total_vmhwm_bytes': total_hwm, 'total_pss_end_bytes': total_pss,
                'any_grew': any(n['grew'] for n in nodes.values()), 'warmup_s': warmup_s,
                'growth_tolerance_bytes': GROWTH_TOLERANCE_BYTES}


def _variant(name: str, rate_hz: int, folder: Path, mode: str) -> Path:
    """A copy of scenario ``name`` with sim_bridge's control_period 1/rate_hz (and a
    finer status period, for the real-time factor), written into ``folder``."""
    from robot_impedance.experiments.scenario import scenario_path
    data = yaml.safe_load(scenario_path(name).read_text()) or {}
    data = copy.deepcopy(data)
    data['name'] = name
    sim = data['nodes']['sim_bridge'] = dict(data['nodes'].get('sim_bridge') or {})
    sim['control_period'] = 1.0 / rate_hz
    sim['status_period'] = 0.1
    path = folder / f'{name}_{mode}_{rate_hz}hz.yaml'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _graph_run(name: str, rate_hz: int, mode: str, seconds: float, folder: Path, domain_id: int | None,
               warmup_s: float = 5.0, compose: bool = False, prediction: str | None = None) -> dict:
    from robot_impedance.experiments.scenario import run
    path = _variant(name, rate_hz, folder / 'scenarios', mode)
    out = folder / (f'{name}_{mode}_{rate_hz}hz' + ('_composed' if compose else '')
                    + (f'_{prediction}' if prediction else ''))
    if domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    load0 = os.getloadavg()[0]
    mon = GraphMonitor()
    try:
        summary = run(str(path), out=out, mode=mode, duration=seconds, domain_id=domain_id, report=False,
                      quiet=True, timeout=max(600.0, 20 * seconds), compose=compose, prediction=prediction)
        err = None
    except Exception as e:  # noqa: BLE001 - one failed run must not end the benchmark
        summary, err = {}, f'{type(e).__name__}: {e}'
    finally:
        mon.stop()
    st = summary.get('sim_status', {})

    def num(key, cast=float):
        try:
            return cast(st[key])
        except (KeyError, ValueError):
            return math.nan
    periods, late = num('periods', int), num('late', int)
    res = {
        'scenario': name, 'mode': mode, 'rate_hz': rate_hz, 'composed': compose, 'sim_seconds': seconds,
        # seed 2's supervisor mode (robot_impedance.experiments.scenario.seed2_prediction); None: no supervisor
        'prediction': _prediction_of(name, mode, prediction),
        'out': str(out),
        'ok': bool(summary.get('ok')) and err is None,
        'error': err or (f"the bag misses published messages: {summary['lost_messages']}"
                         if summary.get('lost_messages') else None),
        'lost_messages': summary.get('lost_messages'),
        'exit_codes': summary.get('exit_codes'), 'wall_time_s': summary.get('wall_time_s'),
        'periods': periods, 'late': late, 'safe_periods': num('safe_periods', int),
        'late_fraction': (late / periods) if isinstance(periods, int) and periods > 0 else math.nan,
        'latency_p50_us': num('latency_p50_us'), 'latency_p99_us': num('latency_p99_us'),
        'latency_max_us': num('latency_max_us'), 'fault': st.get('fault', ''),
        'loadavg_1min_before': round(load0, 2), 'loadavg_1min_after': round(os.getloadavg()[0], 2),
    }
    res.update(mon.rtf())
    # The simulator's own figure where it gave one (its final counters: periods over the wall
    # time from the first state sent to the last step); the monitor's status samples
    # otherwise (they need two statuses received while stepping, which a short run whose
    # statuses the monitor matched late does not give).
    wall = num('stepping_wall_s')
    if isinstance(periods, int) and periods > 0 and math.isfinite(wall) and wall > 0:
        res['rtf_monitor'] = res['rtf']
        res.update(rtf=round(periods / rate_hz / wall, 3), stepping_wall_s=round(wall, 3),
                   stepping_sim_s=round(periods / rate_hz, 6), periods_per_s=round(periods / wall, 1),
                   rtf_source='simulator')
    else:
        res['rtf_source'] = 'monitor'
    res['memory'] = mon.memory(warmup_s=warmup_s)
    return res


def _prediction_of(name: str, mode: str, prediction: str | None) -> str | None:
    from robot_impedance.experiments.scenario import load_scenario, seed2_prediction
    try:
        nodes = {k: dict(v or {}) for k, v in load_scenario(name)['nodes'].items()}
    except Exception:  # noqa: BLE001 - only a label
        return None
    return seed2_prediction(nodes, mode, prediction)


def _rates_for(name: str, rates, other: bool) -> list[int]:
    if rates:
        return list(rates)
    own = scenario_rate(name)['rate_hz']
    return [own] + ([r for r in sorted(set(PAPER_RATE_HZ.values()), reverse=True) if r != own] if other else [])


def lockstep_benchmark(names, seconds: float = 5.0, rates=None, folder: Path | None = None,
                       domain_id: int | None = None, say=print, compose: bool = False, other_rate: bool = True,
                       floor: dict | None = None, prediction: str | None = None) -> list[dict]:
    """Lockstep real-time factor of each scenario at its robot's rate (and, with
    ``other_rate``, at the other paper rate, as information; ``rates`` overrides
    both), every node a process (``compose``: the nodes but the recorder in one
    process). With ``floor`` (floor_benchmark's result) each row has its tick as a
    multiple of the floor for its hops. ``prediction``: seed 2's supervisor mode over
    the runner's lockstep default (synchronous)."""
    folder = Path(folder) if folder is not None else _default_folder()
    rows = []
    how = ', composed' if compose else ''
    for name in names:
        sr = scenario_rate(name)
        for rate in _rates_for(name, rates, other_rate):
            say(f'  lockstep {name} at {rate} Hz{how}{", " + prediction if prediction else ""}, {seconds:g} s '
                'simulated ...')
            r = _graph_run(name, rate, 'lockstep', seconds, folder / 'lockstep', domain_id, warmup_s=0.0,
                           compose=compose, prediction=prediction)
            r.update(robot=sr['robot'], robot_rate_hz=sr['rate_hz'], at_robot_rate=rate == sr['rate_hz'],
                     hops=sr['hops'])
            _floor_ratio(r, floor)
            rows.append(r)
            say(f'    real-time factor {r.get("rtf", math.nan):.2f}' + ('' if r['ok'] else f'  FAILED: {r["error"]}'))
    return rows


def _floor_ratio(r: dict, floor: dict | None) -> None:
    """A lockstep row's wall time per tick and its multiple of the floor (hops/2 round trips)."""
    rtf = r.get('rtf', math.nan)
    r['tick_us'] = round(1e6 / (rtf * r['rate_hz']), 1) if math.isfinite(rtf) and rtf > 0 else math.nan
    p50 = (floor or {}).get('p50_us', math.nan) if (floor or {}).get('ok') else math.nan
    r['floor_tick_us'] = round(p50 * r['hops'] / 2, 1) if math.isfinite(p50) else math.nan
    r['x_floor'] = round(r['tick_us'] / r['floor_tick_us'], 2) \
        if math.isfinite(r['tick_us']) and math.isfinite(r['floor_tick_us']) and r['floor_tick_us'] > 0 else math.nan


def realtime_benchmark(name: str, seconds: float = 60.0, rates=None, folder: Path | None = None,
                       domain_id: int | None = None, say=print, compose: bool = False,
                       prediction: str | None = None) -> list[dict]:
    """Real-time mode of scenario ``name`` at each rate (default its robot's):
    latency, late periods, memory (``compose``, ``prediction``: as lockstep_benchmark;
    the real-time default is predictive)."""
    folder = Path(folder) if folder is not None else _default_folder()
    rows = []
    sr = scenario_rate(name)
    for rate in _rates_for(name, rates, False):
        say(f'  realtime {name} at {rate} Hz{", composed" if compose else ""}, {seconds:g} s ...')
        r = _graph_run(name, rate, 'realtime', seconds, folder / 'realtime', domain_id,
                       warmup_s=min(5.0, 0.2 * seconds), compose=compose, prediction=prediction)
        r.update(robot=sr['robot'], robot_rate_hz=sr['rate_hz'], at_robot_rate=rate == sr['rate_hz'],
                 period_us=1e6 / rate)
        rows.append(r)
        say(f'    latency p99 {r["latency_p99_us"]:.0f} µs, late {r["late"]}/{r["periods"]}'
            + ('' if r['ok'] else f'  FAILED: {r["error"]}'))
    return rows


def floor_benchmark(ticks: int = 2000, domain_id: int | None = None, robot: str = 'lwr4') -> dict:
    """The floor of a lockstep tick, measured now: robot_impedance.bench.roundtrip (a bare
    two-process rclpy round trip, raw CDR, CONTROL_QOS, the nodes' wait sets)."""
    from robot_impedance.bench.roundtrip import measure_roundtrip
    return measure_roundtrip(ticks, robot, domain_id)


def _default_folder() -> Path:
    return REPO_ROOT / 'out' / 'benchmark' / datetime.now().strftime('%Y%m%d-%H%M%S')


_SUBSCRIBER = """
import sys, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy, DurabilityPolicy
from sensor_msgs.msg import JointState
from robot_impedance.nodes.node_util import CONTROL_QOS
kind, topic = sys.argv[1], sys.argv[2]
qos = CONTROL_QOS if kind == 'control_qos' else QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
rclpy.init(args=[])
node = rclpy.create_node('benchmark_subscriber')
node.create_subscription(JointState, topic, lambda m: None, qos)
try:
    rclpy.spin(node)
except Exception:
    pass
"""


def publish_benchmark(n: int = 1000, subscribers=(0, 1, 2), domain_id: int | None = None) -> dict:
    """What one ``publish()`` of a 7-joint JointState costs the publishing thread,
    with 0, 1 or 2 subscriber processes (plain rclpy nodes), with the project's
    CONTROL_QOS (reliable, keep-last 100) and with best effort keep-last 1; one
    publish per millisecond, as at 1 kHz."""
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from robot_impedance.io.msgconv import fill_joint_state, make_joint_state
    from robot_impedance.nodes.node_util import CONTROL_QOS
    from robot_impedance.nodes.procs import ros_isolation_env
    import subprocess
    if domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    env = ros_isolation_env(domain_id)
    qos = {'control_qos': CONTROL_QOS,
           'best_effort_1': QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                       reliability=ReliabilityPolicy.BEST_EFFORT,
                                       durability=DurabilityPolicy.VOLATILE)}
    ctx = Context()
    rclpy.init(context=ctx, args=[])
    node = rclpy.create_node('benchmark_publisher', context=ctx, start_parameter_services=False)
    msg = make_joint_state([f'j{i}' for i in range(7)])
    fill_joint_state(msg, 1, np.ones(7), np.ones(7), np.ones(7))
    out = {}
    try:
        for kind, profile in qos.items():
            for nsub in subscribers:
                topic = f'benchmark_pub_{kind}_{nsub}'
                pub = node.create_publisher(JointState, topic, profile)
                subs = [subprocess.Popen([sys.executable, '-c', _SUBSCRIBER, kind, topic], env=env,
                                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                        for _ in range(nsub)]
                try:
                    deadline = time.monotonic() + 30.0
                    while pub.get_subscription_count() < nsub and time.monotonic() < deadline:
                        time.sleep(0.05)
                    matched = pub.get_subscription_count()
                    time.sleep(0.3)
                    a = []
                    pc = time.perf_counter_ns
                    for _ in range(n):
                        t0 = pc()
                        pub.publish(msg)
                        a.append(pc() - t0)
                        time.sleep(0.001)
                    out[f'{kind}/{nsub}_subscribers'] = dict(_stats_us(a), qos=kind, subscribers=matched)
                finally:
                    for p in subs:
                        p.terminate()
                    for p in subs:
                        try:
                            p.wait(timeout=5)
                        except subprocess.TimeoutExpired:
                            p.kill()
                    node.destroy_publisher(pub)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    return out
