"""The `torque_observer` node: messages in, robot_impedance.control.observer_core
(ObserverCore: every per-tick rule below, as a pure class), messages out.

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
there, counted; robot_impedance.control.guards). A state that cannot be used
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

from robot_impedance.control.observer_core import (  # noqa: F401 - re-exported
    ANSWER, K_I_MAX, NOMINAL_DT, PARAMS, RESEND, ObserverCore)
from robot_impedance.control.params import ParamSet
from robot_impedance.model.robots import load_robot
from robot_impedance.nodes.cdr import JointStateWire, WrenchStampedWire
from robot_impedance.nodes.node_util import (
    CONTROL_QOS, HotInputs, HotLoop, StatusPublisher, make_status, run_node, status_timer)

WORLD = 'world'


class TorqueObserver(HotLoop, Node):
    """Messages in, ObserverCore, messages out (the core holds the per-tick logic)."""

    def __init__(self):
        super().__init__('torque_observer')
        self.params = ParamSet(self, PARAMS)
        v = self.params.values
        self.desc = load_robot(v['robot'])
        clock = self.get_clock()
        log = self.get_logger()
        self.core = ObserverCore(self.desc, v, take_params=self.params.take, log=log,
                                 now_ns=lambda: clock.now().nanoseconds or None,
                                 fault_raised=self._publish_status)
        self.published = 0            # messages on each of external_torque, external_wrench, contact
        # The state read, the residual and the wrench estimate in their wire form (robot_impedance.nodes.cdr).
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
        log.info(f'torque_observer: {v["robot"]}, K_I {list(v["K_I"])} 1/s, wrench at {self.core.frame!r}')

    @property
    def fault(self) -> str:
        return self.core.fault

    def _publish_status(self) -> None:
        ok, message = self.core.status()
        self.pub_status.publish(make_status('torque_observer', ok, message, {
            **self.core.counters(),
            'published:external_torque': self.published, 'published:external_wrench': self.published,
            'published:contact': self.published,
            # subscriptions each publisher has matched (the scenario runner waits for them)
            'matched:external_torque': self.pub_r.get_subscription_count(),
            'matched:external_wrench': self.pub_w.get_subscription_count(),
            'matched:contact': self.pub_c.get_subscription_count()}))

    def _publish_answer(self, residual: bool = True) -> None:
        if residual:
            self.pub_r.publish(self._r_bytes)
        self.pub_w.publish(self._w_bytes)
        self.pub_c.publish(self._msg_c)
        self.published += 1

    def _on_state(self, data: bytes) -> None:
        core = self.core
        got = self._wire_state.state_input(data, core.bad_state, effort=True)
        if got is None:
            return
        stamp, read = got
        kind = core.on_state(stamp, read)
        if kind == RESEND:
            self._publish_answer()      # the same answer to a re-sent state
        if kind != ANSWER:
            return
        # The residual is what the controller waits for (law momentum_observer): out
        # first, the wrench estimate (~0.1 ms of math) and the contact flag after it.
        self._r_bytes = self._wire_r.encode(stamp, effort=core.r)
        self.pub_r.publish(self._r_bytes)
        w = core.wrench()               # dyn holds this state (see MomentumObserver)
        self._w_bytes = self._wire_w.encode(stamp, w[:3], w[3:])
        self._msg_c.data = core.contact
        self._publish_answer(residual=False)


def main(args=None):
    raise SystemExit(run_node(TorqueObserver, args=args, spin=False))


if __name__ == '__main__':
    main()
