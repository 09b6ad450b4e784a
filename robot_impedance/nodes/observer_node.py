"""The `torque_observer` node: a thin shell around robot_impedance.control.observers.

Subscribes:  joint_states (sensor_msgs/JointState: q [rad], q̇ [rad/s], effort = the
             torque APPLIED over the period that led to the state [Nm]; joints by name)
Publishes:   external_torque (sensor_msgs/JointState, effort = the momentum residual
             r [Nm] ≈ τ_ext filtered by K_I/(s + K_I), project sign convention:
             torque ON the robot BY the environment),
             external_wrench (geometry_msgs/WrenchStamped: F = J^{#T} r, world axes,
             at the origin of the tool frame, frame_id 'world'),
             contact (std_msgs/Bool: ‖r‖₂ > contact_threshold, or no trustworthy r),
             torque_observer/status (diagnostic_msgs/DiagnosticStatus, latched).
external_torque and external_wrench carry the stamp of the state they answer
(std_msgs/Bool has no header: contact is published right after them, in order).

Each state is answered once. A state whose stamp equals the last one answered (the
simulator re-sending while it waits) gets the same three messages again without
touching the observer; an older stamp is ignored and counted. A state stamped more
than ``max_stamp_lead`` ahead of the node clock or of the last accepted state is
refused and counted (it never becomes the reference later states are compared
with); after ``resync_after`` consecutive out-of-order stamps, each newer than the
one before, the observer re-synchronises to the new time line (integrator restarted
there, counted; robot_impedance.control.guards.StampGuard). A state that cannot be used
(NaN, unknown or missing joints, wrong count, no effort) is counted, logged once per
burst and not answered.

The first state starts the integrator (r = 0: no contact is assumed then). A gap
between stamps longer than ``max_dt`` (or one the filter cannot take, K_I Δt ≥ 1)
restarts it at the new state, counted. If r becomes non-finite or ‖r‖₂ exceeds
``max_residual`` the node latches a fault on its status (ERROR until restarted),
restarts the integrator and publishes r = 0 with contact = True. After any restart
other than the first, the residual has forgotten a contact that may still be
there: contact stays True for 5/min(K_I) seconds of stamp time (the filter's
settling time, e^-5 < 1 %). Divergence is never read as "no contact".

Parameters are validated on set (robot_impedance.control.params) and take effect whole at
the next state; a gain change keeps r (the filter state) and changes its bandwidth.
"""
from __future__ import annotations

from robot_impedance.nodes import quiet_start  # noqa: F401,I001 - first: a signal during the imports ends quietly

from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from robot_impedance.model.dynamics import Dynamics
from robot_impedance.nodes.cdr import JointStateWire, WrenchStampedWire
from robot_impedance.control.guards import DUPLICATE, FUTURE, RESYNC, STALE, Refusals, StampGuard
from robot_impedance.io.msgconv import BadMessage
from robot_impedance.nodes.node_util import (
    CONTROL_QOS, FaultCounter, HotInputs, HotLoop, StatusPublisher, make_status, run_node, status_timer)
from robot_impedance.control.observers import MomentumObserver, Sample, contact_detected, wrench_from_torque
from robot_impedance.control.params import P, ParamSet
from robot_impedance.model.robots import ROBOT_NAMES, load_robot

WORLD = 'world'
K_I_MAX = 100.0  # 1/s
# The node always starts and restarts the integrator at a stamped state, so the
# observer's nominal period only enters its K_I·dt < 1 check (K_I ≤ K_I_MAX keeps it
# true); every interval is checked on its own in MomentumObserver.update.
NOMINAL_DT = 1e-3  # s

