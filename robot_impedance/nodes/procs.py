"""Starting and stopping the project's nodes as separate processes.

A node process is started with the command line ``ros2 run robot_impedance <exe>
--ros-args --params-file <file>`` would give it: the executable's entry point run by
this Python, with the same ROS arguments. Used by the scenario runner and by the
node-level tests.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

__all__ = ['EXECUTABLES', 'COMPOSABLE', 'claim_domain_id', 'run_domain', 'NodeProcess', 'write_params_file',
           'ros_isolation_env', 'experiment_cli']

# Executable name -> module with main(); setup.py's console_scripts must match
# (test_package checks it).
EXECUTABLES = {
    'sim_bridge': 'robot_impedance.nodes.sim_bridge_node',
    'impedance_controller': 'robot_impedance.nodes.controller_node',
    'torque_observer': 'robot_impedance.nodes.observer_node',
    'scbf_supervisor': 'robot_impedance.nodes.supervisor_node',
    'head_pose_publisher': 'robot_impedance.nodes.head_pose_node',
    'recorder': 'robot_impedance.nodes.recorder',
    'report': 'robot_impedance.experiments.report',
    'run_scenario': 'robot_impedance.experiments.scenario',
    'benchmark': 'robot_impedance.benchmark',
    'comanip': 'robot_impedance.experiments.comanip',
    'compile_kernels': 'robot_impedance.kernels',
    'compose': 'robot_impedance.nodes.compose',
}
# The nodes `compose` can run together in one process: executable -> (module, node
# class). Not the recorder: it handles its signals itself, to drain before it closes the bag.
COMPOSABLE = {
    'sim_bridge': ('robot_impedance.nodes.sim_bridge_node', 'SimBridge'),
    'impedance_controller': ('robot_impedance.nodes.controller_node', 'ImpedanceController'),
    'torque_observer': ('robot_impedance.nodes.observer_node', 'TorqueObserver'),
    'scbf_supervisor': ('robot_impedance.nodes.supervisor_node', 'ScbfSupervisor'),
    'head_pose_publisher': ('robot_impedance.nodes.head_pose_node', 'HeadPosePublisher'),
}

REPO_ROOT = Path(__file__).resolve().parents[2]


def experiment_cli(prog: str, doc: str, argv=None, add=None):
    """The options every experiment command shares (``--out``, ``--no-ros``,
    ``--domain-id``), plus those ``add(parser)`` declares: (args, output folder),
    the folder ``out/<prog>/<time>`` unless ``--out`` names one, created."""
    import argparse
    from datetime import datetime
    ap = argparse.ArgumentParser(prog=prog, description=doc.split('\n')[0])
    if add is not None:
        add(ap)
    ap.add_argument('--out', type=Path)
    ap.add_argument('--no-ros', action='store_true', help='in-process runs only')
    ap.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID to run on (default: a free one, claimed '
                    'for the run)')
    a = ap.parse_args(argv)
    if not a.no_ros:
        a.domain_id = run_domain(a.domain_id)
    out = a.out or REPO_ROOT / 'out' / prog / datetime.now().strftime('%Y%m%d-%H%M%S')
    out.mkdir(parents=True, exist_ok=True)
    return a, out


_CLAIMED: dict[int, int] = {}   # domain id -> the open lock file (descriptor) that holds it


def _domains_in_environments() -> set[int]:
    """The ROS_DOMAIN_IDs in the environment of every running process we can read."""
    used = set()
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            env = (d / 'environ').read_bytes().split(b'\0')
        except OSError:
            continue
        for kv in env:
            if kv.startswith(b'ROS_DOMAIN_ID='):
                try:
                    used.add(int(kv.split(b'=', 1)[1]))
                except ValueError:
                    pass
    return used


def _lock_dir() -> Path | None:
    """One directory for every run's domain locks (not TMPDIR, which differs between
    runs): /tmp, else none (no locking)."""
    d = Path('/tmp')
    return d if d.is_dir() and os.access(d, os.W_OK | os.X_OK) else None


def claim_domain_id(start: int | None = None) -> int:
    """A ROS_DOMAIN_ID in 1..100 for this process's graph, held until it exits: an
    exclusive lock on ``/tmp/robot_impedance-ros-domain-<id>.lock`` (the kernel drops
    it when the process ends, even by kill -9; the file is made writable by all, and
    one that cannot be opened counts as taken), skipping every id in another running
    process's environment. Two test runs or benchmarks on one machine then never share
    a graph. Searched from ``start`` (default 1 + pid % 100); when every id is taken,
    or /tmp is not writable, the first id no environment uses (else ``start``) is
    returned unclaimed."""
    import fcntl
    used = _domains_in_environments()
    start = (os.getpid() % 100) + 1 if start is None else start
    order = [1 + (start - 1 + i) % 100 for i in range(100)]
    for cand in order:
        if cand in _CLAIMED:
            return cand
    folder = _lock_dir()
    for cand in order:
        if cand in used or folder is None:
            continue
        try:
            fd = os.open(folder / f'robot_impedance-ros-domain-{cand}.lock', os.O_RDWR | os.O_CREAT, 0o666)
        except OSError:           # another user's lock file: taken
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        try:
            os.fchmod(fd, 0o666)  # (the umask narrowed it) so other users can lock it too
        except OSError:
            pass
        _CLAIMED[cand] = fd
        return cand
    return next((c for c in order if c not in used), start)


def run_domain(domain_id: int | None = None, say=None) -> int:
    """The ROS domain a command that starts nodes runs on: ``domain_id`` when given
    (``--domain-id N``, to join a chosen graph), else a free one claimed for the
    life of this process (:func:`claim_domain_id`), never the environment's
    ROS_DOMAIN_ID: another graph on the machine (domain 0, or the one a previous
    rule would have picked) can then not reach the run. Printed through ``say``."""
    say = say or (lambda m: print(m, flush=True))
    if domain_id is None:
        domain_id = claim_domain_id()
        say(f'ROS domain {domain_id} (a free one, claimed for this run; --domain-id N joins another)')
    else:
        if not 0 <= int(domain_id) <= 232:
            raise ValueError(f'--domain-id must be in 0..232, got {domain_id}')
        say(f'ROS domain {domain_id} (--domain-id)')
    return int(domain_id)


def ros_isolation_env(domain_id: int | None = None, env: dict | None = None) -> dict:
    """An environment whose ROS graph stays on this machine, in its own domain."""
    env = dict(os.environ if env is None else env)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.pop('ROS_LOCALHOST_ONLY', None)  # deprecated in Jazzy; the range above replaces it
    # Make this checkout importable when the package is not installed.
    paths = [str(REPO_ROOT)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p]
    env['PYTHONPATH'] = os.pathsep.join(dict.fromkeys(paths))
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


def write_params_file(path: Path, node_name: str, params: dict) -> Path:
    """A ROS 2 parameter file ``{node: {ros__parameters: ...}}``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean = {k: (list(v) if isinstance(v, tuple) else v) for k, v in params.items()}
    with open(path, 'w') as f:
        yaml.safe_dump({node_name: {'ros__parameters': clean}}, f, sort_keys=True)
    return path


