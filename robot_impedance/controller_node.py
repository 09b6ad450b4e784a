"""The `impedance_controller` node: a thin shell around robot_impedance.laws.

Subscribes:  joint_states (sensor_msgs/JointState; joints matched by name)
Publishes:   joint_torque_command (sensor_msgs/JointState effort [Nm], stamped with the
             stamp of the state it answers), ee_pose (geometry_msgs/PoseStamped of the
             tool frame, world), controller/status (diagnostic_msgs/DiagnosticStatus)

Each state is answered once: a state whose stamp equals the last one answered (the
simulator re-sending while it waits) gets the same command again without touching
the law's internal state; an older stamp is ignored. A state that cannot be used
(NaN, unknown or missing joints, wrong count) is counted, logged once per burst and
not answered with a new law output.
"""
from __future__ import annotations

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from .dynamics import Dynamics
from .laws import LAWS, LawInput, make_law
from .msgconv import BadMessage, JointIndex, fill_joint_state, fill_pose, make_joint_state, stamp_to_ns
from .node_util import CONTROL_QOS, LATCHED_QOS, BackgroundSpin, FaultCounter, HotInputs, make_status, run_node
from .params import P, ParamSet
from .robots import ROBOT_NAMES, load_robot

PARAMS = [
    P('robot', 'panda', 'Robot model the controller uses.', choices=ROBOT_NAMES, read_only=True),
    P('law', 'gravity_compensation', 'Control law.', choices=tuple(sorted(LAWS))),
    P('joint_damping', 0.0, 'gravity_compensation: joint damping D in τ = g(q) − D q̇.', lo=0.0, hi=100.0,
      unit='Nm s/rad'),
    P('status_period', 0.5, 'Seconds (node clock) between status messages.', lo=0.01, hi=60.0, unit='s'),
]


class ImpedanceController(Node):
    def __init__(self):
        super().__init__('impedance_controller')
        self.params = ParamSet(self, PARAMS)
        v = self.params.values
        self.desc = load_robot(v['robot'])
        self.dyn = Dynamics(self.desc)
        self.index = JointIndex(self.desc.joint_names)
        self.law = make_law(v['law'], self.dyn, v)
        self.bad_state = FaultCounter(self.get_logger(), 'refused joint state')
        self.answered = 0
        self.stale = 0
        self._last_stamp = -1
        self._msg_cmd = make_joint_state(self.desc.joint_names)
        self._msg_pose = PoseStamped()
        self.pub_cmd = self.create_publisher(JointState, 'joint_torque_command', CONTROL_QOS)
        self.pub_pose = self.create_publisher(PoseStamped, 'ee_pose', CONTROL_QOS)
        self.pub_status = self.create_publisher(DiagnosticStatus, 'controller/status', LATCHED_QOS)
        self.hot = HotInputs(self)
        self.hot.subscribe(JointState, 'joint_states', self._on_state)
        self._spinner = None
        self.create_timer(v['status_period'], self._publish_status)
        self.get_logger().info(f'impedance_controller: {v["robot"]}, law {v["law"]}')

    def run(self) -> int:
        self._spinner = BackgroundSpin(self)
        while rclpy.ok(context=self.context):
            self.hot.wait(0.05)
            self._spinner.check()
        return 0

    def close(self) -> None:
        if self._spinner is not None:
            self._spinner.stop()
        self.hot.destroy()

    def _publish_status(self) -> None:
        v = self.params.values
        self.pub_status.publish(make_status('impedance_controller', True, 'running', {
            'law': v['law'], 'answered': self.answered, 'refused_states': self.bad_state.count,
            'stale_states': self.stale}))

    def _on_state(self, msg: JointState) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp == self._last_stamp:
            self.pub_cmd.publish(self._msg_cmd)  # the same answer to a re-sent state
            return
        if stamp < self._last_stamp:
            self.stale += 1
            return
        try:
            q, dq, _ = self.index.read(msg, position=True, velocity=True)
        except BadMessage as e:
            self.bad_state(str(e))
            return
        new = self.params.take()
        if new is not None:
            self.law = make_law(new['law'], self.dyn, new)
        self.dyn.update(q, dq)
        tau = self.law.compute(LawInput(stamp * 1e-9, q, dq))
        self._last_stamp = stamp
        self.pub_cmd.publish(fill_joint_state(self._msg_cmd, stamp, effort=tau))
        p, R = self.dyn.frame_pose(self.desc.tool_frame)
        self.pub_pose.publish(fill_pose(self._msg_pose, stamp, 'world', p, R))
        self.answered += 1


def main(args=None):
    raise SystemExit(run_node(ImpedanceController, args=args, spin=False))


if __name__ == '__main__':
    main()
