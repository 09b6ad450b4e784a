"""The compiled kernels of the controller's model (robot_impedance/kernels/dynamics.py)
and the Dynamics code paths built on them, against the numpy formulas they replace,
written out here (exact comparisons: the kernels copy, they compute nothing)."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_impedance.model.dynamics import Dynamics
from robot_impedance.kernels.dynamics import store_state
from robot_impedance.model.robots import load_robot

RNG_SEED = 20261214


def _finite_ref(q, dq):
    """What Dynamics.update tested before: np.isfinite over both."""
    return bool(np.all(np.isfinite(q)) and np.all(np.isfinite(dq)))


def test_store_state_copies_finite_states_and_refuses_the_others():
    rng = np.random.default_rng(RNG_SEED)
    q_out, dq_out = np.zeros(7), np.zeros(7)
    for k in range(300):
        q, dq = rng.normal(0, 2, 7), rng.normal(0, 2, 7)
        if k % 3 == 1:
            (q if k % 2 else dq)[k % 7] = (np.nan, np.inf, -np.inf)[(k // 3) % 3]
        if k % 5 == 0:
            q.setflags(write=False)            # read-only inputs are taken as they are
        before = q_out.copy(), dq_out.copy()
        ok = store_state(q, dq, q_out, dq_out)
        assert bool(ok) == _finite_ref(q, dq) and ok in (0, 1), k
        if ok:
            assert np.array_equal(q_out, q) and np.array_equal(dq_out, dq)
        else:                                  # untouched
            assert np.array_equal(q_out, before[0]) and np.array_equal(dq_out, before[1])
    # strided views (a column of a matrix) read element by element
    A = rng.normal(size=(7, 3))
    assert store_state(A[:, 1], A[:, 2], q_out, dq_out)
    assert np.array_equal(q_out, A[:, 1]) and np.array_equal(dq_out, A[:, 2])
    # 1e308 · 0 is 0: large finite values pass (no overflow, unlike a sum of squares)
    assert store_state(np.full(7, 1e308), np.full(7, -1e308), q_out, dq_out)


def test_store_state_tells_the_state_it_holds_bit_for_bit():
    rng = np.random.default_rng(RNG_SEED + 1)
    q_out, dq_out = np.zeros(7), np.zeros(7)
    for k in range(200):
        q, dq = rng.normal(0, 2, 7), rng.normal(0, 2, 7)
        assert store_state(q, dq, q_out, dq_out) == 1
        assert store_state(q.copy(), dq.copy(), q_out, dq_out) == 2      # the same values: nothing written
        changed = (q.copy(), dq.copy())
        i = k % 7
        x = changed[k % 2]
        x[i] = np.nextafter(x[i], np.inf) if k % 3 else -x[i]
        assert store_state(*changed, q_out, dq_out) == 1, k              # one ULP away, or the sign: stored
        assert np.array_equal(q_out, changed[0]) and np.array_equal(dq_out, changed[1])
    z = np.zeros(7)
    assert store_state(z, z, q_out, dq_out) == 1 and store_state(z, z, q_out, dq_out) == 2
    assert store_state(-z, z, q_out, dq_out) == 1 and np.signbit(q_out).all()   # -0.0 is not 0.0
    bad = z.copy()
    bad[3] = np.nan
    assert store_state(bad, z, q_out, dq_out) == 0


@pytest.fixture(scope='module')
def dyn():
    return Dynamics(load_robot('lwr4'))


def test_update_keeps_the_state_on_refusal_and_hands_out_copies(dyn):
    rng = np.random.default_rng(RNG_SEED)
    q, dq = rng.normal(size=7), rng.normal(size=7)
    dyn.update(q, dq)
    for bad in (np.nan, np.inf):
        q_bad = q + 1.0
        q_bad[2] = bad
        with pytest.raises(ValueError, match='q must be finite'):
            dyn.update(q_bad, dq)
        with pytest.raises(ValueError, match='dq must be finite'):
            dyn.update(q + 1.0, np.where(np.arange(7) == 4, bad, dq))
        assert np.array_equal(dyn.q, q) and np.array_equal(dyn.dq, dq)
    with pytest.raises(ValueError, match='shape'):
        dyn.update(np.zeros(6), dq)
    # the state is copied in: changing the caller's arrays changes nothing
    q_keep, dq_keep = q.copy(), dq.copy()
    q[:] = 0.0
    dq[:] = 0.0
    assert np.array_equal(dyn.q, q_keep) and np.array_equal(dyn.dq, dq_keep)
    # and the properties are copies of it
    dyn.q[:] = 5.0
    assert np.array_equal(dyn.q, q_keep)
    # lists and integer arrays are taken as before
    dyn.update(list(q_keep), dq_keep.tolist())
    assert np.array_equal(dyn.q, q_keep)
    dyn.update(np.arange(7), np.zeros(7, dtype=int))
    assert np.array_equal(dyn.q, np.arange(7.0)) and np.array_equal(dyn.dq, np.zeros(7))


def test_update_gives_pinocchios_terms_and_the_accessors_contract(dyn):
    """Every term as computeAllTerms gives it (the formula before, here on a data of
    its own), bit for bit; the cached accessors are read-only, stable after the next
    update, and refuse to answer before the first one."""
    fresh = Dynamics(dyn.desc)
    for read in (fresh.mass, fresh.gravity, fresh.nonlinear, lambda: fresh.frame_origin(1)):
        with pytest.raises(RuntimeError):
            read()
    m, d = dyn.model, dyn.model.createData()
    fid = dyn.frame_id(dyn.desc.tool_frame)
    rng = np.random.default_rng(RNG_SEED + 1)
    prev = None
    for _ in range(20):
        q, dq = rng.normal(size=7), rng.normal(size=7)
        dyn.update(q, dq)
        pin.computeAllTerms(m, d, q, dq)
        pin.updateFramePlacements(m, d)
        M, h, g = dyn.mass(), dyn.nonlinear(), dyn.gravity()
        assert np.array_equal(M, d.M) and np.array_equal(h, d.nle) and np.array_equal(g, d.g)
        assert dyn.mass() is M and dyn.gravity() is g           # cached until the next update
        for a in (M, h, g):
            assert not a.flags.writeable
        p = dyn.frame_origin(fid)
        assert np.array_equal(p, d.oMf[fid].translation) and np.array_equal(p, dyn.frame_pose(dyn.desc.tool_frame)[0])
        assert not p.flags.writeable
        assert np.array_equal(dyn.frame_terms(fid)[0], p)
        if prev is not None:                                    # the previous tick's copies are intact
            assert np.array_equal(prev[0], prev[1])
        prev = (g, g.copy())


def test_an_unchanged_state_keeps_every_result_and_a_changed_one_recomputes(dyn):
    """The second update with the state the model holds (the observer's and the
    controller's update of one shared model in a tick) skips Pinocchio's pass: the
    cached terms are the same objects; any other state, also a return to an earlier
    one, gives that state's terms; a fresh model at q = 0 computes on its first update."""
    fresh = Dynamics(dyn.desc)
    fresh.update(np.zeros(7), np.zeros(7))                  # the buffers' initial values
    ref = dyn.model.createData()
    pin.computeAllTerms(dyn.model, ref, np.zeros(7), np.zeros(7))
    assert np.array_equal(fresh.mass(), ref.M) and np.array_equal(fresh.gravity(), ref.g)
    rng = np.random.default_rng(RNG_SEED + 2)
    states = [(rng.normal(size=7), rng.normal(size=7)) for _ in range(3)]
    for k in range(12):
        q, dq = states[k % 3] if k % 4 else states[0]
        dyn.update(q, dq)
        M, g, C = dyn.mass(), dyn.gravity(), dyn.coriolis_matrix_view()
        dyn.update(q.copy(), dq.copy())
        assert dyn.mass() is M and dyn.gravity() is g and dyn.coriolis_matrix_view() is C
        pin.computeAllTerms(dyn.model, ref, q, dq)
        assert np.array_equal(M, ref.M) and np.array_equal(dyn.nonlinear(), ref.nle)
        assert np.array_equal(C, pin.computeCoriolisMatrix(dyn.model, dyn.model.createData(), q, dq))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seq=st.lists(st.tuples(st.integers(0, 3), st.sampled_from(['terms', 'coriolis', 'minv', 'jacobian', 'bad'])),
                    min_size=1, max_size=25))
