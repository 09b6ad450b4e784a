"""The `impedance_controller` node: messages in, robot_impedance.control.controller_core
(ControllerCore: every per-tick rule below, as a pure class), messages out.

Subscribes:  joint_states (sensor_msgs/JointState; joints matched by name)
             external_torque (sensor_msgs/JointState effort [Nm]; the torque observer's
                 residual r, stamped with the state it answers; law momentum_observer)
             ee_target (geometry_msgs/PoseStamped, world: the desired tool position)
             ee_wrench (geometry_msgs/WrenchStamped, world axes at the tool: the F/T
                 sensor, stamped with the state it belongs to; law admittance)
             scbf/speed_scale (geometry_msgs/Vector3Stamped: x = reference-speed scale,
                 y = 1 during a protective stop; layer 3, robot_impedance.safety.ssm; with
                 speed_scaling, stamped with the state it answers)
Publishes:   joint_torque_command (sensor_msgs/JointState effort [Nm], stamped with the
                 stamp of the state it answers)
             ee_pose (geometry_msgs/PoseStamped of the tool frame, world)
             task_observer/external_torque (sensor_msgs/JointState effort: τ̂ of the
                 law task_observer)
             controller/status (diagnostic_msgs/DiagnosticStatus, latched)

Each state is answered once: a state whose stamp equals the last one answered (the
simulator re-sending while it waits) gets the same command again without touching
the law's internal state; an older stamp is ignored; stamps from the future,
time lines that restart, duplicates and ee_target values are guarded as
robot_impedance.control.controller_core says (``max_stamp_lead``, ``resync_after``). For the law momentum_observer
the state is answered when the residual with the same stamp has arrived too (for the
law admittance: the ee_wrench with the same stamp; for nullspace scbf: the
supervisor's delta), so a lockstep run is deterministic. Several states may wait
(real time: a newer state comes before the inputs of an older one): the newest
complete one is answered, older ones dropped. A wrench that does not come in time or
is refused (non-finite, other frame) reaches the law as missing/non-finite and the
law holds the tool (its fault is reported).

Every command passes the command limits (robot_impedance.control.command_limits): non-finite
law output replaced by the hold torque, the start-up ramp from the hold torque
g(q) − d M(q) q̇ ("zero torque on top of gravity compensation", with damping), the
torque-rate limit (per second of stamp time; never dt ≤ 0) and the saturation at
each joint's limit.

Safe behaviour when an input is missing (the faults latch on controller/status
until ``~/clear_faults`` (std_srvs/Trigger), which refuses while the cause lasts):
- observer silent (no residual within ``observer_timeout``): the fallback law (the
  same task and null-space impedance toward the trusted targets x_d, q_d without the
  residual: Case I); residuals are used again as soon as they come;
- supervisor silent (no delta within ``observer_timeout``): its safety shutdown, the
  null-space stiffness to ~0 (k_n + Δk_n = 0.01 Nm/rad; q_D is no longer vouched
  for), damping not below nominal; it stays off until ``~/clear_faults``. With
  ``prediction`` predictive the controller does not wait for the delta: the one
  stamped for the state, else the last within ``observer_timeout``, else zero deltas
  before the first (robot_impedance.control.prediction.select_delta), else silent as above;
- joint_states silent for ``state_timeout``: nothing to answer (the robot side applies
  its safe torque); after a stamp gap above ``max_stamp_gap`` the ramp starts again;
- a state that cannot be used (NaN, unknown or missing joints, wrong count): counted,
  logged once per burst and answered with g(q_last) of the last valid configuration
  (gravity compensation, no stiffness; rate limited like any command).
"""
from __future__ import annotations

from robot_impedance.nodes import quiet_start  # noqa: F401,I001 - first: a signal during the imports ends quietly

import numpy as np
from geometry_msgs.msg import PoseStamped, Vector3Stamped, WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from robot_impedance.nodes.cdr import JointStateWire, PoseStampedWire, WrenchStampedWire, header_stamp
from robot_impedance.control.controller_core import ControllerCore
from robot_impedance.control.controller_params import (  # noqa: F401 - re-exported
    LIMIT_KEYS, PARAMS, SEED1_Q_D, SEED1_X_D, check_params)
from robot_impedance.io.msgconv import BadMessage, pose_to_arrays, stamp_to_ns
from robot_impedance.nodes.node_util import (
    CONTROL_QOS, HotInputs, HotLoop, StatusPublisher, make_status, run_node, status_timer)
from robot_impedance.control.params import ParamSet
from robot_impedance.model.robots import load_robot


