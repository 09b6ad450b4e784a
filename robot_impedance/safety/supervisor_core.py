"""The SCBF supervisor's per-tick logic as a pure class (no rclpy, no message types):
what the `scbf_supervisor` node does with each joint state and head pose, given as
arrays and integer stamps [ns]. The node converts messages to arrays and publishes the
core's answer (robot_impedance.nodes.supervisor_node); seed 2's in-process loops
(robot_impedance.experiments.seed2) drive the same class.

Per state: the controller's nominal law (the same CartesianNullspaceCompliance with the
same parameters, Δ = 0) gives k^d = τ^d − g(q) (τ_ext taken as 0) and the null-space
terms; the SafetySupervisor (robot_impedance.safety.supervisor) solves the QP (45); with
``prediction`` predictive the PredictiveSupervisor (robot_impedance.control.prediction)
answers for the next state, stamped for it; with ``ssm`` layer 3
(robot_impedance.safety.ssm) gives the reference-speed scale first.

Stamps (guards.admit_state, the prologue every node core shares): a re-sent state
already answered gets the same answer again (``RESEND``); an older one is dropped; one
more than ``max_stamp_lead`` ahead of the node clock or of the last accepted state is
refused (counted); ``resync_after`` consecutive out-of-order states, each newer than the
one before, are a new time line. A state that cannot be used is counted and not
answered (its stamp is not taken). A head pose stamped more than ``max_stamp_lead``
after the newest state (before the first state: the node clock) is refused and counted;
an older one than the newest is dropped (counted), ``resync_after`` consecutive older
ones are a new time line; a second one with the same stamp is counted and dropped.

The head (``head_source`` trajectory: the trajectory sampled at the answer's stamp) is
UNKNOWN — the worst case: the safety shutdown of the null-space motion — when its pose
is non-finite, in another frame than ``head_frame``, older than ``head_max_age``,
missing, or jumped faster than ``head_max_speed``. Before the first head pose the
answer is the shutdown action, not latched (``waiting``), with layer 3's stop.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_impedance.control.controller_params import LIMIT_KEYS
from robot_impedance.control.controller_params import PARAMS as CONTROLLER_PARAMS
from robot_impedance.control.guards import DUPLICATE, FUTURE, RESEND, RESYNC, STALE, Refusals, StampGuard, admit_state
from robot_impedance.control.law_input import LawInput
from robot_impedance.control.laws_seed2 import CartesianNullspaceCompliance
from robot_impedance.control.params import P
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.model.robots import ROBOT_NAMES
from robot_impedance.safety.capsules import capsules_from_dict, default_capsules
from robot_impedance.safety.params import QP_SOLVERS, BarrierParams, SupervisorParams, TankParams
from robot_impedance.safety.supervisor import SafetySupervisor
from robot_impedance.safety.ssm import (
    SUPERVISOR_PARAMS as SSM_PARAMS, NullspaceHold, ScaleFollower, SeparationLayer, nominal_with_hold,
    scaled_reference_torque, ssm_params)

__all__ = ['PARAMS', 'STATE_FIELDS', 'QP_STATUS_CODES', 'ANSWER', 'RESEND', 'SupervisorAnswer', 'SupervisorCore',
           'supervisor_params', 'make_predictor', 'configure_predictor', 'load_capsules']

ANSWER = 'answer'  # on_state: a new answer (SupervisorCore.answer)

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
    # Defaults: BarrierParams / TankParams / SupervisorParams (robot_impedance.safety.params), the one source.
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


def supervisor_params(v) -> SupervisorParams:
    """The SafetySupervisor's parameters from a parameter snapshot ``v`` of PARAMS."""
    return SupervisorParams(
        barrier=BarrierParams(a_br=v['a_br'], r_o=v['r_o'], link_margin=v['link_margin'], gamma=v['gamma'],
                              omega=v['omega']),
        tank=TankParams(T0=v['T0'], delta=v['delta'], alpha=v['alpha'], pricing=v['tank_pricing']),
        k_n=v['k_n'], d_n=v['d_n'], dt=v['control_period'], beta=v['beta'], eps_k=v['eps_k'], eps_d=v['eps_d'],
        k_max=v['k_max'], d_max=v['d_max'], qp_solver=v['qp_solver'], activation_distance=v['activation_distance'],
        authority_min=v['authority_min'], relaxed=v['relaxed'], latch=v['latch'], recover_margin=v['recover_margin'],
        recover_hold=v['recover_hold'], alpha_adapt=v['alpha_adapt'])


