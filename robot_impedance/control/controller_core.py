"""The impedance controller's per-tick logic as a pure class (no rclpy, no message
types): what the `impedance_controller` node does with each input, given as arrays
and integer stamps [ns]. The node converts messages to arrays and hands the core's
answers to its publishers (robot_impedance.nodes.controller_node); everything between —
stamp guards and matching, the states waiting for their residual / delta / wrench,
the fallbacks, the fault rules and the command limiter — is here.

Answers go to a ``sink`` with four methods: ``command(stamp, tau)``,
``resend_command()`` (the same answer to a re-sent state), ``pose(stamp, p, R)``
and ``estimate(stamp, tau_hat)``; ``fault_raised()`` is called when a new fault
becomes active (the node publishes its status then).

Input guards (each refusal counted in ``refusals`` / ``stamps`` and logged throttled):
- joint_states: a stamp more than ``max_stamp_lead`` ahead of the node clock or of
  the last accepted state is refused (a state from the future never becomes the
  reference real states are compared with); an older stamp is dropped, and after
  ``resync_after`` consecutive older (or future) stamps, each newer than the one
  before, the controller re-synchronises to the new time line (the limiter restarts
  its ramp from the hold torque, the waiting tables are emptied); a duplicate of the
  last answered stamp gets the same command again, a duplicate of a waiting state
  is counted and dropped (the first one is kept);
- external_torque, scbf/nullspace_delta, ee_wrench: stamped more than
  ``max_stamp_lead`` after the newest state (or the node clock) refused; a second
  message with a stamp already held is counted and dropped (the first is kept);
- ee_target: the frame must be world (or empty), the position within x_d's range
  (±5 m), the quaternion a unit one (|‖q‖ − 1| ≤ 1e-3) or all zeros (unset).
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np

from robot_impedance.control.command_limits import CommandLimiter, LawHost, LimitParams, Watchdog, hold_torque
# The core's parameter specs (data, a module of their own), named here too (__all__)
from robot_impedance.control.controller_params import LIMIT_KEYS, PARAMS, SEED1_Q_D, SEED1_X_D, check_params
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.control.guards import RESEND, RESYNC, Refusals, StampGuard, admit_state, quat_norm_error
from robot_impedance.control.law_input import LawInput
from robot_impedance.control.laws import make_law
from robot_impedance.control.params import validate
from robot_impedance.control.speed_scale import (NullspaceHold, ScaleFollower, check_scale, law_hold_torque,
                                                 scaled_reference_torque)

__all__ = ['PARAMS', 'LIMIT_KEYS', 'ControllerCore', 'SEED1_Q_D', 'SEED1_X_D', 'check_params']


_SPECS = {s.name: s for s in PARAMS}
MAX_TABLE = 20     # waiting states / inputs kept per table (only the newest can still be matched)
# The inputs a state waits for and their silence (ControllerCore._input_rule): fault key ->
# (who is silent, the topic, the safe action, the note when it comes back, what stays
# latched until clear_faults or None).
SILENT_INPUTS = {
    'supervisor_silent': ('supervisor', 'scbf/nullspace_delta', 'null-space stiffness off until ~/clear_faults',
                          'supervisor deltas resumed', 'null-space stiffness stays off until ~/clear_faults'),
    'observer_silent': ('observer', 'external_torque', 'using nullspace_impedance without it',
                        'observer residuals resumed', None),
    'scale_silent': ('supervisor', 'scbf/speed_scale', 'protective stop until ~/clear_faults',
                     'speed scales resumed', 'the protective stop stays until ~/clear_faults'),
}


class NullSink:
    """A sink that keeps the last answer (in-process use and tests)."""

    def __init__(self):
        self.tau = self.stamp = self.p = self.R = self.tau_hat = None
        self.commands = 0

    def command(self, stamp, tau):
        self.stamp, self.tau = stamp, tau
        self.commands += 1

    def resend_command(self):
        self.commands += 1

    def pose(self, stamp, p, R):
        self.p, self.R = p, R

    def estimate(self, stamp, tau_hat):
        self.tau_hat = tau_hat

    def fault_raised(self):
        pass


class ControllerCore:
    """One controller: its law (and fallback), limiter, waiting tables, faults.

    One class of ~500 lines: every input handler (``on_state``, ``on_residual``,
    ``on_delta``, ``on_scale``, ``on_wrench``, ``on_target``) reads and writes the same
    waiting tables, stamp guards, fault latches and counters, and each answer
    (``_answer``) depends on all of them; the node and the in-process loops drive this
    one object, so the per-tick rules exist once.

    ``desc``: the robot description; ``params``: the parameter snapshot (a
    mapping of PARAMS); ``take_params``: called before each answer, returns a new
    snapshot or None (the node's ParamSet.take); ``log``: an object with ``error``
    and ``info`` methods (or None); ``clock``: the steady clock [s] of the waits;
    ``now_ns``: the node clock [ns] or None when it is not a trusted time base;
    ``dyn``: a Dynamics of ``desc`` to share (an in-process loop's), else its own."""

    def __init__(self, desc, params, sink, *, take_params=None, log=None, clock=time.monotonic, now_ns=None,
                 dyn=None):
        v = params
        self.desc = desc
        # The model: its own (the node), or one an in-process loop shares with the
        # supervisor's core, updated with the same state each tick (Dynamics.update
        # skips a state it holds bit for bit; its terms are a function of the state only).
        self.dyn = Dynamics(desc) if dyn is None else dyn
        # The law in force and its bumpless switches (command_limits.LawHost; closed_loop's on_tick hook gets it)
        self.host = LawHost(make_law, self.dyn, desc.tool_frame, v['law'], v)
        self.watchdog = Watchdog.from_params(desc.dq_max, v)
        self._watchdog_hold = False   # holding since the watchdog tripped (until clear_faults)
        self._tau_last = None
        self._target_warnings = 0
        self._warn_key = None
        self.target_warning = ''
        self.p = v
        self.sink = sink
        self._take = take_params or (lambda: None)
        self._log = log
        self._clock = clock
        self._now_ns = now_ns or (lambda: None)
        err = log.error if log is not None else None
        self.bad_state = Refusals(err, 'refused joint state')
        self.bad_residual = Refusals(err, 'refused external torque')
        self.bad_target = Refusals(err, 'refused ee_target')
        self.bad_delta = Refusals(err, 'refused scbf/nullspace_delta')
        self.bad_wrench = Refusals(err, 'refused ee_wrench')
        self.bad_scale = Refusals(err, 'refused scbf/speed_scale')
        self.limiter = CommandLimiter.from_params(desc.tau_max, v)
        lead = int(round(v['max_stamp_lead'] * 1e9))
        self.stamps = StampGuard(lead, v['resync_after'])
        self.answered = 0
        self.fallback_ticks = 0
        self.duplicate_inputs = 0     # residual / delta / wrench with a stamp already held
        self._faults_lock = threading.Lock()
        self._active = {}             # fault key -> message, while its cause lasts
        self._latched = {}            # fault key -> first message since the last clear_faults
        self._fault_logged = {}       # fault key -> steady-clock time it was last logged
        self._ns_off_latched = False  # supervisor went silent: null-space stiffness off until cleared
        self._last_state_wall = None  # steady-clock time of the last joint_states message
        self._last_stamp = -1         # the last answered state
        self._q_valid = None
        self._pending = {}            # stamp -> (q, dq): states waiting for their residual / delta / wrench
        self._wait_since = None       # steady-clock time since when a state has been waiting unanswered
        self._residuals = {}          # stamp -> r
        self._deltas = {}             # stamp -> (Δk_n, Δd_n)
        self._predictive = v.get('prediction', 'synchronous') == 'predictive'
        self._last_delta = None       # predictive: (stamp, delta) of the newest delta applied
        self._first_stamp = None      # predictive: the first state answered (the zero-delta start)
        self.delta_kinds = {'stamped': 0, 'held': 0, 'zero': 0, 'none': 0}   # predictive: deltas applied, by kind
        self._wrenches = {}           # stamp -> (6,) force, torque (NaN: refused)
        self._scales = {}             # stamp -> (scale, stop) of layer 3 (robot_impedance.safety.ssm)
        self._stop_latched = False    # no scale came: protective stop until cleared
        self.follower = ScaleFollower(int(round(v['nominal_period'] * 1e9)), int(round(v['max_stamp_gap'] * 1e9)))
        self.hold = NullspaceHold()   # a protective stop holds the whole configuration (speed_scale.py)
        self.protective_stop_ticks = 0
        self.scaled_ticks = 0

    # ------------------------------------------------------------ the law
    @property
    def law(self):
        """The law in force: the host's (a switch made through ``host`` between
        states, as the in-process loops' callers make it, holds at once)."""
        return self.host.law

    @property
    def fallback(self):
        """The law used without a residual (the host's; None for a law without the observer)."""
        return self.host.fallback

    # ------------------------------------------------------------ counters
    @property
    def stale(self) -> int:
        return self.stamps.stale

    def counters(self) -> dict:
        lim, g = self.limiter, self.stamps
        with self._faults_lock:
            active = '; '.join(self._active.values())
            latched = '; '.join(self._latched.values())
            keys = ','.join(sorted(self._latched))
        return {
            'law': self.p['law'], 'answered': self.answered, 'refused_states': self.bad_state.count,
            'refused_residuals': self.bad_residual.count, 'refused_targets': self.bad_target.count,
            'refused_deltas': self.bad_delta.count, 'refused_wrenches': self.bad_wrench.count,
            'refused_scales': self.bad_scale.count, 'protective_stop_ticks': self.protective_stop_ticks,
            'scaled_ticks': self.scaled_ticks, 'task_time_lag': f'{self.follower.lag:.6g}',
            'protective_stop_latched': self._stop_latched,
            'stale_states': g.stale, 'future_states': g.future, 'duplicate_states': g.duplicates,
            'resyncs': g.resyncs, 'duplicate_inputs': self.duplicate_inputs,
            'last_refusal': self.last_refusal(),
            'fallback_ticks': self.fallback_ticks, 'fault': active,
            'latched_faults': latched, 'latched_keys': keys, 'nullspace_stiffness_off': self._ns_off_latched,
            'law_fault': getattr(self.law, 'fault', ''), 'saturated_commands': lim.saturated,
            'rate_limited_commands': lim.rate_limited, 'nonfinite_law_outputs': lim.nonfinite,
            'ramp_alpha': f'{lim.ramp_alpha:.6g}', 'ramps': lim.ramps, 'nominal_dt_used': lim.bad_dt,
            'law_saturations': getattr(self.law, 'saturations', 0), 'target_warning': self.target_warning,
            'target_warnings': self._target_warnings, 'law_blend_alpha': f'{self.host.blend_alpha:.6g}',
            'law_switches': self.host.switches, 'watchdog_trips': self.watchdog.trips,
            **({f'deltas_{k}': n for k, n in self.delta_kinds.items()} if self._predictive else {})}

    def last_refusal(self) -> str:
        rows = [(r.what, r.last_reason) for r in (self.bad_state, self.bad_residual, self.bad_target,
                                                  self.bad_delta, self.bad_wrench, self.bad_scale) if r.count]
        return '; '.join(f'{w}: {why}' for w, why in rows)

    # ------------------------------------------------------------ faults
    @property
    def fault(self) -> str:
        """The first fault whose cause is present now ('' if none)."""
        with self._faults_lock:
            return next(iter(self._active.values()), '')

    def status(self):
        """(ok, message) for the node's status."""
        with self._faults_lock:
            active = '; '.join(self._active.values())
            latched = '; '.join(self._latched.values())
        return not (active or latched), active or (f'latched: {latched}' if latched else 'running')

    def _raise(self, key: str, message: str) -> None:
        with self._faults_lock:
            new = key not in self._active
            self._active[key] = message
            self._latched.setdefault(key, message)
        if new:
            # a fault that comes and goes (bad, good, bad, ... states) is logged at most
            # once a second; the status carries every activation
            now = self._clock()
            if self._log is not None and now - self._fault_logged.get(key, -1e18) >= 1.0:
                self._log.error(message)
                self._fault_logged[key] = now
            self.sink.fault_raised()

    def _resolve(self, key: str, note: str = '') -> None:
        if key in self._active:
            with self._faults_lock:
                self._active.pop(key, None)
            if note and self._log is not None:
                self._log.info(note)

    def _input_rule(self, key: str, came: bool, stamp: int, latched: bool = False) -> None:
        """The silent-input rule of an input a state waits for (SILENT_INPUTS[key]): it
        did not come for the state at ``stamp`` within observer_timeout: the fault
        ``key`` (the caller applies its safe action first); it came: the fault resolved,
        noting what stays ``latched`` until clear_faults."""
        who, topic, then, resumed, stays = SILENT_INPUTS[key]
        if not came:
            self._raise(key, f'{who} silent: no {topic} for the state at {stamp * 1e-9:.6f} s within '
                        f'{self.p["observer_timeout"]} s; {then}')
        elif stays is None:
            self._resolve(key, resumed)
        else:
            self._resolve(key, f'{resumed} ({stays})' if latched else '')

    def clear_faults(self):
        """(success, message) of ~/clear_faults: refused while a cause lasts."""
        with self._faults_lock:
            if self._active:
                return False, 'cause still present: ' + '; '.join(self._active.values())
            cleared = sorted(self._latched)
            self._latched.clear()
            self._ns_off_latched = False
            self._stop_latched = False
            return True, (f'cleared {cleared}' if cleared else 'no latched faults')

    # ------------------------------------------------------------ time
    def idle(self) -> None:
        """After each wait: the joint_states watchdog and the wait for a state's inputs."""
        now = self._clock()
        if (self._last_state_wall is not None and 'state_silent' not in self._active
                and now - self._last_state_wall > self.p['state_timeout']):
            self._raise('state_silent', f'joint_states silent for more than {self.p["state_timeout"]} s: nothing to '
                        'answer (the robot side applies its safe torque)')
        if self._pending and now - self._wait_since > self.p['observer_timeout']:
            self._answer_pending(max(self._pending))   # the newest, with what has come for it

    # ------------------------------------------------------------ inputs
    def state_arrived(self) -> None:
        """A joint_states message came (before it is parsed): the watchdog is fed."""
        self._last_state_wall = self._clock()
        if 'state_silent' in self._active:
            self._resolve('state_silent', 'joint_states resumed')

    def on_state(self, stamp: int, read) -> None:
        """A joint state stamped ``stamp``; ``read()`` gives (q, dq) or raises
        ValueError with the reason it cannot be used (called only when needed)."""
        before = self.stamps.last
        kind = admit_state(self.stamps, stamp, self._now_ns(), self._last_stamp, self.bad_state,
                           self.p['max_stamp_lead'])
        if kind == RESEND:
            self.sink.resend_command()   # the same answer to a re-sent state
        if kind is None or kind == RESEND:
            return                       # (a waiting one keeps its place and its wait)
        if kind == RESYNC:
            self._resync(stamp)
        try:
            q, dq = read()
        except ValueError as e:
            self.bad_state(str(e))
            self._raise('bad_state', f'refused joint state: {e}; answered with the hold g(q) of the last valid state')
            if self._q_valid is None and kind != RESYNC:
                self.stamps.last = before    # nothing answered: the stamp is not taken (a good state may use it)
            self._answer_safe(stamp)
            return
        self._resolve('bad_state')
        if not self._pending:
            self._wait_since = self._clock()
        self._pending[stamp] = (q, dq)
        while len(self._pending) > MAX_TABLE:
            del self._pending[min(self._pending)]
        self._try_answer()

    def _resync(self, stamp: int) -> None:
        """The state stream has a new time line: forget what waits, restart the ramp."""
        if self._log is not None:
            self._log.error(f'joint_states re-synchronised to a new time line at {stamp * 1e-9:.6f} s '
                            f'({self.stamps.resync_after} consecutive stamps out of order)')
        self._last_stamp = -1
        self._pending.clear()
        self._wait_since = None
        self._residuals.clear()
        self._deltas.clear()
        self._last_delta = self._first_stamp = None
        self._wrenches.clear()
        self._scales.clear()
        self.follower.reset()
        self.hold.reset()
        self.limiter.reset()

    def _input_stamp_ok(self, stamp: int, refusals) -> bool:
        """An input matched to a state by stamp: not for an answered state, not from
        the future, not a second one with the same stamp (checked by _keep)."""
        if stamp <= self._last_stamp:
            return False
        ref = self.stamps.last if self.stamps.last is not None else self._now_ns()
        if ref is not None and stamp > ref + self.stamps.max_lead_ns:
            refusals(f'stamp {stamp * 1e-9:.6f} s is more than max_stamp_lead {self.p["max_stamp_lead"]} s ahead of '
                     'the newest trusted time')
            return False
        return True

    def _needs(self):
        # Predictive: the supervisor's delta for a state is sent before the state exists;
        # the controller never waits for it (_predicted_delta).
        return (self.law.needs_external_torque, getattr(self.law, 'needs_supervisor', False) and not self._predictive,
                getattr(self.law, 'needs_wrench', False))

    def _predicted_delta(self, stamp: int):
        """Predictive mode: the delta for the state at ``stamp`` by the rules of
        robot_impedance.control.prediction.select_delta (stamped, else held within
        observer_timeout, else zero at the start, else None: supervisor silent)."""
        from robot_impedance.control.prediction import select_delta
        if self._first_stamp is None:
            self._first_stamp = stamp
        d, kind = select_delta(self._deltas, stamp, self._last_delta, self._first_stamp,
                               int(round(self.p['observer_timeout'] * 1e9)))
        self.delta_kinds[kind] += 1
        for st in [st for st in self._deltas if st <= stamp]:
            if self._last_delta is None or st > self._last_delta[0]:
                self._last_delta = (st, self._deltas[st])
            del self._deltas[st]
        return d

    def _try_answer(self) -> None:
        """Answer a waiting state once every input its law needs, stamped like it, has
        arrived (lockstep determinism). Of several waiting states (real time: a newer
        state came before the inputs of the older one) the newest complete one is
        answered and the older ones dropped; the wait for the fallback runs from the
        first unanswered state, so a stream of new states cannot postpone it."""
        if not self._pending:
            return
        need_r, need_d, need_w = self._needs()
        need_s = self._follows_scale()
        ready = [st for st in self._pending if not ((need_r and st not in self._residuals)
                                                    or (need_d and st not in self._deltas)
                                                    or (need_w and st not in self._wrenches)
                                                    or (need_s and st not in self._scales))]
        if ready:
            self._answer_pending(max(ready))

    def _answer_pending(self, stamp: int) -> None:
        q, dq = self._pending[stamp]
        for st in [st for st in self._pending if st <= stamp]:
            del self._pending[st]
        self._wait_since = self._clock() if self._pending else None
        if self._predictive and getattr(self.law, 'needs_supervisor', False):
            delta = self._predicted_delta(stamp)
        else:
            delta = self._deltas.pop(stamp, None)
        self._answer(stamp, q, dq, residual=self._residuals.pop(stamp, None), delta=delta,
                     wrench=self._wrenches.pop(stamp, None), scale=self._scales.pop(stamp, None))

    def on_residual(self, stamp: int, read) -> None:
        """The observer's residual for the state at ``stamp``; ``read()`` gives r or
        raises ValueError (called only when it can still be matched)."""
        if not self._input_stamp_ok(stamp, self.bad_residual):
            return
        try:
            r = read()
        except ValueError as e:
            self.bad_residual(str(e))
            return
        self._keep(self._residuals, stamp, r)

    def residual_refused(self, reason: str) -> None:
        self.bad_residual(reason)

    def _keep(self, table: dict, stamp: int, value) -> None:
        """Store an input stamped like the state it belongs to (the first of a stamp;
        a second is counted and dropped), and answer a state that has now all it
        waits for. Only the newest few can still be matched."""
        if stamp in table:
            self.duplicate_inputs += 1
            return
        table[stamp] = value
        while len(table) > MAX_TABLE:
            del table[min(table)]
        self._try_answer()

    def on_delta(self, stamp: int, dk: float, dd: float) -> None:
        if not self._input_stamp_ok(stamp, self.bad_delta):
            return
        d = (dk, dd)
        if not (math.isfinite(dk) and math.isfinite(dd)):   # (np.isfinite of the pair costs ~2 µs)
            self.bad_delta('non-finite null-space delta')
            return
        self._keep(self._deltas, stamp, d)

    def _follows_scale(self) -> bool:
        """Layer 3 in force: speed_scaling on a law with a pose trajectory, with the
        synchronous supervisor (layer 3 runs only there: a predictive supervisor turns it
        off, and the controller, which never waits in predictive mode, does not wait for
        scales that will not come)."""
        return (bool(self.p.get('speed_scaling')) and getattr(self.law, 'needs_supervisor', False)
                and not self._predictive)

    def on_scale(self, stamp: int, scale: float, stop: float) -> None:
        """Layer 3's (scale, stop) for the state at ``stamp`` (scbf/speed_scale), checked
        like the delta: a refused one is not stored (the state then waits, and without it
        the protective stop applies)."""
        if not self._input_stamp_ok(stamp, self.bad_scale):
            return
        why = check_scale(float(scale), float(stop))
        if why is not None:
            self.bad_scale(why)
            return
        self._keep(self._scales, stamp, (float(scale), float(stop) == 1.0))

    def on_wrench(self, stamp: int, read) -> None:
        """The F/T wrench for the state at ``stamp``; ``read()`` gives (frame, (6,)
        force and torque) or raises ValueError."""
        if not self._input_stamp_ok(stamp, self.bad_wrench):
            return
        try:
            frame, w = read()
            if frame not in ('', 'world'):
                raise ValueError(f'frame {frame!r} is not world')
        except ValueError as e:
            self.bad_wrench(str(e))
            w = np.full(6, np.nan)     # came, refused: the law holds (never read as "no force")
        self._keep(self._wrenches, stamp, w)

    def wrench_refused(self, reason: str) -> None:
        self.bad_wrench(reason)        # no stamp to match it to: the law waits, then holds

    def on_target(self, frame: str, pos, quat=None) -> bool:
        """A new tool target (ee_target), checked as its parameter twin x_d is;
        False (counted, logged) when refused."""
        if frame not in ('', 'world'):
            self.bad_target(f'frame {frame!r} is not world')
            return False
        reason = validate(_SPECS['x_d'], [float(x) for x in pos])
        if reason is not None:
            self.bad_target(reason.replace('x_d', 'ee_target position', 1))
            return False
        if quat is not None and any(quat) and quat_norm_error(quat) > 1e-3:
            self.bad_target(f'quaternion {list(map(float, quat))} is not a unit one')
            return False
        for law in (self.law, self.fallback):
            if law is not None and hasattr(law, 'set_target'):
                law.set_target(np.asarray(pos, dtype=float))
        return True

    def target_refused(self, reason: str) -> None:
        self.bad_target(reason)

    # ------------------------------------------------------------ answers
    def _refresh_params(self) -> None:
        new = self._take()
        if new is None:
            return
        if new['law'] != self.p['law']:
            # Bumpless: the new law starts from the present pose (x_d, q_d not set in this
            # update are the present ones) and the command blends over law_blend_time.
            explicit = [k for k in ('x_d', 'q_d') if new[k] != self.p[k]]
            self.host.switch(new['law'], new, explicit)
            self._residuals.clear()
            self._wrenches.clear()
            self._pending.clear()
            self._wait_since = None
            if self._log is not None:
                self._log.info(f'law -> {new["law"]}')
        else:
            self.law.configure(new)   # gains change whole, the law's state is kept
            if self.fallback is not None:
                self.fallback.configure(new)
        if any(new[k] != self.p[k] for k in LIMIT_KEYS):
            self.limiter.configure(LimitParams.from_params(self.desc.tau_max, new))
        if any(new[k] != self.p[k] for k in ('max_joint_speed_factor', 'max_power')):
            self.watchdog = Watchdog.from_params(self.desc.dq_max, new)
        self.host.blend_time = float(new['law_blend_time'])
        self.follower.nominal_ns = int(round(new['nominal_period'] * 1e9))
        self.follower.max_gap_ns = int(round(new['max_stamp_gap'] * 1e9))
        self.stamps.configure(int(round(new['max_stamp_lead'] * 1e9)), new['resync_after'])
        self.p = new

    def _answer(self, stamp: int, q, dq, residual, delta=None, wrench=None, scale=None) -> None:
        self._refresh_params()
        law = self.law
        if getattr(law, 'needs_supervisor', False):
            if delta is None:
                # Supervisor silent: the null-space target q_D is no longer vouched for.
                # Its own safety shutdown (seed 2 §VI): null-space stiffness to ~0
                # (k_n + Δk_n = 0.01 Nm/rad), damping nominal; latched until clear_faults.
                self.fallback_ticks += 1
                self._ns_off_latched = True
            self._input_rule('supervisor_silent', delta is not None, stamp, self._ns_off_latched)
            if delta is None or self._ns_off_latched:
                delta = (-self.p['k_n'] + 0.01, max(0.0, float(delta[1])) if delta is not None else 0.0)
        if law.needs_external_torque and residual is None:
            law = self.fallback
            self.fallback_ticks += 1
            self._input_rule('observer_silent', False, stamp)
        elif residual is not None:
            self._input_rule('observer_silent', True, stamp)
        t_task, s_ref, stop = stamp * 1e-9, 1.0, None
        if law is self.law and self._follows_scale():
            if scale is None:
                # No scale vouches for the task's speed: protective stop (the pose held),
                # latched like the delta's silence until clear_faults.
                self._stop_latched = True
            self._input_rule('scale_silent', scale is not None, stamp, self._stop_latched)
            sc, stop = (0.0, True) if (scale is None or self._stop_latched) else scale
            t_task, s_ref = self.follower.advance(stamp, sc, stop)
            self.protective_stop_ticks += int(stop)
            self.scaled_ticks += int(not stop and s_ref < 1.0)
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
            x = LawInput(t_task, q, dq, residual, delta, wrench)
            tau = law.compute(x)
            corr = scaled_reference_torque(law, t_task, s_ref) if s_ref != 1.0 else None
            if corr is not None:
                tau = tau + corr
            if stop is not None:
                corr = law_hold_torque(law, self.hold, q, t_task, s_ref, stop, delta)
                if corr is not None:
                    tau = tau + corr
            tau = self.host.blend(x, tau)
        key = (id(law), getattr(law, 'target_warnings', 0))
        if key != self._warn_key:         # a target the law had to move into the workspace
            self._warn_key = key
            if key[1] and law.warning:
                self._target_warnings += 1
                self.target_warning = law.warning
                if self._log is not None:
                    self._log.warning(law.warning)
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
        self.sink.command(stamp, tau)
        p, R = self.dyn.frame_pose(self.desc.tool_frame)
        self.sink.pose(stamp, p, R)
        if getattr(law, 'estimate', None) is not None and law is self.law:
            self.sink.estimate(stamp, law.estimate)
        self.answered += 1

    def _answer_safe(self, stamp: int) -> None:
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
        self.sink.command(stamp, tau)