class NodeProcess:
    """One node as a child process, its output to a log file."""

    def __init__(self, executable: str, *, params_file: Path | list | None = None, params: dict | None = None,
                 extra_args=(), log_path: Path | None = None, env: dict | None = None):
        if executable not in EXECUTABLES:
            raise ValueError(f'unknown executable {executable!r}; one of {sorted(EXECUTABLES)}')
        self.executable = executable
        self.cmd = [sys.executable, '-m', EXECUTABLES[executable], *extra_args, '--ros-args']
        for pf in ([] if params_file is None else params_file if isinstance(params_file, list) else [params_file]):
            self.cmd += ['--params-file', str(pf)]
        for k, v in (params or {}).items():
            self.cmd += ['-p', f'{k}:={_ros_value(v)}']
        self.log_path = Path(log_path) if log_path else None
        self.env = env if env is not None else ros_isolation_env()
        self.proc: subprocess.Popen | None = None
        self._log = None

    def start(self) -> 'NodeProcess':
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.log_path, 'wb')
            out = self._log
        else:
            out = subprocess.DEVNULL
        self.proc = subprocess.Popen(self.cmd, stdout=out, stderr=subprocess.STDOUT, env=self.env,
                                     stdin=subprocess.DEVNULL)
        return self

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self):
        return None if self.proc is None else self.proc.poll()

    def wait(self, timeout: float | None = None):
        return self.proc.wait(timeout=timeout)

    def signal(self, sig) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL, each given ``timeout`` seconds."""
        if self.proc is None:
            return None
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                continue
        if self._log is not None:
            self._log.close()
            self._log = None
        return self.proc.returncode

    def log_text(self) -> str:
        if self.log_path is None or not self.log_path.exists():
            return ''
        return self.log_path.read_text(errors='replace')

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def _ros_value(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(_ros_value(x) if not isinstance(x, str) else repr(x) for x in v) + ']'
    return str(v)


def wait_for(pred, timeout: float, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(interval)
    return pred()


def seed2_prediction(params: dict, mode: str, prediction: str | None = None) -> str | None:
    """Seed 2's supervisor mode for a graph with the SCBF supervisor and the controller
    (robot_impedance.control.prediction), written into both nodes' parameters (``params``, per
    node): ``prediction``, else what the scenario gives either node, else synchronous in
    lockstep (exact lockstep experiments) and with layer 3 (``ssm``: it runs with the
    synchronous supervisor only), and predictive in real time. The supervisor
    predicts the controller's command with the controller's null-space variant and
    command limits: it takes them from the controller's section unless its own gives
    them. None: no such graph."""
    from robot_impedance.control.controller_params import LIMIT_KEYS
    sup, ctl = params.get('scbf_supervisor'), params.get('impedance_controller')
    if sup is None or ctl is None:
        return None
    pred = (prediction or sup.get('prediction') or ctl.get('prediction')
            or ('synchronous' if mode == 'lockstep' or sup.get('ssm') else 'predictive'))
    sup['prediction'] = ctl['prediction'] = pred
    for k in (*LIMIT_KEYS, 'nullspace'):
        if k in ctl:
            sup.setdefault(k, ctl[k])
    return pred
