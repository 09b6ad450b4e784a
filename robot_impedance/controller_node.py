"""The `impedance_controller` node: a thin shell around robot_impedance.laws.

Subscribes:  joint_states (sensor_msgs/JointState; joints matched by name)
             external_torque (sensor_msgs/JointState effort [Nm]; the torque observer's
                 residual r, stamped with the state it answers; law momentum_observer)
             ee_target (geometry_msgs/PoseStamped, world: the desired tool position)
             ee_wrench (geometry_msgs/WrenchStamped, world axes at the tool: the F/T
                 sensor, stamped with the state it belongs to; law admittance)
Publishes:   joint_torque_command (sensor_msgs/JointState effort [Nm], stamped with the
                 stamp of the state it answers)
             ee_pose (geometry_msgs/PoseStamped of the tool frame, world)
             task_observer/external_torque (sensor_msgs/JointState effort: τ̂ of the
                 law task_observer)
             controller/status (diagnostic_msgs/DiagnosticStatus, latched)

Each state is answered once: a state whose stamp equals the last one answered (the
simulator re-sending while it waits) gets the same command again without touching
the law's internal state; an older stamp is ignored. For the law momentum_observer
the state is answered when the residual with the same stamp has arrived too (for the
law admittance: the ee_wrench with the same stamp; for nullspace scbf: the
supervisor's delta), so a lockstep run is deterministic. Several states may wait
(real time: a newer state comes before the inputs of an older one): the newest
complete one is answered, older ones dropped. A wrench that does not come in time or
is refused (non-finite, other frame) reaches the law as missing/non-finite and the
law holds the tool (its fault is reported).

Every command passes the command limits (robot_impedance.command_limits): non-finite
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
  for), damping not below nominal; it stays off until ``~/clear_faults``;
- joint_states silent for ``state_timeout``: nothing to answer (the robot side applies
  its safe torque); after a stamp gap above ``max_stamp_gap`` the ramp starts again;
- a state that cannot be used (NaN, unknown or missing joints, wrong count): counted,
  logged once per burst and answered with g(q_last) of the last valid configuration
  (gravity compensation, no stiffness; rate limited like any command).
"""
from __future__ import annotations

import threading
import time

import numpy as np
from geometry_msgs.msg import PoseStamped, Vector3Stamped, WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from .admittance import PARAMS as ADMITTANCE_PARAMS
from .command_limits import CommandLimiter, LawHost, LimitParams, Watchdog, hold_torque
from .dynamics import Dynamics
from .laws import LAWS, LawInput, make_law
from .cdr import JointStateWire, PoseStampedWire, WrenchStampedWire, header_stamp
from .msgconv import BadMessage, pose_to_arrays, stamp_to_ns
from .node_util import (CONTROL_QOS, FaultCounter, HotInputs, HotLoop, StatusPublisher, make_status, run_node,
                        status_timer)
from .params import P, ParamSet
from .robots import ROBOT_NAMES, load_robot

SEED1_Q_D = [0.7853981633974483, -0.5235987755982988, 0.0, -1.7453292519943295, 0.5235987755982988,
             -0.7853981633974483, 0.0]
SEED1_X_D = [-0.242, -0.133, 0.968]