def test_any_sequence_of_repeated_states_reads_what_a_fresh_model_reads(seq):
    """A random sequence of updates over a pool of four states (repeats, returns to an
    earlier one, a refused non-finite state between them) and reads of any term: every
    read equals, bit for bit, what a model updated once with that state gives."""
    desc = load_robot('panda')
    rng = np.random.default_rng(RNG_SEED + 3)
    pool = [(rng.uniform(desc.q_lower, desc.q_upper), rng.normal(size=7)) for _ in range(4)]
    pool[3] = (pool[3][0], np.where(rng.random(7) < 0.5, 0.0, -0.0))     # signed zeros in q̇ ...
    pool[2] = (pool[3][0].copy(), -pool[3][1])                           # ... equal to these, not the same bits
    dyn, fid = Dynamics(desc), None
    held = None
    for i, read in seq:
        q, dq = pool[i]
        if read == 'bad':
            bad = q.copy()
            bad[i] = np.nan
            with pytest.raises(ValueError):
                dyn.update(bad, dq)
        else:
            dyn.update(q.copy(), dq.copy())
            held = i
        if held is None:
            continue
        ref = Dynamics(desc)
        ref.update(*pool[held])
        fid = ref.frame_id(desc.tool_frame)
        got = {'terms': lambda d: (d.mass(), d.nonlinear(), d.gravity(), d.frame_origin(fid)),
               'coriolis': lambda d: (d.coriolis_matrix(),),
               'minv': lambda d: (d.mass_inverse(),),
               'jacobian': lambda d: (d.frame_jacobian(desc.tool_frame), d.frame_jdot_qdot(desc.tool_frame))}
        for a, b in zip(got['terms' if read == 'bad' else read](dyn), got['terms' if read == 'bad' else read](ref)):
            assert np.array_equal(a, b)
        assert np.array_equal(dyn.q, pool[held][0]) and np.array_equal(dyn.dq, pool[held][1])
        assert np.array_equal(np.signbit(dyn.dq), np.signbit(pool[held][1]))