PARAMS = [
    P('robot', 'panda', 'Robot model the observer uses.', choices=ROBOT_NAMES, read_only=True),
    P('tool_frame', '', "Frame at whose origin external_wrench is given; '' = the robot's tool frame.",
      read_only=True),
    P('K_I', [8.0] * 7, 'Observer gain per joint, the diagonal of K_I (seed 1, eq. (8)): r is τ_ext through '
      'K_I/(s + K_I).', lo=0.01, hi=K_I_MAX, length=7, unit='1/s'),
    P('contact_threshold', 2.0, 'Contact when the residual norm ‖r‖₂ exceeds this.', lo=0.0, hi=1000.0,
      unit='Nm'),
    P('max_dt', 0.05, 'Longest gap between state stamps that is integrated; a longer one restarts the '
      'integrator (counted as a gap).', lo=0.001, hi=10.0, unit='s'),
    P('max_residual', 1000.0, 'A residual norm above this (or a non-finite one) is a divergence: fault '
      'latched, contact=True, integrator restarted.', lo=1.0, hi=1e6, unit='Nm'),
    P('max_stamp_lead', 0.5, 'A state stamped more than this ahead of the node clock or of the last accepted '
      'state is refused and counted.', lo=1e-4, hi=3600.0, unit='s'),
    P('resync_after', 10, 'This many consecutive refused (older or future) state stamps, each newer than the one '
      'before, are a new time line: the integrator restarts there (counted).', lo=1, hi=100000),
    P('status_period', 0.5, 'Seconds (node clock) between status messages.', lo=0.01, hi=60.0, unit='s'),
]


