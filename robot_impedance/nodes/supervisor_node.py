"""The `scbf_supervisor` node: seed 2's QP (45) behind ROS topics; messages in,
robot_impedance.safety.supervisor_core (SupervisorCore: every per-tick rule below, as a
pure class), messages out.

Subscribes:  joint_states (sensor_msgs/JointState; joints by name)
             head_pose (geometry_msgs/PoseStamped; the operator's head, frame ``head_frame``)
Publishes (each stamped with the stamp of the state it is for: with ``prediction``
synchronous the state it answers, with predictive the next state, which it predicts
from the one it answers; robot_impedance.control.prediction, docs/SEED2.md §prediction):
             scbf/nullspace_delta (geometry_msgs/Vector3Stamped: x = Δk_n [Nm/rad],
                 y = Δd_n [Nm s/rad], z = 1 while the shutdown action applies (latched, or
                 before the first head pose), else 0)
             scbf/state (sensor_msgs/JointState used as a stamped record of named values,
                 in ``position``: see STATE_FIELDS)
             scbf_supervisor/status (diagnostic_msgs/DiagnosticStatus, latched)
Services:    ~/reset (std_srvs/Trigger): clears a shutdown (the tank keeps its energy)

Per state: the controller's nominal law (the same CartesianNullspaceCompliance with
the same parameters, Δ = 0) gives k^d = τ^d − g(q) (τ_ext taken as 0) and the
null-space terms; the SafetySupervisor (robot_impedance.safety.supervisor) builds the barrier rows
(31)–(34) for every capsule, the tank row (41)–(43), positivity (44), solves the QP
(45) (parameter ``qp_solver``: the compiled exact 2-D solve by default, or ProxSuite
certified by it) and the answer is published.

Stamps (robot_impedance.control.guards): a state stamped more than
``max_stamp_lead`` ahead of the node clock or of the last accepted state is refused
(counted); after ``resync_after`` consecutive out-of-order states, each newer than the
one before, the supervisor re-synchronises to the new time line. A head pose stamped
more than ``max_stamp_lead`` after the newest state (before the first state: the node
clock) is refused and counted, never taken as the newest pose; an older head pose
than the newest is dropped (counted), and ``resync_after`` consecutive older ones
are a new time line; a second head pose with the same stamp is counted and dropped.

With ``head_source`` trajectory the head is ``head_trajectory`` sampled at each
state's stamp (head_pose is then unused). Otherwise the head is taken as UNKNOWN
(which the supervisor treats as the worst case: the safety shutdown of the null-space
motion while unknown, never "far away"; it recovers as SafetySupervisor says) when its pose
is non-finite, in another frame than ``head_frame``, older than ``head_max_age``
(state stamp − head stamp), missing, or when it jumped faster than
``head_max_speed`` since the previous pose.
"""
from __future__ import annotations

from robot_impedance.nodes import quiet_start  # noqa: F401,I001 - first: a signal during the imports ends quietly

from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from robot_impedance.control.params import ParamSet
from robot_impedance.io.msgconv import BadMessage, fill_joint_state, make_joint_state, pose_to_arrays, set_stamp
from robot_impedance.model.robots import load_robot
from robot_impedance.nodes.cdr import JointStateWire
from robot_impedance.nodes.node_util import (CONTROL_QOS, HotInputs, HotLoop, StatusPublisher, make_status, run_node,
                                             status_timer)
from robot_impedance.safety.supervisor_core import (  # noqa: F401 - re-exported
    ANSWER, PARAMS, QP_STATUS_CODES, RESEND, STATE_FIELDS, SupervisorCore, configure_predictor, load_capsules,
    make_predictor, supervisor_params)


