"""The `scbf_supervisor` node: seed 2's QP (45) behind ROS topics.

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
null-space terms; the SafetySupervisor (robot_impedance.safety.scbf) builds the barrier rows
(31)–(34) for every capsule, the tank row (41)–(43), positivity (44), solves the QP
(45) (parameter ``qp_solver``: the compiled exact 2-D solve by default, or ProxSuite
certified by it) and the answer is published.

Stamps (robot_impedance.control.guards.StampGuard): a state stamped more than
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

import math

import numpy as np
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from robot_impedance.safety.capsules import capsules_from_dict, default_capsules
from robot_impedance.control.controller_core import LIMIT_KEYS
from robot_impedance.nodes.controller_node import PARAMS as CONTROLLER_PARAMS
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.control.laws import CartesianNullspaceCompliance, LawInput
from robot_impedance.nodes.cdr import JointStateWire
from robot_impedance.control.guards import DUPLICATE, FUTURE, RESYNC, STALE, Refusals, StampGuard
from robot_impedance.io.msgconv import BadMessage, fill_joint_state, make_joint_state, pose_to_arrays, set_stamp
from robot_impedance.nodes.node_util import (CONTROL_QOS, HotInputs, HotLoop, StatusPublisher, make_status, run_node,
                                             status_timer)
from robot_impedance.control.params import P, ParamSet
from robot_impedance.model.robots import ROBOT_NAMES, load_robot
from robot_impedance.safety.ssm import (
    SUPERVISOR_PARAMS as SSM_PARAMS, NullspaceHold, ScaleFollower, SeparationLayer, nominal_with_hold,
    scaled_reference_torque, ssm_params)
from robot_impedance.safety.scbf import QP_SOLVERS, BarrierParams, SafetySupervisor, SupervisorParams, TankParams

_BP, _TP, _SP = BarrierParams(), TankParams(), SupervisorParams()
# The node's finite bounds (the pure core's default is the seed's: none).
_SP_NODE = {'k_max': 200.0, 'd_max': 13.0}

STATE_FIELDS = ('h_min', 'h_min_link', 'distance_min', 'tank_energy', 'constraint_active', 'qp_status',
                'k_n', 'd_n', 'solve_time_us', 'step_time_us', 'shutdown')
QP_STATUS_CODES = {'solved': 0, 'infeasible': 1, 'max_iter': 2, 'failed': 3, 'head_unknown': 4, 'shutdown': 5,
                   'relaxed': 6}

# The controller's specs the supervisor declares too (one spec each): the nominal law's
# gains, the prediction mode and (predictive) the controller's null-space variant and
# command limits it predicts the command with (its own nominal law is always 'compliance').
_SHARED = ('tool_frame', 'K_t', 'K_r', 'D_t', 'D_r', 'k_n', 'd_n', 'pose_waypoints', 'decouple_task', 'prediction',
           'nullspace', *LIMIT_KEYS)

PARAMS = [
    P('robot', 'panda', 'Robot model.', choices=ROBOT_NAMES, read_only=True),
    *[s for s in CONTROLLER_PARAMS if s.name in _SHARED],
    P('control_period', 0.001, 'Control period t_f − t_s of eqs. (42)–(43).', lo=1e-5, hi=0.1, unit='s',
      read_only=True),
    # Defaults: BarrierParams / TankParams / SupervisorParams (robot_impedance.safety.scbf), the one source.
    P('a_br', _BP.a_br, 'Braking acceleration a_br of eq. (31).', lo=1e-3, hi=100.0, unit='m/s^2'),
    P('r_o', _BP.r_o, 'Protective radius of the head r_o (D_s,i = r_r,i + r_o).', lo=0.0, hi=2.0, unit='m'),
    P('link_margin', _BP.link_margin, 'r_r,i = capsule radius + link_margin.', lo=0.0, hi=1.0, unit='m'),
    P('gamma', _BP.gamma, 'γ of the condition ḣ + γ h^ω ≥ 0 (eq. 32).', lo=1e-3, hi=1e4),
    P('omega', _BP.omega, 'ω of the condition ḣ + γ h^ω ≥ 0 (eq. 32).', lo=0.1, hi=10.0),
    P('beta', _SP.beta, 'β of W_z = diag(1, β) (eq. 28).', lo=1e-6, hi=1e6),
    P('T0', _TP.T0, 'Initial tank energy T(0) (eq. 38).', lo=1e-6, hi=1e6, unit='J', read_only=True),
    P('delta', _TP.delta, 'Minimum tank energy δ (eq. 38).', lo=1e-9, hi=1e6, unit='J', read_only=True),
    P('alpha', _TP.alpha, 'α of the Lyapunov cross term (eqs. 18, 39); with alpha_adapt its ceiling.', lo=1e-6,
      hi=1e3, unit='1/s'),
    P('alpha_adapt', _SP.alpha_adapt, 'α = min(alpha, alpha_margin × the bound of eq. (19) at the applied gains).'),
    P('tank_pricing', _TP.pricing, 'Stiffness change priced with ‖ZΔq‖² (nullspace) or ‖Δq‖² (joint, eq. 40 '
      'literally).', choices=('nullspace', 'joint')),
    P('eps_k', _SP.eps_k, 'k_n + Δk_n ≥ eps_k (eq. 44).', lo=1e-9, hi=1e3, unit='Nm/rad'),
    P('eps_d', _SP.eps_d, 'd_n + Δd_n ≥ eps_d (eq. 44).', lo=1e-9, hi=1e3, unit='Nm s/rad'),
    P('k_max', _SP_NODE['k_max'], 'Upper bound of k_n + Δk_n (not in the seed; keeps the loop bounded).', lo=1e-3,
      hi=1e6, unit='Nm/rad'),
    P('d_max', _SP_NODE['d_max'], 'Upper bound of d_n + Δd_n: the discrete-time damping limit, λ_min(M_N)/dt ≈ '
      '13 Nm s/rad for the Panda at 1 kHz (docs/SEED2.md).', lo=1e-3, hi=1e6, unit='Nm s/rad'),
    P('activation_distance', _SP.activation_distance, 'A link row is in the QP only within this distance beyond '
      'its safety distance.', lo=0.0, hi=100.0, unit='m'),
    P('authority_min', _SP.authority_min, "Rows with less null-space authority (‖A'_BF‖ / ‖A_BF‖ ‖B‖) are "
      'reported, not put in the QP.', lo=0.0, hi=0.999),
    P('relaxed', _SP.relaxed, 'Infeasible QP: apply the least-violating solution of the slack-relaxed QP.'),
    P('latch', _SP.latch, 'A shutdown stays until ~/reset (else it recovers by hysteresis).'),
    P('recover_margin', _SP.recover_margin, 'Recovery: every h_i at least this ...', lo=0.0, hi=10.0, unit='m/s'),
    P('recover_hold', _SP.recover_hold, '... for this long.', lo=0.0, hi=60.0, unit='s'),
    P('monitor_only', ['panda_link7', 'panda_hand'],
      'Links whose barrier is reported but not constrained (rigid with the task frame: the null space '
      'cannot move them).', read_only=True),
    P('capsules_file', '', "YAML {link: {p0, p1, radius}} of the capsule model; '' = the fitted defaults.",
      read_only=True),
    P('head_frame', 'world', 'The frame head_pose must be in.', read_only=True),
    P('head_source', 'topic', "Where the head comes from: the head_pose topic, or (trajectory) the scripted "
      "head_trajectory sampled at each state's stamp (lockstep: by sim time, so load cannot create gaps).",
      choices=('topic', 'trajectory'), read_only=True),
    P('head_trajectory', '', 'head_source trajectory: a YAML waypoint file, a path or a name in config/heads '
      '(trajectory time = state stamp).', read_only=True),
    P('head_max_age', 0.1, 'A head pose older than this (state stamp − head stamp) is unknown.', lo=1e-4,
      hi=60.0, unit='s'),
    P('head_max_speed', 2.0, 'A head jump faster than this is implausible: unknown.', lo=0.01, hi=100.0,
      unit='m/s'),
    P('max_stamp_lead', 0.5, 'A state or head pose stamped more than this ahead of the newest trusted time (the '
      'last state, or the node clock) is refused and counted.', lo=1e-4, hi=3600.0, unit='s'),
    P('resync_after', 10, 'This many consecutive refused (older or future) stamps of a stream, each newer than '
      'the one before, are a new time line: the supervisor re-synchronises to it (counted).', lo=1, hi=100000),
    P('prediction_torque_error', 1e-9, 'Predictive mode: the bound δ_τ of ‖τ − τ̂‖ (the applied command less the '
      'predicted one, model mismatch included) the barrier margin covers (docs/SEED2.md eq. P0).', lo=0.0, hi=1e3,
      unit='Nm'),
    P('prediction_margin_factor', 2.0, 'Predictive mode: c of eq. P5, the first-order error bound times this.',
      lo=1.0, hi=1e3),
    P('qp_solver', 'exact', 'QP (45) solver: exact (the compiled exact 2-D vertex solve) or proxsuite '
      '(ProxSuite, its answer certified by the exact solve).', choices=QP_SOLVERS),
    P('status_period', 0.5, 'Seconds between status messages.', lo=0.01, hi=60.0, unit='s'),
    *SSM_PARAMS,
]


def _supervisor_params(v) -> SupervisorParams:
    return SupervisorParams(
        barrier=BarrierParams(a_br=v['a_br'], r_o=v['r_o'], link_margin=v['link_margin'], gamma=v['gamma'],
                              omega=v['omega']),
        tank=TankParams(T0=v['T0'], delta=v['delta'], alpha=v['alpha'], pricing=v['tank_pricing']),
        k_n=v['k_n'], d_n=v['d_n'], dt=v['control_period'], beta=v['beta'], eps_k=v['eps_k'], eps_d=v['eps_d'],
        k_max=v['k_max'], d_max=v['d_max'], qp_solver=v['qp_solver'], activation_distance=v['activation_distance'],
        authority_min=v['authority_min'], relaxed=v['relaxed'], latch=v['latch'], recover_margin=v['recover_margin'],
        recover_hold=v['recover_hold'], alpha_adapt=v['alpha_adapt'])


def make_predictor(dyn, law, sup, v):
    """The predictive mode's PredictiveSupervisor (robot_impedance.control.prediction) from the
    node's parameter snapshot ``v`` (the in-process loop builds it with this too)."""
    from robot_impedance.control.prediction import PredictiveSupervisor
    return PredictiveSupervisor(dyn, law, sup, v, dt=v['control_period'], torque_error=v['prediction_torque_error'],
                                factor=v['prediction_margin_factor'], tool_frame=v['tool_frame'],
                                task_damping=(v['D_t'], v['D_r']), d_max=v['d_max'], variant=v['nullspace'])


