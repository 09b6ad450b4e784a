"""Node-level tests of scbf_supervisor: a real process, real topics and services.
Bad head input is treated as the worst case (a latched safety shutdown of the
null-space motion), never as "far away".

The tests that need no fresh process share one supervisor (``supervisor``, module
scope): their stamps continue above every stamp it has seen (``LINE``); each starts
from the nominal answer (``_settle``: ~/reset and a head far away, answered without
shutdown) and sets back the parameters it changes; they come first. A test that
needs a node that has never seen a head pose, or other start parameters, starts its
own (``solo``: the shared one stopped first)."""
from __future__ import annotations

import math

import pytest
from std_srvs.srv import Trigger

from robot_impedance.nodes.procs import NodeProcess
from probes import FAR, SharedNode, StampLine
from probes import SupervisorProbe as Probe
from rosutil import client

pytestmark = pytest.mark.timeout(120)

PARAMS = {'robot': 'panda', 'head_max_age': 0.05}
LINE = StampLine()      # the stamps the shared supervisor has seen


def _start(tmp_path, **params):
    p = NodeProcess('scbf_supervisor', params={**PARAMS, **params}, log_path=tmp_path / 'sup.log')
    p.start()
    return p


@pytest.fixture(scope='module')
def shared(tmp_path_factory):
    d = tmp_path_factory.mktemp('supervisor')
    node = SharedNode(lambda: NodeProcess('scbf_supervisor', params=PARAMS, log_path=d / 'sup.log'))
    yield node
    node.stop()


@pytest.fixture
def supervisor(shared):
    """The module's shared scbf_supervisor; a test that sends states settles it first (``_settle``)."""
    return shared.get()


@pytest.fixture
def solo(shared):
    """No shared supervisor while the test runs a supervisor of its own."""
    shared.stop()


@pytest.fixture
def fresh_supervisor(solo, tmp_path):
    """A supervisor of its own: one that has never seen a head pose."""
    p = _start(tmp_path)
    yield p
    assert p.stop() == 0, p.log_text()


def _step(c, pr, t_ns, n_before):
    pr.state(t_ns)
    assert c.spin_until(lambda: len(pr.deltas) > n_before, 10), 'no answer'
    d = pr.deltas[-1]
    assert pr.stamp(d) == t_ns
    return d


def _until(c, pr, t_ns, shutdown: bool, tries: int = 30):
    """Answers to states t_ns, t_ns + 1 µs, ... until the shutdown flag is as
    expected: head_pose and joint_states are separate topics, so on a loaded machine
    the state may overtake the head pose it should be judged with. Returns the
    answer, or fails after ``tries`` states (30 µs of stamps, far below any age
    limit)."""
    for i in range(tries):
        d = _step(c, pr, t_ns + i * 1000, len(pr.deltas))
        if (d.vector.z == 1.0) == shutdown:
            return d
        c.spin_for(0.05)
    raise AssertionError(f'shutdown never became {shutdown}')


def _settle(c, pr, rounds: int = 10):
    """The shared supervisor from wherever an earlier test left it to the nominal
    answer: matched, then ~/reset (applied at the next state), a head far away and a
    state, until that state is answered without shutdown (a state that overtook its
    head pose is judged with the earlier head, perhaps a bad one, and shuts down
    again; the first answers of a node just started can be lost). The probe's stamps
    then start above the settling ones."""
    assert c.spin_until(lambda: pr.pub_js.get_subscription_count() > 0 and
                        pr.pub_head.get_subscription_count() > 0, 30)
    c.spin_for(0.3)
    for k in range(1, rounds + 1):
        assert c.call(Trigger, '/scbf_supervisor/reset', Trigger.Request()).success
        t = k * 1_000_000
        pr.head(t, FAR)
        c.spin_for(0.2)
        n = len(pr.deltas)
        pr.state(t)      # (an answer lost while the node's writer matches the probe: the next round)
        if (c.spin_until(lambda: len(pr.deltas) > n, 3) and pr.stamp(pr.deltas[-1]) == t
                and pr.deltas[-1].vector.z == 0.0):
            pr.base = LINE.next()
            return
    raise AssertionError(f'no answer without shutdown in {rounds} rounds')


