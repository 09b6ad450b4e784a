"""The impedance controller's parameter specs (``PARAMS``: the `impedance_controller`
node's parameters, with their ranges and descriptions; README's parameter table is
generated from them), its cross-parameter rule (``check_params``) and the parameters
the command limiter reads (``LIMIT_KEYS``). Data only: ControllerCore
(robot_impedance.control.controller_core) validates snapshots of them, the node
declares them (robot_impedance.nodes.controller_node).
"""
from __future__ import annotations

from robot_impedance.control.admittance import PARAMS as ADMITTANCE_PARAMS
from robot_impedance.control.laws import LAWS
from robot_impedance.control.params import P, check_pose_waypoints
from robot_impedance.model.robots import ROBOT_NAMES
from robot_impedance.control.speed_scale import CONTROLLER_PARAMS as SSM_PARAMS

__all__ = ['PARAMS', 'LIMIT_KEYS', 'SEED1_Q_D', 'SEED1_X_D', 'check_params']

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
      '(t [s], x, y, z [m], qx, qy, qz, qw; world; unit quaternions, increasing times); [0.0] holds the tool '
      'pose of the first state.', lo=-1e6, hi=1e6, check=check_pose_waypoints),
    P('decouple_task', True, 'cartesian_nullspace_compliance: compensate the Coriolis/centrifugal terms that '
      'couple null-space motion into the task (seed 2 §II-B).'),
    P('joint_damping', 0.0, 'gravity_compensation: joint damping D in τ = g(q) − D q̇.', lo=0.0, hi=100.0,
      unit='Nm s/rad'),
    P('prediction', 'synchronous', "nullspace scbf: 'synchronous' (the controller waits for the supervisor's delta "
      "answering its state; exact lockstep) or 'predictive' (the supervisor answers each state with the delta for "
      'the next state it predicts, stamped for it: the controller answers at once with the delta stamped for its '
      'state, else the last valid one within observer_timeout, else at the start zero deltas). The supervisor '
      'declares the same parameter: both must agree. The scenario runner sets predictive for real-time runs '
      '(docs/SEED2.md §prediction).', choices=('synchronous', 'predictive'), read_only=True),
    P('observer_timeout', 0.1, 'Longest wait for the observer residual (momentum_observer), the supervisor '
      'delta (nullspace scbf) or the F/T ee_wrench (admittance) answering a state.',
      lo=0.001, hi=600.0, unit='s'),
    P('torque_limits', [0.0] * 7, 'Command saturation per joint; 0 (or more than the robot description\'s effort '
      'limit) = that limit.', lo=0.0, hi=1000.0, length=7, unit='Nm'),
    P('torque_rate_limit', 1000.0, 'Largest change of a joint\'s command per second of stamp time between answered '
      'states (libfranka: 1000 Nm/s). Below ~30 Nm/s the command cannot follow the gravity torque of a moving '
      'arm, which then swings past its speed limits: the range starts at 100.', lo=100.0, hi=1e6, unit='Nm/s'),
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
    P('max_stamp_lead', 0.5, 'An input stamped more than this ahead of the newest trusted time (the node clock, '
      'and for joint_states also the last accepted state; for the other inputs the newest state) is refused and '
      'counted.', lo=1e-4, hi=3600.0, unit='s'),
    P('resync_after', 10, 'This many consecutive refused (older or future) joint_states stamps, each newer than '
      'the one before, are a new time line: the controller re-synchronises to it (counted).', lo=1, hi=100000),
    P('status_period', 0.5, 'Seconds between status messages.', lo=0.01, hi=60.0, unit='s'),
    # The laws' own bounds (robot_impedance.control.laws_seed1._Seed1Law, command_limits; docs/SEED1.md)
    P('law_bounds', True, 'Cases I-III: the bounds below (reference rate limit, workspace, saturated task error, '
      'task-priority torque saturation, observer anti-windup); false = the seed equations as printed.'),
    P('max_tool_speed', 0.25, 'Cases I-III (and the seed-2 law, see max_tool_rotation_speed): the reference moves to a '
      'new x_d / ee_target at most this fast; 0 = at '
      'once.', lo=0.0, hi=5.0, unit='m/s'),
    P('max_tool_accel', 1.0, 'Cases I-III: ... and with at most this acceleration.', lo=0.01, hi=100.0,
      unit='m/s^2'),
    P('max_tool_rotation_speed', 1.0, 'cartesian_nullspace_compliance: waypoints given to a running law are reached '
      'from the present tool pose with at most max_tool_speed, max_tool_accel and this rotation speed; 0 = not '
      'limited.', lo=0.0, hi=20.0, unit='rad/s'),
    P('min_reach_sigma', 0.08, 'cartesian_nullspace_compliance: a waypoint given to a running law whose q_D (eq. 16) '
      'has its pose Jacobian\'s smallest singular value below this counts as unreachable: it is moved back along its '
      'segment (warning), so the arm never tracks into the stretched-out singularity; 0 = only unsolvable poses.',
      lo=0.0, hi=1.0),
    P('max_task_error', 0.05, 'Cases I-III: the task error the law acts on is saturated to this norm (along its '
      'direction); 0 = not saturated.', lo=0.0, hi=10.0, unit='m'),
    P('max_rest_speed', 0.5, 'Cases I-III: the null-space rest reference moves to a new q_d at most this fast (norm '
      'over the joints); 0 = at once.', lo=0.0, hi=10.0, unit='rad/s'),
    P('max_rest_accel', 2.0, 'Cases I-III: ... and with at most this acceleration.', lo=0.01, hi=1000.0,
      unit='rad/s^2'),
    P('min_null_damping_ratio', 0.04, 'Cases I-III: each joint\'s null-space damping B_d is raised to at least '
      'this ratio of critical, 2 zeta sqrt(K_d M_ii(q)); 0 = B_d as given.', lo=0.0, hi=2.0),
    P('max_damping_period_ratio', 0.5, 'Cases I-III: ceilings of the sampled loop, m_i = 1/(M^-1)_ii joint i\'s '
      'own inertia, T = nominal_period: B_d,i <= this x m_i / T and K_v <= this / T; 0 = none.', lo=0.0, hi=10.0),
    P('max_stiffness_period_ratio', 0.01, 'Cases I-III: ... and K_d,i <= this x m_i / T^2, K_p <= this / T^2; '
      '0 = none.', lo=0.0, hi=10.0),
    P('min_task_damping_ratio', 0.05, 'Cases I and III: the task damping K_v is raised to at least this ratio of '
      'critical, 2 zeta sqrt(K_p) (eq. 2\'s loop per axis); 0 = K_v as given.', lo=0.0, hi=2.0),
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
PARAMS += SSM_PARAMS