class TorqueObserver(HotLoop, Node):
    def __init__(self):
        super().__init__('torque_observer')
        self.params = ParamSet(self, PARAMS)
        v = self.params.values
        self.desc = load_robot(v['robot'])
        self.dyn = Dynamics(self.desc)
        self.frame = v['tool_frame'] or self.desc.tool_frame
        self.dyn.frame_id(self.frame)  # an unknown frame fails at start, naming the known ones
        self.obs = MomentumObserver(self.dyn, v['K_I'], NOMINAL_DT, max_dt=v['max_dt'],
                                    max_residual=v['max_residual'])
        self._threshold = v['contact_threshold']
        log = self.get_logger()
        self.bad_state = Refusals(log.error, 'refused joint state')
        self.gap = FaultCounter(log, 'integrator restarted on a gap in the state stream')
        self.diverged = FaultCounter(log, 'residual diverged: fault latched, integrator restarted')
        self.answered = 0
        self.stamps = StampGuard(int(round(v['max_stamp_lead'] * 1e9)), v['resync_after'])
        clock = self.get_clock()
        self._now_ns = lambda: clock.now().nanoseconds or None
        self.fault: str = ''  # latched: the first divergence, until the node restarts
        self.published = 0            # messages on each of external_torque, external_wrench, contact
        self._last_stamp = -1
        self._hold_until_ns = -1  # contact held True until this stamp after a restart
        # The residual and the wrench estimate in their wire form (robot_impedance.nodes.cdr).
        self._wire_state = JointStateWire(self.desc.joint_names, ('position', 'velocity', 'effort'))
        self._wire_r = JointStateWire(self.desc.joint_names, ('effort',))
        self._wire_w = WrenchStampedWire(WORLD)
        self._r_bytes = self._w_bytes = None     # the last answer (re-sent for a re-sent state)
        self._msg_c = Bool()
        self.pub_r = self.create_publisher(JointState, 'external_torque', CONTROL_QOS)
        self.pub_w = self.create_publisher(WrenchStamped, 'external_wrench', CONTROL_QOS)
        self.pub_c = self.create_publisher(Bool, 'contact', CONTROL_QOS)
        self.pub_status = StatusPublisher(self, 'torque_observer/status')
        self.hot = HotInputs(self)
        self.hot.subscribe(JointState, 'joint_states', self._on_state, raw=True)
        self._spinner = None
        status_timer(self, v['status_period'], self._publish_status)
        self._publish_status()
        log.info(f'torque_observer: {v["robot"]}, K_I {list(v["K_I"])} 1/s, wrench at {self.frame!r}')

    def _publish_status(self) -> None:
        v = self.params.values
        self.pub_status.publish(make_status('torque_observer', not self.fault, self.fault or 'running', {
            'K_I': list(v['K_I']), 'contact_threshold': self._threshold, 'answered': self.answered,
            'last_refusal': self.bad_state.last_reason, 'resent_states': self.stamps.duplicates,
            'refused_states': self.bad_state.count,
            'stale_states': self.stamps.stale, 'future_states': self.stamps.future, 'resyncs': self.stamps.resyncs,
            'gaps': self.gap.count, 'faults': self.diverged.count, 'fault_latched': bool(self.fault),
            'published:external_torque': self.published, 'published:external_wrench': self.published,
            'published:contact': self.published,
            # subscriptions each publisher has matched (the scenario runner waits for them)
            'matched:external_torque': self.pub_r.get_subscription_count(),
            'matched:external_wrench': self.pub_w.get_subscription_count(),
            'matched:contact': self.pub_c.get_subscription_count()}))

    def _configure(self, v) -> None:
        # Validated by ParamSet already; configure() is all-or-nothing regardless.
        self.obs.configure(K_I=v['K_I'], max_dt=v['max_dt'], max_residual=v['max_residual'])
        self._threshold = v['contact_threshold']
        self.stamps.configure(int(round(v['max_stamp_lead'] * 1e9)), v['resync_after'])

    def _publish_answer(self, residual: bool = True) -> None:
        if self._r_bytes is None:
            return                # nothing answered yet
        if residual:
            self.pub_r.publish(self._r_bytes)
        self.pub_w.publish(self._w_bytes)
        self.pub_c.publish(self._msg_c)
        self.published += 1

    def _on_state(self, data: bytes) -> None:
        try:
            stamp = JointStateWire.stamp(data)
        except BadMessage as e:
            self.bad_state(str(e))
            return
        prev = self.stamps.last
        kind = self.stamps.check(stamp, self._now_ns())
        if kind == DUPLICATE:
            if stamp == self._last_stamp:
                self._publish_answer()  # the same answer to a re-sent state
            return
        if kind == STALE:
            return
        if kind == FUTURE:
            self.bad_state(f'stamp {stamp * 1e-9:.6f} s is more than max_stamp_lead '
                           f'{self.params.values["max_stamp_lead"]} s ahead of the newest trusted time')
            return
        try:
            _, q, dq, tau = self._wire_state.read(data, position=True, velocity=True, effort=True)
        except BadMessage as e:
            self.bad_state(str(e))
            self.stamps.last = prev     # a state that cannot be used takes no stamp
            return
        new = self.params.take()
        if new is not None:
            self._configure(new)
        obs = self.obs
        if kind == RESYNC:
            self.get_logger().error(f'joint_states re-synchronised to a new time line at {stamp * 1e-9:.6f} s; '
                                    'integrator restarted there')
            obs.reset(q, dq, stamp * 1e-9)
            self._hold_until_ns = stamp + int(5.0 / float(obs.K_I.min()) * 1e9)
        r = obs.update(stamp * 1e-9, q, dq, tau)  # inputs are finite: BadMessage checked them
        event = obs.last
        if event is Sample.GAP_RESET:
            self.gap(f'{(stamp - self._last_stamp) * 1e-9:.4f} s since the last state (max_dt {obs.max_dt} s)')
        elif event is Sample.DIVERGED:
            bad = obs.diverged_value
            self.diverged(f'‖r‖ = {float(bad @ bad) ** 0.5:.4g} Nm at t = {stamp * 1e-9:.6f} s')
            if not self.fault:
                self.fault = f'residual diverged at t = {stamp * 1e-9:.6f} s'
            self._publish_status()
        if event in (Sample.GAP_RESET, Sample.DIVERGED):
            self._hold_until_ns = stamp + int(5.0 / float(obs.K_I.min()) * 1e9)
        self._last_stamp = stamp
        # The residual is what the controller waits for (law momentum_observer): out
        # first, the wrench estimate (~0.1 ms of math) and the contact flag after it.
        self._r_bytes = self._wire_r.encode(stamp, effort=r)
        self.pub_r.publish(self._r_bytes)
        if r.any():
            w = wrench_from_torque(self.dyn, r, self.frame)  # dyn holds this state (see MomentumObserver)
            self._w_bytes = self._wire_w.encode(stamp, w[:3], w[3:])
        else:
            self._w_bytes = self._wire_w.encode(stamp, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self._msg_c.data = contact_detected(r, self._threshold) or stamp < self._hold_until_ns
        self._publish_answer(residual=False)
        self.answered += 1


def main(args=None):
    raise SystemExit(run_node(TorqueObserver, args=args, spin=False))


if __name__ == '__main__':
    main()