PARAMS = [
    P('robot', 'lwr4', 'Robot model the controller uses.', choices=ROBOT_NAMES, read_only=True),
    P('law', 'gravity_compensation', 'Control law.', choices=tuple(sorted(LAWS))),
    P('tool_frame', 'tool', 'Frame of the main task (tool position).', read_only=True),
    P('x_d', SEED1_X_D, 'Desired tool position (world) until ee_target says otherwise.', lo=-5.0, hi=5.0,
      length=3, unit='m'),
    P('q_d', SEED1_Q_D, 'Null-space rest configuration q_d.', lo=-6.3, hi=6.3, length=7, unit='rad'),
    P('K_p', 2000.0, 'Task stiffness (acceleration level), Cases I and III.', lo=0.0, hi=1e5, unit='1/s^2'),
    P('K_v', 90.0, 'Task damping (acceleration level), Cases I and III.', lo=0.0, hi=1e4, unit='1/s'),
    P('B_d', 0.4, 'Null-space damping.', lo=0.0, hi=1e3, unit='Nm s/rad'),
    P('K_d', 8.0, 'Null-space stiffness.', lo=0.0, hi=1e4, unit='Nm/rad'),
    P('P', 25.0, 'Case II: s = dx~ + P x~.', lo=0.0, hi=1e4, unit='1/s'),
    P('K', 80.0, 'Case II: gain on s.', lo=0.0, hi=1e5, unit='N s/m'),
    P('Gamma_f', 0.125, 'Case II: observer gain of eq. (6).', lo=0.0, hi=1e4),
    P('observer_discretization', 'per_sample', "Case II: eq. (6) per control sample, "
      "tau^_k+1 = tau^_k - Gamma_f J# s_k ('per_sample'), or explicit Euler with the sample interval, "
      "tau^_k+1 = tau^_k - dt Gamma_f J# s_k ('continuous').", choices=('per_sample', 'continuous')),
    P('K_t', 1000.0, 'cartesian_nullspace_compliance: translational stiffness K (eq. 14).', lo=0.0, hi=1e5,
      unit='N/m'),
    P('K_r', 50.0, 'cartesian_nullspace_compliance: rotational stiffness.', lo=0.0, hi=1e4, unit='Nm/rad'),
    P('D_t', 80.0, 'cartesian_nullspace_compliance: translational damping D (eq. 14).', lo=0.0, hi=1e4,
      unit='N s/m'),
    P('D_r', 3.0, 'cartesian_nullspace_compliance: rotational damping.', lo=0.0, hi=1e3, unit='Nm s/rad'),
    P('k_n', 10.0, 'cartesian_nullspace_compliance: null-space stiffness k_n (eq. 15).', lo=0.0, hi=1e4,
      unit='Nm/rad'),
    P('d_n', 4.0, 'cartesian_nullspace_compliance: null-space damping d_n (eq. 15).', lo=0.0, hi=1e4,
      unit='Nm s/rad'),
    P('nullspace', 'compliance', "cartesian_nullspace_compliance: 'none' (no null-space motion), 'compliance' "
      "(eq. 15, constant k_n, d_n) or 'scbf' (k_n + Δk_n, d_n + Δd_n from the supervisor).",
      choices=('none', 'compliance', 'scbf')),
    P('pose_waypoints', [0.0], 'cartesian_nullspace_compliance: tool reference, 8 numbers per waypoint '
      '(t [s], x, y, z [m], qx, qy, qz, qw; world); [0.0] holds the tool pose of the first state.',
      lo=-1e6, hi=1e6),
    P('decouple_task', True, 'cartesian_nullspace_compliance: compensate the Coriolis/centrifugal terms that '
      'couple null-space motion into the task (seed 2 §II-B).'),
    P('joint_damping', 0.0, 'gravity_compensation: joint damping D in τ = g(q) − D q̇.', lo=0.0, hi=100.0,
      unit='Nm s/rad'),
    P('observer_timeout', 0.1, 'Longest wait for the observer residual (momentum_observer), the supervisor '
      'delta (nullspace scbf) or the F/T ee_wrench (admittance) answering a state.',
      lo=0.001, hi=600.0, unit='s'),
    P('torque_limits', [0.0] * 7, 'Command saturation per joint; 0 (or more than the robot description\'s effort '
      'limit) = that limit.', lo=0.0, hi=1000.0, length=7, unit='Nm'),
    P('torque_rate_limit', 1000.0, 'Largest change of a joint\'s command per second of stamp time between answered '
      'states (libfranka: 1000 Nm/s).', lo=1.0, hi=1e6, unit='Nm/s'),
    P('ramp_time', 0.5, 'Start-up ramp: for this long (stamp time) after the first state, and after a stamp gap '
      'above max_stamp_gap, the command blends from the hold torque g(q) - hold_damping M(q) dq to the law\'s; '
      '0 = no ramp.', lo=0.0, hi=60.0, unit='s'),
    P('hold_damping', 20.0, 'Damping rate d of the hold torque g(q) - d M(q) dq (ramp start, refused law output); '
      'capped at 0.5/nominal_period.', lo=0.0, hi=1000.0, unit='1/s'),
    P('nominal_period', 0.001, 'Control period used by the rate limit when the stamp step is not positive or above '
      'max_stamp_gap (never dt <= 0).', lo=1e-5, hi=0.1, unit='s'),
    P('max_stamp_gap', 0.1, 'A longer stamp step between answered states is not trusted for the rate limit '
      '(nominal_period is used) and restarts the ramp.', lo=1e-4, hi=10.0, unit='s'),
    P('state_timeout', 0.5, 'Watchdog: no joint_states for this long (steady clock, after the first) latches the '
      'fault "joint_states silent".', lo=0.01, hi=600.0, unit='s'),
    P('status_period', 0.5, 'Seconds between status messages.', lo=0.01, hi=60.0, unit='s'),
    # The laws' own bounds (robot_impedance.laws._Seed1Law, command_limits; docs/SEED1.md)
    P('law_bounds', True, 'Cases I-III: the bounds below (reference rate limit, workspace, saturated task error, '
      'task-priority torque saturation, observer anti-windup); false = the seed equations as printed.'),
    P('max_tool_speed', 0.25, 'Cases I-III: the reference moves to a new x_d / ee_target at most this fast; 0 = at '
      'once.', lo=0.0, hi=5.0, unit='m/s'),
    P('max_tool_accel', 1.0, 'Cases I-III: ... and with at most this acceleration.', lo=0.01, hi=100.0,
      unit='m/s^2'),
    P('max_task_error', 0.05, 'Cases I-III: the task error the law acts on is saturated to this norm (along its '
      'direction); 0 = not saturated.', lo=0.0, hi=10.0, unit='m'),
    P('workspace_center', (0.0, 0.0, 0.31), 'Tool targets are kept inside a ball around this point (world; the '
      'robot file gives the shoulder).', lo=-5.0, hi=5.0, length=3, unit='m'),
    P('workspace_radius', 0.85, 'Radius of that ball; a target outside stops at its boundary (warning).', lo=0.05,
      hi=5.0, unit='m'),
    P('workspace_z_min', 0.05, 'Tool targets below this height (world z) are lifted to it.', lo=-5.0, hi=5.0,
      unit='m'),
    P('law_blend_time', 0.5, 'A law switch blends the command from the old law\'s torque to the new one\'s over '
      'this long (stamp time); the new law starts from the present pose.', lo=0.0, hi=10.0, unit='s'),
    P('allow_zero_law', False, 'Allow law zero (no torque at all: the arm falls); refused otherwise.'),
    P('max_joint_speed_factor', 1.0, 'Watchdog: a joint faster than this times its velocity limit (robot '
      'description) holds the arm and latches a fault.', lo=0.1, hi=10.0),
    P('max_power', 1000.0, 'Watchdog: a mechanical power sum |tau_i dq_i| above this holds the arm and latches a '
      'fault.', lo=1.0, hi=1e5, unit='W'),
]