class ImpedanceController(HotLoop, Node):
    """Messages in, ControllerCore, messages out (the core holds the per-tick logic)."""

    def __init__(self):
        super().__init__('impedance_controller')
        # Defaults per robot (config/robots/<robot>.yaml), law zero only when allowed
        self.params = ParamSet(self, PARAMS, robot_defaults='impedance_controller', check=check_params)
        v = self.params.values
        self.desc = load_robot(v['robot'])
        self.published = {'joint_torque_command': 0, 'ee_pose': 0, 'task_observer/external_torque': 0}
        # Control-rate JointStates in their wire form (robot_impedance.nodes.cdr): the state read,
        # the command and the estimate written without rclpy message objects.
        self._wire_state = JointStateWire(self.desc.joint_names, ('position', 'velocity', 'effort'))
        self._wire_effort = JointStateWire(self.desc.joint_names, ('effort',))
        self._wire_wrench = WrenchStampedWire('world')
        self._wire_pose = PoseStampedWire('world')
        self._cmd_bytes = None       # the last command sent (re-sent for a re-sent state)
        self.pub_cmd = self.create_publisher(JointState, 'joint_torque_command', CONTROL_QOS)
        self.pub_pose = self.create_publisher(PoseStamped, 'ee_pose', CONTROL_QOS)
        self.pub_est = self.create_publisher(JointState, 'task_observer/external_torque', CONTROL_QOS)
        self.pub_status = StatusPublisher(self, 'controller/status')
        clock = self.get_clock()
        self.core = ControllerCore(self.desc, v, self, take_params=self.params.take, log=self.get_logger(),
                                   now_ns=lambda: clock.now().nanoseconds or None)
        self.hot = HotInputs(self)
        # The supervisor's deltas (and layer 3's scales) first: of the messages one wake-up
        # finds, a predictive delta for the next state is taken before that state (HotInputs dispatches in
        # subscription order), so the state finds it.
        self.hot.subscribe(Vector3Stamped, 'scbf/nullspace_delta', self._on_delta)
        self.hot.subscribe(Vector3Stamped, 'scbf/speed_scale', self._on_scale)
        self.hot.subscribe(JointState, 'joint_states', self._on_state, newest_only=True, raw=True)
        self.hot.subscribe(JointState, 'external_torque', self._on_residual, raw=True)
        self.hot.subscribe(PoseStamped, 'ee_target', self._on_target)
        self.hot.subscribe(WrenchStamped, 'ee_wrench', self._on_wrench, raw=True)
        self._spinner = None
        self.create_service(Trigger, '~/clear_faults', self._on_clear_faults)
        status_timer(self, v['status_period'], self._publish_status)
        self.get_logger().info(f'impedance_controller: {v["robot"]}, law {v["law"]}')

    # ------------------------------------------------------------ loop
    _wait_timeout = 0.01

    def _idle(self) -> None:
        self.core.idle()

    @property
    def fault(self) -> str:
        return self.core.fault

    def _on_clear_faults(self, request, response):
        response.success, response.message = self.core.clear_faults()
        self.get_logger().info(f'~/clear_faults: {response.message}')
        self._publish_status()
        return response

    def _publish_status(self) -> None:
        ok, message = self.core.status()
        self.pub_status.publish(make_status('impedance_controller', ok, message, {
            **self.core.counters(),
            **{f'published:{k}': n for k, n in self.published.items()},
            # subscriptions each publisher has matched (the scenario runner waits for them)
            'matched:joint_torque_command': self.pub_cmd.get_subscription_count(),
            'matched:ee_pose': self.pub_pose.get_subscription_count(),
            'matched:task_observer/external_torque': self.pub_est.get_subscription_count()}))

    # ------------------------------------------------------------ inputs (bytes / messages -> arrays)
    def _on_state(self, data: bytes) -> None:
        core = self.core
        core.state_arrived()
        got = self._wire_state.state_input(data, core.bad_state)
        if got is not None:
            core.on_state(*got)

    def _on_residual(self, data: bytes) -> None:
        try:
            stamp = JointStateWire.stamp(data)
        except BadMessage as e:
            self.core.residual_refused(str(e))
            return
        self.core.on_residual(stamp, lambda: self._wire_effort.read(data, effort=True)[3])

    def _on_delta(self, msg: Vector3Stamped) -> None:
        self.core.on_delta(stamp_to_ns(msg.header.stamp), msg.vector.x, msg.vector.y)

    def _on_scale(self, msg: Vector3Stamped) -> None:
        self.core.on_scale(stamp_to_ns(msg.header.stamp), msg.vector.x, msg.vector.y)

    def _on_wrench(self, data: bytes) -> None:
        try:
            stamp = header_stamp(data, WrenchStamped)
        except BadMessage as e:
            self.core.wrench_refused(str(e))
            return

        def read():
            _, frame, force, torque = self._wire_wrench.read(data)
            return frame, np.concatenate([force, torque])
        self.core.on_wrench(stamp, read)

    def _on_target(self, msg: PoseStamped) -> None:
        try:
            _, frame, pos, quat = pose_to_arrays(msg)
        except BadMessage as e:
            self.core.target_refused(str(e))
            return
        self.core.on_target(frame, pos, quat)

    # ------------------------------------------------------------ the core's sink (arrays -> bytes)
    def command(self, stamp: int, tau) -> None:
        self._cmd_bytes = self._wire_effort.encode(stamp, effort=tau)
        self.pub_cmd.publish(self._cmd_bytes)
        self.published['joint_torque_command'] += 1

    def resend_command(self) -> None:
        if self._cmd_bytes is not None:
            self.pub_cmd.publish(self._cmd_bytes)
            self.published['joint_torque_command'] += 1

    def pose(self, stamp: int, p, R) -> None:
        self.pub_pose.publish(self._wire_pose.encode(stamp, p, R))
        self.published['ee_pose'] += 1

    def estimate(self, stamp: int, tau_hat) -> None:
        self.pub_est.publish(self._wire_effort.encode(stamp, effort=tau_hat))
        self.published['task_observer/external_torque'] += 1

    def fault_raised(self) -> None:
        self._publish_status()


def main(args=None):
    raise SystemExit(run_node(ImpedanceController, args=args, spin=False))


if __name__ == '__main__':
    main()