def make_predictor(dyn, law, sup, v):
    """The predictive mode's PredictiveSupervisor (robot_impedance.control.prediction) from
    the parameter snapshot ``v``."""
    from robot_impedance.control.prediction import PredictiveSupervisor
    return PredictiveSupervisor(dyn, law, sup, v, dt=v['control_period'], torque_error=v['prediction_torque_error'],
                                factor=v['prediction_margin_factor'], tool_frame=v['tool_frame'],
                                task_damping=(v['D_t'], v['D_r']), d_max=v['d_max'], variant=v['nullspace'])


def configure_predictor(pred, v) -> None:
    pred.configure(dt=v['control_period'], torque_error=v['prediction_torque_error'],
                   factor=v['prediction_margin_factor'], task_damping=(v['D_t'], v['D_r']), d_max=v['d_max'],
                   limits=v, variant=v['nullspace'], k_n=v['k_n'])


def load_capsules(desc, path: str):
    """The capsule model: a YAML file's, or ('') the fitted defaults."""
    if not path:
        return default_capsules(desc)
    import yaml
    with open(path) as f:
        return capsules_from_dict(yaml.safe_load(f))


def _law_params(v) -> dict:
    law_p = dict(v)
    law_p['nullspace'] = 'compliance'
    return law_p


@dataclass
class SupervisorAnswer:
    """One answered state: ``stamp`` (the state's), ``out`` (the stamp the delta is
    for: the state's, or predictive the next state's), ``z`` = (Δk_n, Δd_n),
    ``shutdown`` (the shutdown action applies: latched, or ``waiting`` before the first
    head pose), ``scale`` = (scale, stop, separation [m]) of layer 3 or None (off),
    ``result`` the SafetySupervisor's (None while waiting)."""

    stamp: int
    out: int
    z: tuple
    shutdown: bool
    waiting: bool
    scale: tuple | None
    result: object | None


