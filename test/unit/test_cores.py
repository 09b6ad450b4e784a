"""The node cores (pure, no ROS): ObserverCore and SupervisorCore do per tick what their
nodes do, and the three cores (controller, observer, supervisor) share one joint_states
stamp prologue (guards.admit_state): the same stream of stamps is answered, re-sent,
dropped and refused alike by each."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_impedance.control.controller_core import PARAMS as CONTROLLER_PARAMS
from robot_impedance.control.controller_core import ControllerCore, NullSink
from robot_impedance.control.guards import RESEND
from robot_impedance.control.observer_core import ANSWER, NOMINAL_DT
from robot_impedance.control.observer_core import PARAMS as OBSERVER_PARAMS
from robot_impedance.control.observer_core import ObserverCore
from robot_impedance.control.observers import MomentumObserver
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.model.robots import load_robot
from robot_impedance.safety.supervisor_core import PARAMS as SUPERVISOR_PARAMS
from robot_impedance.safety.supervisor_core import SupervisorCore

MS = 1_000_000
FAR = np.array([3.0, 3.0, 3.0])    # a head far from every link


@pytest.fixture(scope='module')
def panda():
    return load_robot('panda')


def _defaults(specs, **over):
    return {**{s.name: s.default for s in specs}, **over}


def _state(desc, k: int):
    """A valid state near home (k varies it a little), with an applied torque."""
    q = np.asarray(desc.q_home, dtype=float) + 1e-3 * math.sin(0.1 * k)
    dq = np.full(desc.nq, 1e-3 * math.cos(0.1 * k))
    return q, dq, np.full(desc.nq, 0.1)


def _bad():
    raise ValueError('position is not finite')


def test_observer_core_answers_as_the_momentum_observer_and_resends_without_touching_it(panda):
    core = ObserverCore(panda, _defaults(OBSERVER_PARAMS))
    ref = MomentumObserver(Dynamics(panda), [8.0] * 7, NOMINAL_DT, max_dt=0.05, max_residual=1000.0)
    for k in range(20):
        q, dq, tau = _state(panda, k)
        tau = tau + (5.0 if k >= 5 else 0.0)     # a torque the model does not explain: r grows
        assert core.on_state(k * MS, lambda: (q, dq, tau)) == ANSWER
        np.testing.assert_array_equal(core.r, ref.update(k * MS * 1e-9, q, dq, tau))   # the stamp in s, as the node
    r = core.r.copy()
    assert np.linalg.norm(r) > 0.0
    assert core.on_state(19 * MS, lambda: _state(panda, 99)) == RESEND      # re-sent: the same answer
    np.testing.assert_array_equal(core.r, r)
    assert core.on_state(3 * MS, lambda: _state(panda, 3)) is None          # older: dropped, counted
    assert core.counters()['stale_states'] == 1 and core.answered == 20
    assert core.wrench().shape == (6,) and np.all(np.isfinite(core.wrench()))


def test_observer_core_refuses_a_future_or_broken_state_without_taking_its_stamp(panda):
    core = ObserverCore(panda, _defaults(OBSERVER_PARAMS))
    assert core.on_state(0, lambda: _state(panda, 0)) == ANSWER
    assert core.on_state(2_000 * MS, lambda: _state(panda, 1)) is None       # 2 s ahead: refused
    assert core.bad_state.count == 1 and 'max_stamp_lead' in core.bad_state.last_reason
    assert core.on_state(1 * MS, _bad) is None                              # broken: refused
    assert core.bad_state.count == 2 and core.stamps.last == 0               # neither took a stamp
    assert core.on_state(1 * MS, lambda: _state(panda, 1)) == ANSWER         # the good state may use it
    assert core.counters()['future_states'] == 1 and core.status() == (True, 'running')


def test_observer_core_latches_a_divergence_with_contact(panda):
    raised = []
    core = ObserverCore(panda, _defaults(OBSERVER_PARAMS, max_residual=1.0), fault_raised=lambda: raised.append(1))
    for k in range(10):
        q, dq, tau = _state(panda, k)
        core.on_state(k * MS, lambda: (q, dq, tau + 100.0))
    ok, message = core.status()
    assert not ok and 'diverged' in message and raised and core.diverged.count >= 1
    assert core.contact and not core.r.any()     # restarted at r = 0, contact held: never "no contact"


def test_supervisor_core_waits_for_the_head_then_answers_and_refuses_bad_heads(panda):
    core = SupervisorCore(panda, _defaults(SUPERVISOR_PARAMS))
    q, dq, _ = _state(panda, 0)
    assert core.on_state(0, lambda: (q, dq)) == ANSWER
    a = core.answer
    assert a.waiting and a.shutdown and a.result is None and core.answered == 0   # no head yet: shutdown action
    core.on_head(0, 'base', FAR)
    assert core.bad_head.count == 1 and 'frame' in core.bad_head.last_reason
    core.on_head(1 * MS, 'world', FAR)
    assert core.on_state(1 * MS, lambda: (q, dq)) == ANSWER
    a = core.answer
    assert not a.waiting and not a.shutdown and a.result is not None and core.answered == 1
    assert a.out == 1 * MS and a.scale is None                           # synchronous, layer 3 off
    np.testing.assert_allclose(a.z, (0.0, 0.0), atol=1e-9)              # far away: the nominal gains
    assert len(core.state_record(a.result)) == 11
    assert core.on_state(1 * MS, _bad) == RESEND                         # re-sent: the reader is not called
    core.on_head(2 * MS, 'world', FAR + 1.0)                             # 1.7 m in 1 ms: a jump
    assert core.on_state(2 * MS, lambda: (q, dq)) == ANSWER
    assert core.answer.shutdown and core.unknown_head_ticks == 2       # unknown (and before the first): worst case
    assert core.on_state(3 * MS, _bad) is None and core.stamps.last == 2 * MS


# One stream of stamps through the three cores: each answers, re-sends and drops the same.
_STEP = st.sampled_from([1, 1, 1, 0, -1, -3, 600, 2])   # [ms]: forward, duplicate, older, 0.6 s ahead


@settings(derandomize=True, max_examples=40, deadline=None)
@given(steps=st.lists(_STEP, min_size=1, max_size=40), bad=st.sets(st.integers(0, 39), max_size=5))
def test_the_three_cores_share_one_stamp_prologue(panda, capsules, steps, bad):
    ctl_sink = NullSink()
    ctl = ControllerCore(panda, _defaults(CONTROLLER_PARAMS, robot='panda'), ctl_sink)
    obs = ObserverCore(panda, _defaults(OBSERVER_PARAMS))
    sup = SupervisorCore(panda, _defaults(SUPERVISOR_PARAMS), capsules=capsules, head_trajectory=_FarHead())
    # The controller's stamps as the others' until a broken state: it answers one after a
    # valid state with its hold torque and keeps that stamp (its own safe state).
    same = True
    stamp = 10 * MS
    for i, step in enumerate(steps):
        stamp = max(0, stamp + step * MS)
        good = _state(panda, i)
        read_obs = _bad if i in bad else (lambda: good)
        read = _bad if i in bad else (lambda: good[:2])
        n_cmd = ctl_sink.commands
        ctl.on_state(stamp, read)
        k_obs = obs.on_state(stamp, read_obs)
        k_sup = sup.on_state(stamp, read)
        assert k_obs == k_sup, (i, stamp)
        assert obs.last_stamp == sup.last_stamp and obs.stamps.last == sup.stamps.last
        if same:
            answered = ctl_sink.commands > n_cmd
            if i in bad and (answered or ctl.stamps.last != obs.stamps.last):
                same = False
            else:
                assert answered == (k_obs is not None), (i, stamp, k_obs)
                assert ctl.stamps.last == obs.stamps.last
    for key in ('stale_states', 'future_states', 'resyncs', 'refused_states'):
        assert obs.counters()[key] == sup.counters()[key], key
        if same:
            assert ctl.counters()[key] == obs.counters()[key], key


class _FarHead:
    """A head trajectory standing far away."""

    def position(self, t):
        return FAR

    def velocity(self, t):
        return np.zeros(3)


@pytest.fixture(scope='module')
def capsules(panda):
    from robot_impedance.safety.capsules import default_capsules
    return default_capsules(panda)


def test_supervisor_core_restarts_task_time_and_hold_on_a_new_time_line(panda):
    """A re-sync (resync_after states on an older time line) restarts the supervisor's
    task time and drops a stop's held configuration, as ControllerCore._resync does on
    the controller's side, so both sides keep following one reference."""
    from robot_impedance.safety.capsules import default_capsules
    ms = 1_000_000
    dyn = Dynamics(panda)
    q0 = np.asarray(panda.q_home, dtype=float)
    dyn.update(q0, np.zeros(7))
    hand = dyn.frame_pose('panda_hand')[0]

    class Head:   # beside the hand for 10 ms (a protective stop), then far away
        def position(self, t):
            return hand + np.array([0.05, 0.0, 0.0]) if 1.0 < t < 1.01 else np.array([3.0, 3.0, 3.0])

        def velocity(self, t):
            return np.zeros(3)

    p = _defaults(SUPERVISOR_PARAMS, ssm=True, ssm_resume_rate=1.0)
    core = SupervisorCore(panda, p, capsules=default_capsules(panda), head_trajectory=Head())
    stamp = 1000 * ms
    for _ in range(40):
        stamp += ms
        core.on_state(stamp, lambda: (q0, np.zeros(7)))
    assert core.hold.anchor is not None and core.follower.lag > 0.03       # stopped, its task time behind
    for k in range(p['resync_after'] + 2):
        core.on_state(10 * ms + k * ms, lambda: (q0, np.zeros(7)))
    assert core.stamps.resyncs == 1
    assert core.follower.lag < 0.005                                        # restarted on the new time line
    assert core.hold.anchor is None or np.array_equal(core.hold.anchor, q0)  # re-anchored at the present q only


