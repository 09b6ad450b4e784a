"""Probes the node-level tests share: a test's side of a node's topics (the
controller's, the supervisor's, a test controller for sim_bridge), the expected
law torques, and the stamps of tests that share one node process.

A probe publishes a node's inputs and keeps what the node answers, in lists the
test reads; ``connect`` waits until both directions have matched."""
from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from sensor_msgs.msg import JointState

from robot_impedance.io.msgconv import JointIndex, fill_joint_state, fill_pose, make_joint_state, stamp_to_ns
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.model.robots import load_robot
from robot_impedance.nodes.procs import NodeProcess
from rosutil import CONTROL_QOS, LATCHED_QOS, status_values

# The controller's law path, command for command: the command limits (start-up ramp,
# torque-rate limit) and the laws' own bounds off (test_faults_limits.py and
# test_bounded_laws.py test them).
UNLIMITED = {'ramp_time': 0.0, 'torque_rate_limit': 1e6, 'law_bounds': False}


class StampLine:
    """The stamps of the tests that share one node process. A node refuses a state
    older than the newest it has accepted (and one more than ``max_stamp_lead`` ahead
    of it), so each test's stamps continue above every stamp the node has seen: a
    probe made with ``base=line.next()`` adds that base to the stamps it is given
    and reports what it sends to the line. ``gap_ns`` (below the node's
    ``max_stamp_lead``) separates one test's stamps from the last one's."""

    def __init__(self, gap_ns: int = 1_000_000):
        self.gap_ns = int(gap_ns)
        self.high = 0

    def next(self) -> int:
        """The base of the next test's stamps."""
        return self.high + self.gap_ns

    def saw(self, t_ns: int) -> None:
        self.high = max(self.high, int(t_ns))


class SharedNode:
    """One node process for a module's tests that need no fresh one. ``get()`` starts
    it when it is not running; ``stop()`` ends it, for a test of the module that runs
    a node of its own under the same name (both would answer its inputs). The module
    orders its tests so that the shared node starts once. ``ready`` is called after
    each start: the first test then meets a node that has answered already, like the
    later ones."""

    def __init__(self, make, ready=None):
        self._make = make           # () -> a NodeProcess, not started
        self._ready = ready         # (proc) -> None: waits until it answers, after each start
        self.proc = None

    def get(self):
        if self.proc is None:
            self.proc = self._make()
            self.proc.start()
            if self._ready is not None:
                self._ready(self.proc)
        assert self.proc.poll() is None, f'the shared {self.proc.executable} exited:\n{self.proc.log_text()[-3000:]}'
        return self.proc

    def stop(self) -> None:
        if self.proc is not None:
            p, self.proc = self.proc, None
            assert p.stop() == 0, p.log_text()


class _Stamped:
    """Stamps relative to a base (0: absolute), reported to a StampLine."""

    def _init_stamps(self, base: int, line: StampLine | None):
        self.line = line
        self.base = line.next() if line is not None and base is None else int(base or 0)

    def abs_stamp(self, t_ns: int) -> int:
        t = self.base + int(t_ns)
        if self.line is not None:
            self.line.saw(t)
        return t

    def stamp(self, msg) -> int:
        """A message's stamp relative to the base."""
        return stamp_to_ns(msg.header.stamp) - self.base


class ControllerProbe(_Stamped):
    """impedance_controller's side: joint_states out; joint_torque_command and
    ee_pose in (``cmds``, ``poses``)."""

    def __init__(self, c, robot, line: StampLine | None = None, base: int | None = None):
        self._init_stamps(base, line)
        self.desc = load_robot(robot)
        self.dyn = Dynamics(self.desc)
        self.index = JointIndex(self.desc.joint_names)
        self.cmds, self.poses = [], []
        self.pub = c.node.create_publisher(JointState, 'joint_states', CONTROL_QOS)
        self.subs = [c.node.create_subscription(JointState, 'joint_torque_command', self.cmds.append, CONTROL_QOS),
                     c.node.create_subscription(PoseStamped, 'ee_pose', self.poses.append, CONTROL_QOS)]

    def state(self, t_ns, q, dq, names=None):
        msg = make_joint_state(names or self.desc.joint_names)
        fill_joint_state(msg, self.abs_stamp(t_ns), q, dq, np.zeros(len(q)))
        self.pub.publish(msg)


def connect(c, probe, answers=None):
    """Both directions matched: the node hears the probe's states and the probe its
    answers, on ``answers`` (subscriptions; default: the controller's command and pose).
    Matching is asynchronous in each process: one side matched says nothing of the
    other, and an answer sent before the probe's reader matched is lost."""
    subs = probe.subs if answers is None else answers
    assert c.spin_until(lambda: probe.pub.get_subscription_count() > 0
                        and all(s.get_publisher_count() > 0 for s in subs), 30)
    c.spin_for(0.3)


def law_params(**kw):
    """The controller's defaults with the laws' bounds off, updated by ``kw``."""
    from robot_impedance.nodes.controller_node import PARAMS
    p = {s.name: s.default for s in PARAMS}
    p.update(law_bounds=False)
    p.update(kw)
    return p