class SupervisorCore:
    """One supervisor: its nominal law, SafetySupervisor, layer 3, predictor, head and
    stamp rules.

    (One class of ~270 lines on purpose: it is everything the scbf_supervisor node does
    per message, kept in one place so that the node and the in-process loop run the same
    object; the algebra itself is in SafetySupervisor and SeparationLayer.)

    ``desc``: the robot description; ``params``: the parameter snapshot (a mapping of
    PARAMS); ``capsules``: the capsule model (default ``capsules_file``'s);
    ``head_trajectory``: a HeadTrajectory sampled at each answer's stamp in place of
    head poses (default: ``head_trajectory``'s with ``head_source`` trajectory, else
    none); ``take_params``: called before each new answer, returns a new snapshot or
    None; ``log``: an object with ``error``, ``warning`` and ``info`` (or None);
    ``now_ns``: the node clock [ns] or None (not a trusted time base).

    ``forced_stop`` (False): a protective stop commanded from outside, whatever layer 3
    says (the stopping measurement, robot_impedance.experiments.stopping)."""

    def __init__(self, desc, params, *, capsules=None, head_trajectory=None, take_params=None, log=None,
                 now_ns=None):
        v = params
        self.desc = desc
        self.p = v
        self.dyn = Dynamics(desc)
        self.law = CartesianNullspaceCompliance(self.dyn, v['tool_frame'], _law_params(v))
        self.sup = SafetySupervisor(self.dyn, capsules if capsules is not None else
                                    load_capsules(desc, v['capsules_file']), supervisor_params(v),
                                    monitor_only=tuple(x for x in v['monitor_only'] if x))
        self._take = take_params or (lambda: None)
        self._log = log
        self._now_ns = now_ns or (lambda: None)
        # Layer 3 (robot_impedance.safety.ssm): the separation monitor and the task time the
        # controller follows (the nominal law is sampled at it, as the controller's).
        self.layer = (SeparationLayer(self.dyn, self.sup.capsules, ssm_params(v, v['control_period']),
                                      links=tuple(x for x in v['ssm_links'] if x), r_o=v['r_o'],
                                      resume_rate=v['ssm_resume_rate'])
                      if v['ssm'] else None)
        self.follower = ScaleFollower(int(round(v['control_period'] * 1e9)))
        self.hold = NullspaceHold()     # the stop's held configuration, as the controller's
        self.forced_stop = False
        self._row_state = None
        self._scale_log = 0
        self.predictor = make_predictor(self.dyn, self.law, self.sup, v) if v['prediction'] == 'predictive' else None
        if self.predictor is not None and self.layer is not None:
            # The predictive mode predicts the delta only: layer 3 runs with the synchronous
            # supervisor (the in-process loop refuses the pair the same way).
            if log is not None:
                log.error('ssm (layer 3) needs prediction: synchronous; layer 3 is off')
            self.layer = None
        err = log.error if log is not None else None
        self.bad_state = Refusals(err, 'refused joint state')
        self.bad_head = Refusals(err, 'refused head pose')
        self.answered = 0
        self.unknown_head_ticks = 0
        lead = int(round(v['max_stamp_lead'] * 1e9))
        self.stamps = StampGuard(lead, v['resync_after'])        # joint_states
        self.head_stamps = StampGuard(lead, v['resync_after'])   # head_pose
        self.last_stamp = -1    # the last answered state
        self._head = None       # (stamp_ns, position)
        self._head_prev = None
        self._head_jump = False
        self._head_seen = False
        self._reset_requested = False
        self._head_traj = head_trajectory
        if head_trajectory is None and v['head_source'] == 'trajectory':
            from robot_impedance.sim.head_trajectory import load_yaml
            self._head_traj = load_yaml(v['head_trajectory'])
        self.last = None        # the last SafetySupervisor result
        self.answer = None      # the last SupervisorAnswer

    # ------------------------------------------------------------ status
    def request_reset(self) -> None:
        """~/reset: the shutdown is cleared at the next state (the tank keeps its energy)."""
        self._reset_requested = True

    def status(self):
        """(ok, message) for the node's status."""
        last = self.last
        return (last is None or not last.shutdown), (last.reason if last and last.reason else 'running')

    def counters(self) -> dict:
        g, hg = self.stamps, self.head_stamps
        values = {'answered': self.answered, 'refused_states': self.bad_state.count,
                  'refused_head_poses': self.bad_head.count, 'unknown_head_ticks': self.unknown_head_ticks,
                  'stale_states': g.stale, 'future_states': g.future, 'resyncs': g.resyncs,
                  'stale_head_poses': hg.stale, 'future_head_poses': hg.future, 'duplicate_head_poses': hg.duplicates,
                  'head_resyncs': hg.resyncs, 'prediction': self.p['prediction'],
                  'last_refusal': self.bad_head.last_reason or self.bad_state.last_reason}
        if self.layer is not None:
            values.update(protective_stops=self.layer.stops, protective_stop_ticks=self.layer.stopped_ticks,
                          scaled_ticks=self.layer.scaled_ticks)
        pred = self.predictor
        if pred is not None:
            values.update(prediction_violations=pred.violations, prediction_error_v=f'{pred.error_v:.3g}',
                          prediction_bound_v=f'{pred.bound_v:.3g}', prediction_max_ratio=f'{pred.max_ratio:.3g}')
        last = self.last
        if last is not None:
            values.update(status=last.status.value, shutdown=last.shutdown, reason=last.reason,
                          h_min=f'{last.h_min:.6g}', tank_energy=f'{last.tank_energy:.6g}')
        return values

    def state_record(self, res) -> list:
        """The values of STATE_FIELDS for a result (NaN: unknown, e.g. h_min and the
        distance when the head is unknown)."""
        bf_active = bool(np.any(res.active[:len(self.sup.capsules)])) if res.active is not None else False
        names = self.desc.link_names
        link_idx = (names.index(res.h_min_link) if res.h_min_link in names
                    else (-1 if res.h_min_link is None else len(names)))
        vals = [res.h_min, link_idx, res.distance_min, res.tank_energy, float(bf_active),
                QP_STATUS_CODES.get(res.status.value, -1), res.k_n, res.d_n, res.solve_time_us, res.step_time_us,
                float(res.shutdown)]
        return [x if math.isfinite(x) else math.nan for x in map(float, vals)]

    # ------------------------------------------------------------ inputs
    def head_refused(self, reason: str) -> None:
        """A head pose that cannot be read: the head becomes unknown, not where it was."""
        self.bad_head(reason)
        self._head = None

    def on_head(self, stamp: int, frame: str, pos) -> None:
        """A head pose (position [m] in ``frame``) stamped ``stamp``."""
        v = self.p
        if frame != v['head_frame']:
            self.head_refused(f'frame {frame!r} is not {v["head_frame"]!r}')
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
            if self._log is not None:
                self._log.error(f'head_pose re-synchronised to a new time line at {stamp * 1e-9:.6f} s')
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
        v = self.p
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

    def _configure(self, new) -> None:
        self.law.configure(_law_params(new))
        self.sup.configure(supervisor_params(new))   # whole, at this tick; tank and latch kept
        if self.predictor is not None:
            configure_predictor(self.predictor, new)
        lead = int(round(new['max_stamp_lead'] * 1e9))
        self.stamps.configure(lead, new['resync_after'])
        self.head_stamps.configure(lead, new['resync_after'])
        if self.layer is not None:
            self.layer.configure(ssm_params(new, new['control_period']), new['r_o'], new['ssm_resume_rate'])
        self.p = new

    def on_state(self, stamp: int, read) -> str | None:
        """A joint state stamped ``stamp``; ``read()`` gives (q, dq) or raises
        ValueError with the reason it cannot be used (called only when needed).
        ``ANSWER``: a new answer in ``answer``; ``RESEND``: the last one again; None:
        nothing to send."""
        prev = self.stamps.last
        kind = admit_state(self.stamps, stamp, self._now_ns(), self.last_stamp, self.bad_state,
                           self.p['max_stamp_lead'])
        if kind is None or kind == RESEND:
            return kind if self.answer is not None else None
        if kind == RESYNC:
            # A new time line: the task time and a stop's held configuration start again,
            # as the controller's (ControllerCore._resync), so both sides keep one reference.
            self.follower.reset()
            self.hold.reset()
            if self._log is not None:
                self._log.error(f'joint_states re-synchronised to a new time line at {stamp * 1e-9:.6f} s')
        try:
            q, dq = read()
        except ValueError as e:
            self.bad_state(str(e))
            self.stamps.last = prev     # a state that cannot be used takes no stamp
            return None
        new = self._take()
        if new is not None:
            self._configure(new)
        if self._reset_requested:
            self._reset_requested = False
            self.sup.reset()
            if self._log is not None:
                self._log.info('shutdown cleared by ~/reset')
        self._answer(stamp, q, dq)
        return ANSWER

    def _answer(self, stamp: int, q, dq) -> None:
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
        scale = stop = sep = None
        if self.layer is not None:
            if waiting:
                scale, stop, sep = 0.0, True, math.nan
            else:
                l3 = self.layer.step(head, head_vel, self._row_state)
                scale, stop, sep = l3.scale, l3.stop, l3.separation
                if stop and l3.reason and self._scale_log == 0 and self._log is not None:
                    self._log.warning(f'protective stop: {l3.reason}')
                self._scale_log = 1 if stop else 0
        if self.forced_stop:
            scale, stop = 0.0, True
            sep = math.nan if sep is None else sep
        if scale is not None:
            t_task, s_ref = self.follower.advance(stamp, scale, stop)
        else:
            t_task, s_ref, stop = stamp * 1e-9, 1.0, False
        l3_out = (scale, stop, sep) if self.layer is not None or self.forced_stop else None
        scaling = scale is not None     # layer 3 on, or a stop commanded from outside
        if pred is None:
            tau_d, terms, dq_err = self.law.nominal(LawInput(t_task, q, dq))
            corr = scaled_reference_torque(self.law, t_task, s_ref)
            if corr is not None:
                tau_d = tau_d + corr
            if scaling:   # a protective stop holds the whole configuration (docs/SEED2.md §layer 3)
                tau_d, dq_err = nominal_with_hold(self.law, self.hold, q, t_task, s_ref, stop, tau_d, terms, dq_err)
        if waiting:
            # Before the first head pose: the shutdown action, not latched (nothing has
            # failed yet; the null space simply does not move toward q_D), and layer 3's stop.
            z = self.sup.shutdown_z()
            if pred is not None:
                pred.answered(z)
            self.last_stamp = stamp
            self.answer = SupervisorAnswer(stamp, out, z, True, True, l3_out, None)
            return
        self._head_seen = True
        if pred is None:
            res = self.sup.step(terms, dq_err, tau_d - self.dyn.gravity(), head, head_vel=head_vel,
                                hold=bool(stop) and scaling)
        else:
            _, res = pred.step(stamp, q, dq, lambda t: (head, head_vel))
        if res.shutdown and (self.last is None or not self.last.shutdown) and self._log is not None:
            self._log.error(f'safety shutdown of the null-space motion: {res.reason}')
        self.last = res
        self._row_state = res.row_state
        self.last_stamp = stamp
        self.answer = SupervisorAnswer(stamp, out, res.z, bool(res.shutdown), False, l3_out, res)
        self.answered += 1