def _configure_predictor(pred, v) -> None:
    pred.configure(dt=v['control_period'], torque_error=v['prediction_torque_error'],
                   factor=v['prediction_margin_factor'], task_damping=(v['D_t'], v['D_r']), d_max=v['d_max'],
                   limits=v, variant=v['nullspace'], k_n=v['k_n'])


def load_capsules(desc, path: str):
    if not path:
        return default_capsules(desc)
    import yaml
    with open(path) as f:
        return capsules_from_dict(yaml.safe_load(f))


class ScbfSupervisor(HotLoop, Node):
    def __init__(self):
        super().__init__('scbf_supervisor')
        self.params = ParamSet(self, PARAMS, robot_defaults='scbf_supervisor')
        v = self.params.values
        self.desc = load_robot(v['robot'])
        self.dyn = Dynamics(self.desc)
        self._wire_state = JointStateWire(self.desc.joint_names, ('position', 'velocity', 'effort'))
        law_p = dict(v)
        law_p['nullspace'] = 'compliance'
        self.law = CartesianNullspaceCompliance(self.dyn, v['tool_frame'], law_p)
        self.sup = SafetySupervisor(self.dyn, load_capsules(self.desc, v['capsules_file']), _supervisor_params(v),
                                    monitor_only=tuple(x for x in v['monitor_only'] if x))
        # Layer 3 (robot_impedance.safety.ssm): the separation monitor and the task time the
        # controller follows (the nominal law is sampled at it, as the controller's).
        self.layer = (SeparationLayer(self.dyn, self.sup.capsules, ssm_params(v, v['control_period']),
                                      links=tuple(x for x in v['ssm_links'] if x), r_o=v['r_o'],
                                      resume_rate=v['ssm_resume_rate'])
                      if v['ssm'] else None)
        self.follower = ScaleFollower(int(round(v['control_period'] * 1e9)))
        self.hold = NullspaceHold()     # the stop's held configuration, as the controller's
        self._row_state = None
        self._scale_log = 0
        self.predictor = make_predictor(self.dyn, self.law, self.sup, v) if v['prediction'] == 'predictive' else None
        if self.predictor is not None and self.layer is not None:
            # The predictive mode predicts the delta only: layer 3 runs with the synchronous
            # supervisor (the in-process loop refuses the pair the same way).
            self.get_logger().error('ssm (layer 3) needs prediction: synchronous; layer 3 is off')
            self.layer = None
        log = self.get_logger()
        self.bad_state = Refusals(log.error, 'refused joint state')
        self.bad_head = Refusals(log.error, 'refused head pose')
        self.answered = 0
        self.published = {'scbf/nullspace_delta': 0, 'scbf/state': 0, 'scbf/speed_scale': 0}
        self.unknown_head_ticks = 0
        lead = int(round(v['max_stamp_lead'] * 1e9))
        self.stamps = StampGuard(lead, v['resync_after'])        # joint_states
        self.head_stamps = StampGuard(lead, v['resync_after'])   # head_pose
        clock = self.get_clock()
        self._now_ns = lambda: clock.now().nanoseconds or None
        self._last_stamp = -1
        self._head = None       # (stamp_ns, position)
        self._head_prev = None
        self._head_jump = False
        self._head_seen = False
        self._reset_requested = False
        self._head_traj = None
        if v['head_source'] == 'trajectory':
            from robot_impedance.sim.head_trajectory import load_yaml
            self._head_traj = load_yaml(v['head_trajectory'])
        self.last = None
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
        log.info(f'scbf_supervisor: {v["robot"]}, {len(self.sup.capsules)} capsules, '
                 f'monitor only {list(v["monitor_only"])}')

    def _on_reset(self, request, response):
        self._reset_requested = True
        response.success, response.message = True, 'shutdown cleared at the next state'
        return response

    def _publish_status(self) -> None:
        last = self.last
        values = {'answered': self.answered, 'refused_states': self.bad_state.count,
                  'refused_head_poses': self.bad_head.count, 'unknown_head_ticks': self.unknown_head_ticks,
                  'stale_states': self.stamps.stale, 'future_states': self.stamps.future,
                  'resyncs': self.stamps.resyncs, 'stale_head_poses': self.head_stamps.stale,
                  'future_head_poses': self.head_stamps.future, 'duplicate_head_poses': self.head_stamps.duplicates,
                  'head_resyncs': self.head_stamps.resyncs, 'prediction': self.params.values['prediction'],
                  'last_refusal': self.bad_head.last_reason or
                  self.bad_state.last_reason,
                  **{f'published:{k}': n for k, n in self.published.items()},
                  # subscriptions each publisher has matched (the scenario runner waits for them)
                  'matched:scbf/nullspace_delta': self.pub_delta.get_subscription_count(),
                  'matched:scbf/state': self.pub_state.get_subscription_count(),
                  'matched:scbf/speed_scale': self.pub_scale.get_subscription_count()}
        if self.layer is not None:
            values.update(protective_stops=self.layer.stops, protective_stop_ticks=self.layer.stopped_ticks,
                          scaled_ticks=self.layer.scaled_ticks)
        pred = self.predictor
        if pred is not None:
            values.update(prediction_violations=pred.violations, prediction_error_v=f'{pred.error_v:.3g}',
                          prediction_bound_v=f'{pred.bound_v:.3g}', prediction_max_ratio=f'{pred.max_ratio:.3g}')
        ok = True
        if last is not None:
            values.update(status=last.status.value, shutdown=last.shutdown, reason=last.reason,
                          h_min=f'{last.h_min:.6g}', tank_energy=f'{last.tank_energy:.6g}')
            ok = not last.shutdown
        self.pub_status.publish(make_status('scbf_supervisor', ok, last.reason if last and last.reason else 'running',
                                            values))

    # ------------------------------------------------------------ inputs
    def _on_head(self, msg: PoseStamped) -> None:
        v = self.params.values
        try:
            stamp, frame, pos, _ = pose_to_arrays(msg)
            if frame != v['head_frame']:
                raise BadMessage(f'frame {frame!r} is not {v["head_frame"]!r}')
        except BadMessage as e:
            self.bad_head(str(e))
            self._head = None   # a broken measurement leaves the head unknown, not where it was
            return
        trusted = self.stamps.last if self.stamps.last is not None else self._now_ns()
        kind = self.head_stamps.check(stamp, trusted, own=False)
        if kind in (DUPLICATE, STALE):
            return  # out of order or a second one of a stamp: only the newest valid sample is used
        if kind == FUTURE:
            self.bad_head(f'stamp {stamp * 1e-9:.6f} s is more than max_stamp_lead {v["max_stamp_lead"]} s ahead of '
                          'the newest state')
            return
        if kind == RESYNC:
            self.get_logger().error(f'head_pose re-synchronised to a new time line at {stamp * 1e-9:.6f} s')
            self._head = self._head_prev = None
            self._head_jump = False
        if self._head is not None and stamp > self._head[0]:
            speed = float(np.linalg.norm(pos - self._head[1])) / ((stamp - self._head[0]) * 1e-9)
            self._head_jump = speed > v['head_max_speed']
            if self._head_jump:
                self.bad_head(f'head jumped at {speed:.2f} m/s > {v["head_max_speed"]} m/s')
        elif self._head is not None and stamp <= self._head[0]:
            return  # out of order: only the newest valid sample is used
        self._head_prev, self._head = self._head, (stamp, pos)

    def _head_for(self, stamp: int):
        """(position, velocity) of the head for the state at ``stamp``, or (None, None)
        when unknown (the worst case)."""
        v = self.params.values
        if self._head_traj is not None:   # scripted, sampled by the state's (sim) time
            t = stamp * 1e-9
            return (np.asarray(self._head_traj.position(t), dtype=float),
                    np.asarray(self._head_traj.velocity(t), dtype=float))
        if self._head is None or self._head_jump:
            return None, None
        age = (stamp - self._head[0]) * 1e-9
        if age > v['head_max_age']:
            return None, None
        vel = None
        if self._head_prev is not None:
            dt = (self._head[0] - self._head_prev[0]) * 1e-9
            if 0 < dt <= v['head_max_age']:
                vel = (self._head[1] - self._head_prev[1]) / dt
        return self._head[1], vel

    def _publish_delta(self, stamp: int, z, *, waiting: bool) -> None:
        m = self._msg_delta
        set_stamp(m.header, stamp)
        m.header.frame_id = ''
        m.vector.x, m.vector.y = float(z[0]), float(z[1])
        m.vector.z = 1.0 if waiting else 0.0
        self.pub_delta.publish(m)
        self.published['scbf/nullspace_delta'] += 1

    def _publish_scale(self, stamp: int, scale: float, stop: bool, separation: float) -> None:
        m = self._msg_scale
        set_stamp(m.header, stamp)
        m.header.frame_id = ''
        m.vector.x, m.vector.y, m.vector.z = float(scale), 1.0 if stop else 0.0, float(separation)
        self.pub_scale.publish(m)
        self.published['scbf/speed_scale'] += 1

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
                self.pub_delta.publish(self._msg_delta)
                self.published['scbf/nullspace_delta'] += 1
                if self.layer is not None:
                    self.pub_scale.publish(self._msg_scale)
                    self.published['scbf/speed_scale'] += 1
            return
        if kind == STALE:
            return
        if kind == FUTURE:
            self.bad_state(f'stamp {stamp * 1e-9:.6f} s is more than max_stamp_lead '
                           f'{self.params.values["max_stamp_lead"]} s ahead of the newest trusted time')
            return
        if kind == RESYNC:
            self.get_logger().error(f'joint_states re-synchronised to a new time line at {stamp * 1e-9:.6f} s')
        try:
            _, q, dq, _ = self._wire_state.read(data, position=True, velocity=True)
        except BadMessage as e:
            self.bad_state(str(e))
            self.stamps.last = prev     # a state that cannot be used takes no stamp
            return
        new = self.params.take()
        if new is not None:
            law_p = dict(new)
            law_p['nullspace'] = 'compliance'
            self.law.configure(law_p)
            self.sup.configure(_supervisor_params(new))   # whole, at this tick; tank and latch kept
            if self.predictor is not None:
                _configure_predictor(self.predictor, new)
            lead = int(round(new['max_stamp_lead'] * 1e9))
            self.stamps.configure(lead, new['resync_after'])
            self.head_stamps.configure(lead, new['resync_after'])
            if self.layer is not None:
                self.layer.configure(ssm_params(new, new['control_period']), new['r_o'], new['ssm_resume_rate'])
        if self._reset_requested:
            self._reset_requested = False
            self.sup.reset()
            self.get_logger().info('shutdown cleared by ~/reset')
        pred = self.predictor
        # Synchronous: the answer for this state. Predictive: the answer for the next
        # state, predicted from this one (robot_impedance.control.prediction), stamped for it.
        out = stamp if pred is None else stamp + pred.dt_ns
        if pred is None:
            self.dyn.update(q, dq)
        else:
            pred.check(stamp, q, dq)
        head, head_vel = self._head_for(out)
        if head is None:
            self.unknown_head_ticks += 1
        waiting = head is None and not self._head_seen
        # Layer 3 first (it needs no QP: the previous tick's row states name the links
        # without authority), so the nominal law below is sampled at the task time the
        # controller will use for this state.
        l3 = None
        if self.layer is not None:
            if waiting:
                scale, stop, sep = 0.0, True, math.nan
            else:
                l3 = self.layer.step(head, head_vel, self._row_state)
                scale, stop, sep = l3.scale, l3.stop, l3.separation
                if stop and l3.reason and self._scale_log == 0:
                    self.get_logger().warning(f'protective stop: {l3.reason}')
                self._scale_log = 1 if stop else 0
            t_task, s_ref = self.follower.advance(stamp, scale, stop)
        else:
            t_task, s_ref, stop = stamp * 1e-9, 1.0, False
        if pred is None:
            tau_d, terms, dq_err = self.law.nominal(LawInput(t_task, q, dq))
            corr = scaled_reference_torque(self.law, t_task, s_ref)
            if corr is not None:
                tau_d = tau_d + corr
            if self.layer is not None:
                tau_d, dq_err = nominal_with_hold(self.law, self.hold, q, t_task, s_ref, stop, tau_d, terms, dq_err)
        if waiting:
            # Before the first head pose: the shutdown action, not latched (nothing has
            # failed yet; the null space simply does not move toward q_D), and layer 3's stop.
            z = self.sup.shutdown_z()
            if pred is not None:
                pred.answered(z)
            self._publish_delta(out, z, waiting=True)
            if self.layer is not None:
                self._publish_scale(stamp, 0.0, True, math.nan)
            self._last_stamp = stamp
            return
        self._head_seen = True
        if pred is None:
            res = self.sup.step(terms, dq_err, tau_d - self.dyn.gravity(), head, head_vel=head_vel,
                                hold=bool(stop) and self.layer is not None)
        else:
            _, res = pred.step(stamp, q, dq, lambda t: (head, head_vel))
        if res.shutdown and (self.last is None or not self.last.shutdown):
            self.get_logger().error(f'safety shutdown of the null-space motion: {res.reason}')
        self.last = res
        self._row_state = res.row_state
        self._last_stamp = stamp
        self._publish_delta(out, res.z, waiting=res.shutdown)
        if self.layer is not None:
            self._publish_scale(stamp, scale, stop, sep)
        bf_active = bool(np.any(res.active[:len(self.sup.capsules)])) if res.active is not None else False
        link_idx = (self.desc.link_names.index(res.h_min_link) if res.h_min_link in self.desc.link_names
                    else (-1 if res.h_min_link is None else len(self.desc.link_names)))
        vals = [res.h_min, link_idx, res.distance_min, res.tank_energy, float(bf_active),
                QP_STATUS_CODES.get(res.status.value, -1), res.k_n, res.d_n, res.solve_time_us, res.step_time_us,
                float(res.shutdown)]
        # NaN stands for "unknown" (h_min and the distance when the head is unknown).
        self.pub_state.publish(fill_joint_state(self._msg_state, out,
                                                position=[v if math.isfinite(v) else math.nan
                                                          for v in map(float, vals)]))
        self.published['scbf/state'] += 1
        self.answered += 1


def main(args=None):
    raise SystemExit(run_node(ScbfSupervisor, args=args, spin=False))


if __name__ == '__main__':
    main()