@pytest.mark.parametrize('fault', ['stale', 'frame', 'jump'])
def test_stale_wrong_frame_or_jumping_head_is_the_worst_case(supervisor, fault):
    with client() as c:
        pr = Probe(c, LINE)
        _settle(c, pr)
        pr.head(1_000_000, FAR)
        c.spin_for(0.2)
        _until(c, pr, 1_000_000, shutdown=False)
        if fault == 'stale':
            t = 1_000_000 + 200_000_000          # 0.2 s after the last head pose > head_max_age
        elif fault == 'frame':
            t = 2_000_000
            pr.head(t, FAR, frame='camera')
        else:
            t = 2_000_000
            pr.head(t, [FAR[0], FAR[1] - 0.5, FAR[2]])  # 0.5 m in 1 ms: 500 m/s
        c.spin_for(0.2)
        d = _until(c, pr, t, shutdown=True)
        t = pr.stamp(d)
        assert c.spin_until(lambda: pr.states and pr.stamp(pr.states[-1]) == t, 5)
        assert pr.field(pr.states[-1], 'qp_status') in (4, 5)   # head_unknown / shutdown


def test_gains_refused_with_a_reason(supervisor):
    with client() as c:
        old = c.get_params('scbf_supervisor', ['gamma', 'a_br', 'head_max_speed'])
        try:
            for bad in ({'gamma': -1.0}, {'a_br': float('nan')}, {'head_max_speed': 0.0}):
                res = c.set_params('scbf_supervisor', bad)
                assert not res[0].successful and res[0].reason, bad
            assert c.get_params('scbf_supervisor', list(old)) == old     # the old values kept
            assert c.set_params('scbf_supervisor', {'gamma': 2.0})[0].successful
            assert c.get_params('scbf_supervisor', ['gamma'])['gamma'] == 2.0
        finally:
            assert all(r.successful for r in c.set_params('scbf_supervisor', old))


def test_a_gain_change_reaches_the_qp_at_the_next_state(supervisor):
    """k_n is a bound of the QP (positivity, eq. 44): after k_n changes the shutdown
    action, Δk_n = −k_n + ε_k, follows the new value at the next state (states 0.2 s
    after the last head pose, older than head_max_age: the shutdown action applies)."""
    with client() as c:
        pr = Probe(c, LINE)
        _settle(c, pr)
        k_n = c.get_params('scbf_supervisor', ['k_n'])['k_n']
        assert k_n == 10.0
        try:
            assert _step(c, pr, 200_000_000, len(pr.deltas)).vector.x == pytest.approx(-10.0 + 0.01)
            assert c.set_params('scbf_supervisor', {'k_n': 20.0})[0].successful
            assert _step(c, pr, 201_000_000, len(pr.deltas)).vector.x == pytest.approx(-20.0 + 0.01)
        finally:
            assert c.set_params('scbf_supervisor', {'k_n': k_n})[0].successful