class _GuardReference:
    """StampGuard.check as its docstring states it, in its plainest form (peek, then the
    earlier of the trusted time and the own last stamp by min over a list)."""

    def __init__(self, max_lead_ns, resync_after):
        from robot_impedance.control.guards import DUPLICATE, FUTURE, NEW, RESYNC, STALE
        self.k = dict(DUPLICATE=DUPLICATE, FUTURE=FUTURE, NEW=NEW, RESYNC=RESYNC, STALE=STALE)
        self.max_lead_ns, self.resync_after = max_lead_ns, resync_after
        self.last = None
        self.duplicates = self.stale = self.future = self.resyncs = self._run = 0
        self._run_last = None

    def check(self, stamp, trusted_ns=None, own=True):
        k = self.k
        kind = k['NEW'] if self.last is None or stamp > self.last else (
            k['DUPLICATE'] if stamp == self.last else k['STALE'])
        if kind == k['DUPLICATE']:
            self.duplicates += 1
            return kind
        refs = [r for r in (trusted_ns, self.last if own else None) if r is not None]
        ref = min(refs) if refs else None
        if kind == k['NEW'] and (ref is None or stamp <= ref + self.max_lead_ns):
            self._run, self._run_last = 0, None
            self.last = stamp
            return kind
        if kind == k['NEW']:
            kind = k['FUTURE']
            self.future += 1
        else:
            self.stale += 1
        self._run = self._run + 1 if self._run_last is not None and stamp > self._run_last else 1
        self._run_last = stamp
        if self._run >= self.resync_after:
            self._run, self._run_last = 0, None
            self.last = stamp
            self.resyncs += 1
            return k['RESYNC']
        return kind