def expected_torque(law, q, dq, r=None, **kw):
    """The LWR4's torque of ``law`` at (q, dq) (residual ``r``) in process, 1 ms tick."""
    from robot_impedance.control.laws import LawInput, make_law
    desc = load_robot('lwr4')
    dyn = Dynamics(desc)
    ctl = make_law(law, dyn, law_params(law=law, **kw))
    dyn.update(q, dq)
    return ctl.compute(LawInput(0.001, q, dq, r))


# The supervisor tests' Panda configuration, and a head far from every link.
Q0 = [0.877, -0.969, -0.511, -2.328, -0.419, 1.437, 1.296]
FAR = [-0.16, 0.9, 0.62]


class SupervisorProbe(_Stamped):
    """scbf_supervisor's side (Panda): joint_states and head_pose out;
    scbf/nullspace_delta, scbf/state and the status in (``deltas``, ``states``,
    ``status``)."""

    def __init__(self, c, line: StampLine | None = None, base: int | None = None):
        from robot_impedance.nodes.supervisor_node import STATE_FIELDS
        self._init_stamps(base, line)
        self.fields = STATE_FIELDS
        self.desc = load_robot('panda')
        self.deltas, self.states, self.status = [], [], {}
        self.pub_js = c.node.create_publisher(JointState, 'joint_states', CONTROL_QOS)
        self.pub_head = c.node.create_publisher(PoseStamped, 'head_pose', CONTROL_QOS)
        c.node.create_subscription(Vector3Stamped, 'scbf/nullspace_delta', self.deltas.append, CONTROL_QOS)
        c.node.create_subscription(JointState, 'scbf/state', self.states.append, CONTROL_QOS)
        c.node.create_subscription(DiagnosticStatus, 'scbf_supervisor/status',
                                   lambda m: self.status.update(status_values(m)), LATCHED_QOS)

    def state(self, t_ns, q=Q0):
        m = make_joint_state(self.desc.joint_names)
        fill_joint_state(m, self.abs_stamp(t_ns), np.asarray(q, float), np.zeros(7), np.zeros(7))
        self.pub_js.publish(m)

    def head(self, t_ns, pos, frame='world'):
        self.pub_head.publish(fill_pose(PoseStamped(), self.abs_stamp(t_ns), frame, pos, [0, 0, 0, 1.0]))

    def field(self, msg, name):
        return msg.position[self.fields.index(name)]


class ArmClient:
    """A test controller for sim_bridge: answers each state with ``law(q, dq)``,
    joints by name.

    ``order`` permutes the joint order of the commands it sends (same torques)."""

    def __init__(self, c, robot: str, law, order=None):
        self.c = c
        self.desc = load_robot(robot)
        self.dyn = Dynamics(self.desc)
        self.index = JointIndex(self.desc.joint_names)
        self.law = law
        self.states = []
        self.status = {}
        names = list(self.desc.joint_names)
        self.order = list(range(len(names))) if order is None else list(order)
        self.cmd = make_joint_state([names[i] for i in self.order])
        self.pub = c.node.create_publisher(JointState, 'joint_torque_command', CONTROL_QOS)
        c.node.create_subscription(JointState, 'joint_states', self._on_state, CONTROL_QOS)
        c.node.create_subscription(DiagnosticStatus, 'sim/status', self._on_status, LATCHED_QOS)
        self.answer = True

    def _on_status(self, msg):
        self.status = status_values(msg)
        self.status['_message'] = msg.message

    def _on_state(self, msg):
        q, dq, eff = self.index.read(msg, position=True, velocity=True, effort=True)
        t = stamp_to_ns(msg.header.stamp)
        if self.states and self.states[-1][0] == t:
            self.states[-1] = (t, q, dq, eff)
        else:
            self.states.append((t, q, dq, eff))
        if self.answer:
            self.send(t, self.law(self, q, dq))

    def send(self, t_ns, tau):
        tau = np.asarray(tau, dtype=float)
        self.pub.publish(fill_joint_state(self.cmd, t_ns, effort=tau[self.order]))


def gravity(a, q, dq):
    """ArmClient law: gravity compensation."""
    a.dyn.update(q, dq)
    return a.dyn.gravity()


def zero(a, q, dq):
    """ArmClient law: no torque."""
    return np.zeros(len(q))


def sim_proc(tmp_path, scene, **params):
    """sim_bridge on ``scene``, exiting on a lockstep timeout (20 s) unless ``params`` say otherwise."""
    p = {'scene': scene, 'on_timeout': 'exit', 'lockstep_timeout': 20.0}
    p.update(params)
    return NodeProcess('sim_bridge', params=p, log_path=tmp_path / 'sim.log')


def run_to_end(c, sim, timeout):
    """Spin until sim_bridge exits; its return code."""
    assert c.spin_until(lambda: sim.poll() is not None,
                        timeout), 'sim_bridge did not finish:\n' + sim.log_text()[-3000:]
    c.spin_for(0.2)
    return sim.poll()
