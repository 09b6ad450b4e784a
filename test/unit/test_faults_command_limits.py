"""robot_impedance.control.command_limits: saturation, torque-rate limit, start-up ramp from
the hold torque, never dt <= 0 (pure, no ROS)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from robot_impedance.control.command_limits import CommandLimiter, LimitParams, hold_torque
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.model.robots import load_robot

TAU_MAX = np.array([87, 87, 87, 87, 12, 12, 12.0])
MS = 1_000_000


def lim(**kw):
    kw.setdefault('ramp_time', 0.0)
    return CommandLimiter(LimitParams(tau_max=TAU_MAX, **kw))


def test_step_to_beyond_the_limit_is_slew_limited_then_saturated():
    L = lim(rate_max=1000.0)
    assert np.array_equal(L.apply(0, np.zeros(7), np.zeros(7)), np.zeros(7))
    target = np.full(7, 500.0)
    out = [L.apply(k * MS, target, np.zeros(7)) for k in range(1, 200)]
    steps = np.diff(np.vstack([np.zeros(7)] + out), axis=0)
    assert np.abs(steps).max() <= 1.0 + 1e-12          # 1000 Nm/s · 1 ms
    np.testing.assert_allclose(out[0], np.ones(7))
    np.testing.assert_allclose(out[-1], TAU_MAX)         # saturated, never beyond
    assert all(np.all(np.abs(o) <= TAU_MAX) for o in out)
    assert L.rate_limited > 0 and L.saturated > 0


@pytest.mark.parametrize('t_next', [5 * MS, 0, -3 * MS, 10**12])
def test_non_positive_or_absurd_stamp_steps_use_the_nominal_period(t_next):
    L = lim(rate_max=1000.0, nominal_dt=0.001, max_dt=0.1)
    L.apply(5 * MS, np.zeros(7), np.zeros(7))
    out = L.apply(t_next, np.full(7, 50.0), np.zeros(7))
    if t_next == 10**12:   # a gap: the ramp restarts (ramp_time 0 here) with no predecessor
        np.testing.assert_allclose(out, np.minimum(50.0, TAU_MAX))
    else:
        np.testing.assert_allclose(out, np.ones(7))     # nominal 1 ms, never dt <= 0
        assert L.bad_dt == 1
    assert np.all(np.isfinite(out))


def test_ramp_blends_from_the_hold_torque_to_the_law():
    L = lim(ramp_time=0.1, rate_max=1e6)
    hold, law = np.full(7, 2.0), np.full(7, 6.0)
    assert np.array_equal(L.apply(0, law, hold), hold)             # first command: the hold torque
    np.testing.assert_allclose(L.apply(50 * MS, law, hold), 4.0)   # half way
    np.testing.assert_allclose(L.apply(100 * MS, law, hold), law)
    calls = []
    np.testing.assert_allclose(L.apply(101 * MS, law, lambda: calls.append(1) or hold), law)
    assert calls == [] and not L.ramping    # after the ramp the hold torque is not even computed


def test_non_finite_law_output_becomes_the_hold_torque():
    L = lim(rate_max=1e6)
    hold = np.full(7, 3.0)
    L.apply(0, np.zeros(7), hold)
    bad = np.zeros(7)
    bad[3] = math.nan
    np.testing.assert_allclose(L.apply(MS, bad, hold), hold)
    bad[3] = math.inf
    np.testing.assert_allclose(L.apply(2 * MS, bad, hold), hold)
    assert L.nonfinite == 2


def test_parameters_per_robot_and_refusals():
    for robot in ('panda', 'lwr4'):
        desc = load_robot(robot)
        p = LimitParams.from_params(desc.tau_max, {'torque_limits': [0.0] * 7})
        np.testing.assert_array_equal(p.tau_max, desc.tau_max)
        p = LimitParams.from_params(desc.tau_max, {'torque_limits': [5.0] + [1e3] * 6})
        assert p.tau_max[0] == 5.0 and np.array_equal(p.tau_max[1:], desc.tau_max[1:])
        assert LimitParams.from_params(desc.tau_max, {}).rate_max == 1000.0
    for bad in (dict(rate_max=0.0), dict(nominal_dt=-1.0), dict(max_dt=math.nan), dict(ramp_time=-1.0),
                dict(tau_max=np.zeros(7))):
        with pytest.raises(ValueError):
            LimitParams(**{'tau_max': TAU_MAX, **bad})


def test_hold_torque_is_damped_gravity_compensation():
    desc = load_robot('panda')
    dyn = Dynamics(desc)
    q, dq = np.array(desc.q_home, float), np.full(7, 0.3)
    dyn.update(q, dq)
    np.testing.assert_allclose(hold_torque(dyn, 20.0, 0.001), dyn.gravity() - 20.0 * dyn.mass() @ dq)
    np.testing.assert_allclose(hold_torque(dyn, 1e4, 0.001), dyn.gravity() - 500.0 * dyn.mass() @ dq)
    L = CommandLimiter(LimitParams(tau_max=desc.tau_max, ramp_time=0.5))
    np.testing.assert_allclose(L(0, np.zeros(7), dyn), dyn.gravity() - 20.0 * dyn.mass() @ dq)


def test_random_drops_keep_the_rate_bounded():
    rng = np.random.default_rng(1)
    L = lim(rate_max=1000.0)
    t_prev, prev = None, None
    for k in range(2000):
        if rng.random() < 0.1:
            continue
        t = k * MS
        out = L.apply(t, rng.normal(0, 40, 7), np.zeros(7))
        if prev is not None:
            assert np.abs(out - prev).max() <= 1000.0 * (t - t_prev) * 1e-9 + 1e-9
        t_prev, prev = t, out