def check_params(v) -> str | None:
    """The controller's cross-parameter rule: law zero only with allow_zero_law."""
    if v.get('law') == 'zero' and not v.get('allow_zero_law', False):
        return 'law zero (no torque: the arm falls) needs allow_zero_law: true'
    return None

LIMIT_KEYS = ('torque_limits', 'torque_rate_limit', 'ramp_time', 'hold_damping', 'nominal_period', 'max_stamp_gap')


PARAMS += ADMITTANCE_PARAMS


class ImpedanceController(HotLoop, Node):
    def __init__(self):
        super().__init__('impedance_controller')
        # Defaults per robot (config/robots/<robot>.yaml), law zero only when allowed
        self.params = ParamSet(self, PARAMS, robot_defaults='impedance_controller', check=check_params)
        v = self.params.values
        self.desc = load_robot(v['robot'])
        self.dyn = Dynamics(self.desc)
        # The law in force and its bumpless switches (command_limits.LawHost, shared with closed_loop)
        self.host = LawHost(make_law, self.dyn, self.desc.tool_frame, v['law'], v)
        self.law, self.fallback = self.host.law, self.host.fallback
        self.watchdog = Watchdog.from_params(self.desc.dq_max, v)
        self._watchdog_hold = False   # holding since the watchdog tripped (until ~/clear_faults)
        self._tau_last = None
        self._target_warnings = 0
        self._warn_key = None
        self.target_warning = ''
        self.p = v
        log = self.get_logger()
        self.bad_state = FaultCounter(log, 'refused joint state')
        self.bad_residual = FaultCounter(log, 'refused external torque')
        self.bad_target = FaultCounter(log, 'refused ee_target')
        self.bad_delta = FaultCounter(log, 'refused scbf/nullspace_delta')
        self.bad_wrench = FaultCounter(log, 'refused ee_wrench')
        self.limiter = CommandLimiter.from_params(self.desc.tau_max, v)
        self.answered = 0
        self.stale = 0
        self.fallback_ticks = 0
        self.published = {'joint_torque_command': 0, 'ee_pose': 0, 'task_observer/external_torque': 0}
        self._faults_lock = threading.Lock()
        self._active = {}             # fault key -> message, while its cause lasts
        self._latched = {}            # fault key -> first message since the last ~/clear_faults
        self._ns_off_latched = False  # supervisor went silent: null-space stiffness off until cleared
        self._last_state_wall = None  # steady-clock time of the last joint_states message
        self._last_stamp = -1
        self._q_valid = None
        self._pending = {}            # stamp -> (q, dq): states waiting for their residual / delta / wrench
        self._wait_since = None       # steady-clock time since when a state has been waiting unanswered
        self._residuals = {}          # stamp -> r
        self._deltas = {}             # stamp -> (Δk_n, Δd_n)
        self._wrenches = {}           # stamp -> (6,) force, torque (NaN: refused)
        # Control-rate JointStates in their wire form (robot_impedance.cdr): the state read,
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
        self.hot = HotInputs(self)
        self.hot.subscribe(JointState, 'joint_states', self._on_state, newest_only=True, raw=True)
        self.hot.subscribe(JointState, 'external_torque', self._on_residual, raw=True)
        self.hot.subscribe(PoseStamped, 'ee_target', self._on_target)
        self.hot.subscribe(Vector3Stamped, 'scbf/nullspace_delta', self._on_delta)
        self.hot.subscribe(WrenchStamped, 'ee_wrench', self._on_wrench, raw=True)
        self._spinner = None
        self.create_service(Trigger, '~/clear_faults', self._on_clear_faults)
        status_timer(self, v['status_period'], self._publish_status)
        log.info(f'impedance_controller: {v["robot"]}, law {v["law"]}')

    # ------------------------------------------------------------ loop
    _wait_timeout = 0.01

    def _idle(self) -> None:
        if (self._last_state_wall is not None and 'state_silent' not in self._active
                and time.monotonic() - self._last_state_wall > self.p['state_timeout']):
            self._raise('state_silent', f'joint_states silent for more than {self.p["state_timeout"]} s: nothing to '
                        'answer (the robot side applies its safe torque)')
        if self._pending and time.monotonic() - self._wait_since > self.p['observer_timeout']:
            self._answer_pending(max(self._pending))   # the newest, with what has come for it

    # ------------------------------------------------------------ faults
    @property
    def fault(self) -> str:
        """The first fault whose cause is present now ('' if none)."""
        with self._faults_lock:
            return next(iter(self._active.values()), '')

    def _raise(self, key: str, message: str) -> None:
        with self._faults_lock:
            new = key not in self._active
            self._active[key] = message
            self._latched.setdefault(key, message)
        if new:
            self.get_logger().error(message)
            self._publish_status()

    def _resolve(self, key: str, note: str = '') -> None:
        if key in self._active:
            with self._faults_lock:
                self._active.pop(key, None)
            if note:
                self.get_logger().info(note)

    def _on_clear_faults(self, request, response):
        with self._faults_lock:
            if self._active:
                response.success = False
                response.message = 'cause still present: ' + '; '.join(self._active.values())
            else:
                cleared = sorted(self._latched)
                self._latched.clear()
                self._ns_off_latched = False
                response.success = True
                response.message = f'cleared {cleared}' if cleared else 'no latched faults'
        self.get_logger().info(f'~/clear_faults: {response.message}')
        self._publish_status()
        return response

    def _publish_status(self) -> None:
        v = self.params.values
        lim = self.limiter
        with self._faults_lock:
            active = '; '.join(self._active.values())
            latched = '; '.join(self._latched.values())
            keys = ','.join(sorted(self._latched))
        self.pub_status.publish(make_status('impedance_controller', not (active or latched),
                                            active or (f'latched: {latched}' if latched else 'running'), {
            'law': v['law'], 'answered': self.answered, 'refused_states': self.bad_state.count,
            'refused_residuals': self.bad_residual.count, 'refused_targets': self.bad_target.count,
            'refused_deltas': self.bad_delta.count, 'refused_wrenches': self.bad_wrench.count,
            'stale_states': self.stale, 'fallback_ticks': self.fallback_ticks, 'fault': active,
            'latched_faults': latched, 'latched_keys': keys, 'nullspace_stiffness_off': self._ns_off_latched,
            'law_fault': getattr(self.law, 'fault', ''), 'saturated_commands': lim.saturated,
            'rate_limited_commands': lim.rate_limited, 'nonfinite_law_outputs': lim.nonfinite,
            'ramp_alpha': f'{lim.ramp_alpha:.6g}', 'ramps': lim.ramps, 'nominal_dt_used': lim.bad_dt,
            'law_saturations': getattr(self.law, 'saturations', 0), 'target_warning': self.target_warning,
            'target_warnings': self._target_warnings, 'law_blend_alpha': f'{self.host.blend_alpha:.6g}',
            'law_switches': self.host.switches, 'watchdog_trips': self.watchdog.trips,
            **{f'published:{k}': n for k, n in self.published.items()},
            # subscriptions each publisher has matched (the scenario runner waits for them)
            'matched:joint_torque_command': self.pub_cmd.get_subscription_count(),
            'matched:ee_pose': self.pub_pose.get_subscription_count(),
            'matched:task_observer/external_torque': self.pub_est.get_subscription_count()}))

    # ------------------------------------------------------------ inputs
    def _on_state(self, data: bytes) -> None:
        self._last_state_wall = time.monotonic()
        if 'state_silent' in self._active:
            self._resolve('state_silent', 'joint_states resumed')
        try:
            stamp = JointStateWire.stamp(data)
        except BadMessage as e:
            self.bad_state(str(e))
            return
        if stamp == self._last_stamp:
            if self._cmd_bytes is not None:
                self.pub_cmd.publish(self._cmd_bytes)  # the same answer to a re-sent state
                self.published['joint_torque_command'] += 1
            return
        if stamp < self._last_stamp:
            self.stale += 1
            return
        try:
            _, q, dq, _ = self._wire_state.read(data, position=True, velocity=True)
        except BadMessage as e:
            self.bad_state(str(e))
            self._raise('bad_state', f'refused joint state: {e}; answered with the hold g(q) of the last valid state')
            self._answer_safe(stamp, f'bad joint state: {e}')
            return
        self._resolve('bad_state')
        if stamp in self._pending:
            return                      # re-sent while it waits: it keeps its place and its wait
        if not self._pending:
            self._wait_since = time.monotonic()
        self._pending[stamp] = (q, dq)
        while len(self._pending) > 20:
            del self._pending[min(self._pending)]
        self._try_answer()

    def _needs(self):
        return (self.law.needs_external_torque, getattr(self.law, 'needs_supervisor', False),
                getattr(self.law, 'needs_wrench', False))

    def _try_answer(self) -> None:
        """Answer a waiting state once every input its law needs, stamped like it, has
        arrived (lockstep determinism). Of several waiting states (real time: a newer
        state came before the inputs of the older one) the newest complete one is
        answered and the older ones dropped; the wait for the fallback runs from the
        first unanswered state, so a stream of new states cannot postpone it."""
        if not self._pending:
            return
        need_r, need_d, need_w = self._needs()
        ready = [st for st in self._pending if not ((need_r and st not in self._residuals)
                                                     or (need_d and st not in self._deltas)
                                                     or (need_w and st not in self._wrenches))]
        if ready:
            self._answer_pending(max(ready))

    def _answer_pending(self, stamp: int) -> None:
        q, dq = self._pending[stamp]
        for st in [st for st in self._pending if st <= stamp]:
            del self._pending[st]
        self._wait_since = time.monotonic() if self._pending else None
        self._answer(stamp, q, dq, residual=self._residuals.pop(stamp, None), delta=self._deltas.pop(stamp, None),
                     wrench=self._wrenches.pop(stamp, None))

    def _on_residual(self, data: bytes) -> None:
        try:
            stamp = JointStateWire.stamp(data)
            if stamp <= self._last_stamp:
                return
            _, _, _, r = self._wire_effort.read(data, effort=True)
        except BadMessage as e:
            self.bad_residual(str(e))
            return
        self._keep(self._residuals, stamp, r)

    def _keep(self, table: dict, stamp: int, value) -> None:
        """Store an input stamped like the state it belongs to, and answer a state
        that has now all it waits for. Only the newest few can still be matched."""
        table[stamp] = value
        while len(table) > 20:
            del table[min(table)]
        self._try_answer()

    def _on_delta(self, msg: Vector3Stamped) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp <= self._last_stamp:
            return
        d = (msg.vector.x, msg.vector.y)
        if not all(np.isfinite(d)):
            self.bad_delta('non-finite null-space delta')
            return
        self._keep(self._deltas, stamp, d)

    def _on_wrench(self, data: bytes) -> None:
        try:
            stamp = header_stamp(data, WrenchStamped)
        except BadMessage as e:
            self.bad_wrench(str(e))    # no stamp to match it to: the law waits, then holds
            return
        if stamp <= self._last_stamp:
            return
        try:
            _, frame, force, torque = self._wire_wrench.read(data)
            if frame not in ('', 'world'):
                raise BadMessage(f'frame {frame!r} is not world')
            w = np.concatenate([force, torque])
        except BadMessage as e:
            self.bad_wrench(str(e))
            w = np.full(6, np.nan)     # came, refused: the law holds (never read as "no force")
        self._keep(self._wrenches, stamp, w)

    def _on_target(self, msg: PoseStamped) -> None:
        try:
            _, frame, pos, _ = pose_to_arrays(msg)
            if frame not in ('', 'world'):
                raise BadMessage(f'frame {frame!r} is not world')
        except BadMessage as e:
            self.bad_target(str(e))
            return
        for law in (self.law, self.fallback):
            if law is not None and hasattr(law, 'set_target'):
                law.set_target(pos)

    # ------------------------------------------------------------ answers
    def _refresh_params(self) -> None:
        new = self.params.take()
        if new is None:
            return
        if new['law'] != self.p['law']:
            # Bumpless: the new law starts from the present pose (x_d, q_d not set in this
            # update are the present ones) and the command blends over law_blend_time.
            explicit = [k for k in ('x_d', 'q_d') if new[k] != self.p[k]]
            self.host.switch(new['law'], new, explicit)
            self.law, self.fallback = self.host.law, self.host.fallback
            self._residuals.clear()
            self._wrenches.clear()
            self._pending.clear()
            self._wait_since = None
            self.get_logger().info(f'law -> {new["law"]}')
        else:
            self.law.configure(new)   # gains change whole, the law's state is kept
            if self.fallback is not None:
                self.fallback.configure(new)
        if any(new[k] != self.p[k] for k in LIMIT_KEYS):
            self.limiter.configure(LimitParams.from_params(self.desc.tau_max, new))
        if any(new[k] != self.p[k] for k in ('max_joint_speed_factor', 'max_power')):
            self.watchdog = Watchdog.from_params(self.desc.dq_max, new)
        self.host.blend_time = float(new['law_blend_time'])
        self.p = new

    def _answer(self, stamp: int, q, dq, residual, delta=None, wrench=None) -> None:
        self._refresh_params()
        law = self.law
        if getattr(law, 'needs_supervisor', False):
            if delta is None:
                # Supervisor silent: the null-space target q_D is no longer vouched for.
                # Its own safety shutdown (seed 2 §VI): null-space stiffness to ~0
                # (k_n + Δk_n = 0.01 Nm/rad), damping nominal; latched until ~/clear_faults.
                self.fallback_ticks += 1
                self._ns_off_latched = True
                self._raise('supervisor_silent',
                            f'supervisor silent: no scbf/nullspace_delta for the state at {stamp * 1e-9:.6f} s within '
                            f'{self.p["observer_timeout"]} s; null-space stiffness off until ~/clear_faults')
            else:
                self._resolve('supervisor_silent', 'supervisor deltas resumed (null-space stiffness stays off until '
                              '~/clear_faults)' if self._ns_off_latched else '')
            if delta is None or self._ns_off_latched:
                delta = (-self.p['k_n'] + 0.01, max(0.0, float(delta[1])) if delta is not None else 0.0)
        if law.needs_external_torque and residual is None:
            law = self.fallback
            self.fallback_ticks += 1
            self._raise('observer_silent',
                        f'observer silent: no external_torque for the state at {stamp * 1e-9:.6f} s within '
                        f'{self.p["observer_timeout"]} s; using nullspace_impedance without it')
        elif residual is not None:
            self._resolve('observer_silent', 'observer residuals resumed')
        self.dyn.update(q, dq)
        why = self.watchdog.check(dq, self._tau_last)
        if why:
            self.watchdog.trips += 1
            self._watchdog_hold = True
            self._raise('watchdog', why)
        elif 'watchdog' in self._active:
            self._resolve('watchdog', 'watchdog: speed and power within limits again (holding until ~/clear_faults)')
        if self._watchdog_hold and 'watchdog' not in self._latched:
            self._watchdog_hold = False
            self.limiter.reset()        # cleared: the law comes back through the start-up ramp
        if self._watchdog_hold:
            tau = hold_torque(self.dyn, self.p['hold_damping'], self.p['nominal_period'])
        else:
            x = LawInput(stamp * 1e-9, q, dq, residual, delta, wrench)
            tau = self.host.blend(x, law.compute(x))
        key = (id(law), getattr(law, 'target_warnings', 0))
        if key != self._warn_key:         # a target the law had to move into the workspace
            self._warn_key = key
            if key[1] and law.warning:
                self._target_warnings += 1
                self.target_warning = law.warning
                self.get_logger().warning(law.warning)
        n_bad = self.limiter.nonfinite
        tau = self.limiter(stamp, tau, self.dyn)
        self._tau_last = tau
        if self.limiter.nonfinite != n_bad:
            self._raise('law_nonfinite', f'law {self.p["law"]} gave a non-finite torque at {stamp * 1e-9:.6f} s; '
                        'the hold torque was commanded')
        elif 'law_nonfinite' in self._active:
            self._resolve('law_nonfinite')
        self._last_stamp = stamp
        self._q_valid = q
        self._send_command(stamp, tau)
        p, R = self.dyn.frame_pose(self.desc.tool_frame)
        self.pub_pose.publish(self._wire_pose.encode(stamp, p, R))
        self.published['ee_pose'] += 1
        if getattr(law, 'estimate', None) is not None and law is self.law:
            self.pub_est.publish(self._wire_effort.encode(stamp, effort=law.estimate))
            self.published['task_observer/external_torque'] += 1
        self.answered += 1

    def _answer_safe(self, stamp: int, why: str) -> None:
        """A state that cannot be used: gravity compensation of the last valid
        configuration, nothing else (no stiffness toward targets)."""
        if self._q_valid is None or stamp <= self._last_stamp:
            return
        self.dyn.update(self._q_valid, np.zeros(self.desc.nq))
        self._last_stamp = stamp
        for st in [st for st in self._pending if st <= stamp]:
            del self._pending[st]       # never answered after a newer one
        if not self._pending:
            self._wait_since = None
        tau = self.limiter(stamp, self.dyn.gravity(), self.dyn)   # rate limited and saturated like any command
        self._send_command(stamp, tau)

    def _send_command(self, stamp: int, tau) -> None:
        self._cmd_bytes = self._wire_effort.encode(stamp, effort=tau)
        self.pub_cmd.publish(self._cmd_bytes)
        self.published['joint_torque_command'] += 1


def main(args=None):
    raise SystemExit(run_node(ImpedanceController, args=args, spin=False))


if __name__ == '__main__':
    main()
