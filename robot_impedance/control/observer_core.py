"""The torque observer's per-tick logic as a pure class (no rclpy, no message types):
what the `torque_observer` node does with each joint state, given as arrays and
integer stamps [ns]. The node converts messages to arrays and publishes the core's
answer (robot_impedance.nodes.observer_node); the in-process closed loop
(robot_impedance.experiments.closed_loop) drives the same class.

Per state (guards.admit_state, the prologue every node core shares): a re-sent state
already answered gets the same answer again (``RESEND``: the observer is not
touched); an older stamp is dropped and counted; a stamp more than
``max_stamp_lead`` ahead of the node clock or of the last accepted state is refused
and counted; after ``resync_after`` consecutive out-of-order stamps, each newer than
the one before, the integrator restarts at the new time line (counted). A state that
cannot be used is counted, logged throttled and not answered (its stamp is not
taken). The first state starts the integrator (r = 0). A gap longer than ``max_dt``
(or one the filter cannot take, K_I Δt ≥ 1) restarts it, counted. A non-finite r or
‖r‖₂ > ``max_residual`` latches the fault (``fault``, until restart), restarts the
integrator and answers r = 0 with contact. After any restart but the first, contact
stays True for 5/min(K_I) s of stamp time (the filter's settling time).
"""
from __future__ import annotations

import numpy as np

from robot_impedance.control.guards import RESEND, RESYNC, Refusals, StampGuard, admit_state
from robot_impedance.control.observers import MomentumObserver, Sample, contact_detected, wrench_from_torque
from robot_impedance.control.params import P
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.model.robots import ROBOT_NAMES

__all__ = ['PARAMS', 'NOMINAL_DT', 'K_I_MAX', 'ANSWER', 'RESEND', 'ObserverCore']

K_I_MAX = 100.0  # 1/s
# The core always starts and restarts the integrator at a stamped state, so the
# observer's nominal period only enters its K_I·dt < 1 check (K_I ≤ K_I_MAX keeps it
# true); every interval is checked on its own in MomentumObserver.update.
NOMINAL_DT = 1e-3  # s
ANSWER = 'answer'  # on_state: a new answer (r, contact; wrench() on request)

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