def test_stamp_guard_classifies_as_its_plain_form():
    """StampGuard.check (its inlined form) classifies and counts every stamp of seeded
    streams as the plain form does: steps forward, repeats, steps back, jumps past
    max_stamp_lead, new time lines, with and without a trusted time and its own stamp."""
    from robot_impedance.control.guards import StampGuard
    rng = np.random.default_rng(1225)
    kinds = set()
    for trial in range(40):
        lead, after = int(rng.integers(0, 5)) * 1_000_000, int(rng.integers(1, 4))
        g, ref = StampGuard(lead, after), _GuardReference(lead, after)
        stamp = int(rng.integers(0, 10)) * 1_000_000
        for _ in range(300):
            stamp += int(rng.choice([1, 1, 1, 0, -1, -5, 3, 8, -100])) * 1_000_000
            trusted = None if rng.random() < 0.4 else stamp + int(rng.integers(-6, 3)) * 1_000_000
            own = bool(rng.random() < 0.8)
            a, b = g.check(stamp, trusted, own=own), ref.check(stamp, trusted, own)
            assert a == b
            kinds.add(a)
            assert (g.last, g.duplicates, g.stale, g.future, g.resyncs) == \
                (ref.last, ref.duplicates, ref.stale, ref.future, ref.resyncs)
    assert len(kinds) == 5    # NEW, DUPLICATE, STALE, FUTURE and RESYNC all taken