def test_head_far_away_leaves_the_nominal_gains_and_bad_heads_shut_down(fresh_supervisor):
    """(Its own process: the first answer is the one before any head pose.)"""
    with client() as c:
        pr = Probe(c)
        assert c.spin_until(lambda: pr.pub_js.get_subscription_count() > 0 and
                            pr.pub_head.get_subscription_count() > 0, 30)
        c.spin_for(0.3)
        # Before any head pose: the shutdown action, not latched.
        d = _step(c, pr, 1_000_000, 0)
        assert d.vector.z == 1.0 and d.vector.x < 0
        # A head far away: solved, small variation, h_min positive and finite.
        t = 2_000_000
        pr.head(t, FAR)
        c.spin_for(0.2)
        d = _until(c, pr, t, shutdown=False)
        t = pr.stamp(d)
        assert c.spin_until(lambda: pr.states and pr.stamp(pr.states[-1]) == t, 5)
        s = pr.states[-1]
        assert pr.field(s, 'h_min') > 0 and pr.field(s, 'qp_status') == 0
        # A NaN head: the worst case, latched shutdown; stiffness to ~0, never "far".
        t = 3_000_000
        pr.head(t, [math.nan, 0.0, 0.5])
        c.spin_for(0.2)
        d = _until(c, pr, t, shutdown=True)
        assert d.vector.x == pytest.approx(-10.0 + 0.01)
        # A good head again does not clear the latch ...
        t = 4_000_000
        pr.head(t, FAR)
        c.spin_for(0.2)
        assert _step(c, pr, t, len(pr.deltas)).vector.z == 1.0
        # ... the reset service does.
        assert c.call(Trigger, '/scbf_supervisor/reset', Trigger.Request()).success
        t = 5_000_000
        pr.head(t, FAR)
        c.spin_for(0.2)
        _until(c, pr, t, shutdown=False)
        assert c.spin_until(lambda: int(pr.status.get('refused_head_poses', 0)) >= 1, 5), pr.status


def test_stale_head_shuts_down_while_stale_then_recovers(solo, tmp_path):
    """Real time: a stale head gives the shutdown action for as long as it is stale;
    with fresh poses again (every h above its margin) it clears by itself after
    recover_hold of ticks (latch false, the default)."""
    p = _start(tmp_path, recover_hold=0.005)
    try:
        with client() as c:
            pr = Probe(c)
            assert c.spin_until(lambda: pr.pub_js.get_subscription_count() > 0 and
                                pr.pub_head.get_subscription_count() > 0, 30)
            c.spin_for(0.3)
            pr.head(1_000_000, FAR)
            c.spin_for(0.2)
            _until(c, pr, 1_000_000, shutdown=False)
            d = _step(c, pr, 300_000_000, len(pr.deltas))       # 0.3 s after the head: stale
            assert d.vector.z == 1.0
            assert _step(c, pr, 301_000_000, len(pr.deltas)).vector.z == 1.0   # still stale
            t = 400_000_000
            pr.head(t, FAR)
            c.spin_for(0.2)
            d = _until(c, pr, t, shutdown=False)                  # after recover_hold / dt ticks
            assert pr.stamp(d) >= t + 4 * 1000
    finally:
        assert p.stop() == 0, p.log_text()


def test_head_sampled_from_the_trajectory_by_the_state_stamp(solo, tmp_path):
    """head_source trajectory: no head_pose at all, the head is the trajectory at each
    state's stamp (lockstep: sim time, so a loaded head publisher cannot leave gaps)."""
    p = NodeProcess('scbf_supervisor', params={'robot': 'panda', 'head_source': 'trajectory',
                                               'head_trajectory': 'seed2_paper'}, log_path=tmp_path / 'sup.log')
    p.start()
    try:
        with client() as c:
            pr = Probe(c)
            assert c.spin_until(lambda: pr.pub_js.get_subscription_count() > 0, 30)
            c.spin_for(0.3)
            h = []
            # states 0.4 s apart (within max_stamp_lead of the one before: a larger jump is refused)
            for k, t in enumerate((100_000_000, 500_000_000, 900_000_000, 1_300_000_000, 1_700_000_000,
                                   2_000_000_000)):
                d = _step(c, pr, t, len(pr.deltas))
                assert d.vector.z == 0.0    # answered with a head from the first state on
                assert c.spin_until(lambda: pr.states and pr.stamp(pr.states[-1]) == t, 5)
                h.append(pr.field(pr.states[-1], 'distance_min'))
            assert math.isfinite(h[0]) and math.isfinite(h[-1]) and h[-1] < h[0] - 0.2   # the head came closer
    finally:
        assert p.stop() == 0, p.log_text()