class ObserverCore:
    """One momentum observer with its stamp rules, restarts and fault latch.

    ``desc``: the robot description; ``params``: the parameter snapshot (a mapping of
    PARAMS; ``K_I`` may be a scalar in process); ``dyn``: the Dynamics to update
    (default its own; the in-process loop shares the controller's, whose terms are a
    function of the same state); ``take_params``: called before each new answer,
    returns a new snapshot or None; ``log``: an object with ``error`` (or None);
    ``now_ns``: the node clock [ns] or None (not a trusted time base);
    ``fault_raised``: called when the divergence fault latches (the node publishes
    its status then)."""

    def __init__(self, desc, params, *, dyn=None, take_params=None, log=None, now_ns=None, fault_raised=None):
        v = params
        self.desc = desc
        self.dyn = dyn if dyn is not None else Dynamics(desc)
        self.frame = v['tool_frame'] or desc.tool_frame
        self.dyn.frame_id(self.frame)  # an unknown frame fails at start, naming the known ones
        self.obs = MomentumObserver(self.dyn, v['K_I'], NOMINAL_DT, max_dt=v['max_dt'],
                                    max_residual=v['max_residual'])
        self.p = v
        self.threshold = v['contact_threshold']
        self._take = take_params or (lambda: None)
        self._log = log
        self._now_ns = now_ns or (lambda: None)
        self._fault_raised = fault_raised or (lambda: None)
        err = log.error if log is not None else None
        self.bad_state = Refusals(err, 'refused joint state')
        self.gap = Refusals(err, 'integrator restarted on a gap in the state stream')
        self.diverged = Refusals(err, 'residual diverged: fault latched, integrator restarted')
        self.stamps = StampGuard(int(round(v['max_stamp_lead'] * 1e9)), v['resync_after'])
        self.answered = 0
        self.fault = ''           # latched: the first divergence, until the node restarts
        self.last_stamp = -1      # the last answered state
        self._hold_until_ns = -1  # contact held True until this stamp after a restart
        self.r = None             # the last answer: residual [Nm] and contact flag
        self.contact = True

    def _configure(self, v) -> None:
        # Validated by ParamSet already; configure() is all-or-nothing regardless.
        self.obs.configure(K_I=v['K_I'], max_dt=v['max_dt'], max_residual=v['max_residual'])
        self.threshold = v['contact_threshold']
        self.stamps.configure(int(round(v['max_stamp_lead'] * 1e9)), v['resync_after'])
        self.p = v

    def _hold_contact(self, stamp: int) -> None:
        self._hold_until_ns = stamp + int(5.0 / float(self.obs.K_I.min()) * 1e9)

    def on_state(self, stamp: int, read) -> str | None:
        """A joint state stamped ``stamp``; ``read()`` gives (q, dq, tau_applied) or
        raises ValueError with the reason it cannot be used (called only when
        needed). ``ANSWER``: a new answer in ``r`` and ``contact`` (``dyn`` holds this
        state: ``wrench()`` reads it); ``RESEND``: the last answer again; None:
        nothing to send."""
        prev = self.stamps.last
        kind = admit_state(self.stamps, stamp, self._now_ns(), self.last_stamp, self.bad_state,
                           self.p['max_stamp_lead'])
        if kind is None or kind == RESEND:
            return kind if self.r is not None else None
        try:
            q, dq, tau = read()
        except ValueError as e:
            self.bad_state(str(e))
            self.stamps.last = prev     # a state that cannot be used takes no stamp
            return None
        new = self._take()
        if new is not None:
            self._configure(new)
        obs = self.obs
        if kind == RESYNC:
            if self._log is not None:
                self._log.error(f'joint_states re-synchronised to a new time line at {stamp * 1e-9:.6f} s; '
                                'integrator restarted there')
            obs.reset(q, dq, stamp * 1e-9)
            self._hold_contact(stamp)
        r = obs.update(stamp * 1e-9, q, dq, tau)  # inputs are finite: the reader checked them
        event = obs.last
        if event is Sample.GAP_RESET:
            self.gap(f'{(stamp - self.last_stamp) * 1e-9:.4f} s since the last state (max_dt {obs.max_dt} s)')
        elif event is Sample.DIVERGED:
            bad = obs.diverged_value
            self.diverged(f'‖r‖ = {float(bad @ bad) ** 0.5:.4g} Nm at t = {stamp * 1e-9:.6f} s')
            if not self.fault:
                self.fault = f'residual diverged at t = {stamp * 1e-9:.6f} s'
            self._fault_raised()
        if event in (Sample.GAP_RESET, Sample.DIVERGED):
            self._hold_contact(stamp)
        self.last_stamp = stamp
        self.r = r
        self.contact = contact_detected(r, self.threshold) or stamp < self._hold_until_ns
        self.answered += 1
        return ANSWER

    def wrench(self) -> np.ndarray:
        """F = J^{#T} r (6,) of the last answer at the origin of the wrench frame, world
        axes (zeros for r = 0); ``dyn`` must still hold that answer's state."""
        r = self.r
        if r.any():
            return wrench_from_torque(self.dyn, r, self.frame)
        return np.zeros(6)

    def status(self):
        """(ok, message) for the node's status."""
        return not self.fault, self.fault or 'running'

    def counters(self) -> dict:
        g = self.stamps
        return {'K_I': list(self.p['K_I']), 'contact_threshold': self.threshold, 'answered': self.answered,
                'last_refusal': self.bad_state.last_reason, 'resent_states': g.duplicates,
                'refused_states': self.bad_state.count, 'stale_states': g.stale, 'future_states': g.future,
                'resyncs': g.resyncs, 'gaps': self.gap.count, 'faults': self.diverged.count,
                'fault_latched': bool(self.fault)}