class ScbfSupervisor(HotLoop, Node):
    """Messages in, SupervisorCore, messages out (the core holds the per-tick logic)."""

    def __init__(self):
        super().__init__('scbf_supervisor')
        self.params = ParamSet(self, PARAMS, robot_defaults='scbf_supervisor')
        v = self.params.values
        self.desc = load_robot(v['robot'])
        self._wire_state = JointStateWire(self.desc.joint_names, ('position', 'velocity', 'effort'))
        clock = self.get_clock()
        log = self.get_logger()
        self.core = SupervisorCore(self.desc, v, take_params=self.params.take, log=log,
                                   now_ns=lambda: clock.now().nanoseconds or None)
        self.published = {'scbf/nullspace_delta': 0, 'scbf/state': 0, 'scbf/speed_scale': 0}
        self._msg_delta = Vector3Stamped()
        self._msg_state = make_joint_state(STATE_FIELDS)
        self._msg_scale = Vector3Stamped()
        self.pub_scale = self.create_publisher(Vector3Stamped, 'scbf/speed_scale', CONTROL_QOS)
        self.pub_delta = self.create_publisher(Vector3Stamped, 'scbf/nullspace_delta', CONTROL_QOS)
        self.pub_state = self.create_publisher(JointState, 'scbf/state', CONTROL_QOS)
        self.pub_status = StatusPublisher(self, 'scbf_supervisor/status')
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.hot = HotInputs(self)
        self.hot.subscribe(JointState, 'joint_states', self._on_state, newest_only=True, raw=True)
        self.hot.subscribe(PoseStamped, 'head_pose', self._on_head)
        self._spinner = None
        status_timer(self, v['status_period'], self._publish_status)
        log.info(f'scbf_supervisor: {v["robot"]}, {len(self.core.sup.capsules)} capsules, '
                 f'monitor only {list(v["monitor_only"])}')

    def _on_reset(self, request, response):
        self.core.request_reset()
        response.success, response.message = True, 'shutdown cleared at the next state'
        return response

    def _publish_status(self) -> None:
        ok, message = self.core.status()
        self.pub_status.publish(make_status('scbf_supervisor', ok, message, {
            **self.core.counters(),
            **{f'published:{k}': n for k, n in self.published.items()},
            # subscriptions each publisher has matched (the scenario runner waits for them)
            'matched:scbf/nullspace_delta': self.pub_delta.get_subscription_count(),
            'matched:scbf/state': self.pub_state.get_subscription_count(),
            'matched:scbf/speed_scale': self.pub_scale.get_subscription_count()}))

    # ------------------------------------------------------------ inputs (messages -> arrays)
    def _on_head(self, msg: PoseStamped) -> None:
        try:
            stamp, frame, pos, _ = pose_to_arrays(msg)
        except BadMessage as e:
            self.core.head_refused(str(e))
            return
        self.core.on_head(stamp, frame, pos)

    def _on_state(self, data: bytes) -> None:
        core = self.core
        got = self._wire_state.state_input(data, core.bad_state)
        if got is None:
            return
        kind = core.on_state(*got)
        if kind == RESEND:        # the same answer to a re-sent state
            self.pub_delta.publish(self._msg_delta)
            self.published['scbf/nullspace_delta'] += 1
            if core.layer is not None:
                self.pub_scale.publish(self._msg_scale)
                self.published['scbf/speed_scale'] += 1
        if kind != ANSWER:
            return
        a = core.answer
        self._publish_delta(a.out, a.z, shutdown=a.shutdown)
        if a.scale is not None:
            self._publish_scale(a.stamp, *a.scale)
        if a.result is not None:
            self.pub_state.publish(fill_joint_state(self._msg_state, a.out, position=core.state_record(a.result)))
            self.published['scbf/state'] += 1

    # ------------------------------------------------------------ answers (arrays -> messages)
    def _publish_delta(self, stamp: int, z, *, shutdown: bool) -> None:
        m = self._msg_delta
        set_stamp(m.header, stamp)
        m.header.frame_id = ''
        m.vector.x, m.vector.y = float(z[0]), float(z[1])
        m.vector.z = 1.0 if shutdown else 0.0
        self.pub_delta.publish(m)
        self.published['scbf/nullspace_delta'] += 1

    def _publish_scale(self, stamp: int, scale: float, stop: bool, separation: float) -> None:
        m = self._msg_scale
        set_stamp(m.header, stamp)
        m.header.frame_id = ''
        m.vector.x, m.vector.y, m.vector.z = float(scale), 1.0 if stop else 0.0, float(separation)
        self.pub_scale.publish(m)
        self.published['scbf/speed_scale'] += 1


def main(args=None):
    raise SystemExit(run_node(ScbfSupervisor, args=args, spin=False))


if __name__ == '__main__':
    main()
