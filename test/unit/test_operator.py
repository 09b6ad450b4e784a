"""The simulated operator (robot_impedance/sim/operator.py) and the co-manipulation metrics."""
from __future__ import annotations

import numpy as np
import pytest

from robot_impedance.experiments.comanip import oscillation_verdict, writing_metrics
from robot_impedance.sim.operator import Operator, OperatorConfig, PlanarPath, load_path, load_subjects
from robot_impedance.sim.scene import SceneConfig

P0 = np.array([-0.5, 0.0, 0.2])


def _drive(op, seconds, tool=None):
    """Step the operator; the tool follows the hand exactly (no resistance) unless
    ``tool`` pins it."""
    n = int(round(seconds / op.dt))
    for k in range(n):
        t = k * op.dt
        if tool is None:
            op.force(t, op.x_h.copy(), op.v_h.copy())
        else:
            op.force(t, tool, np.zeros(3))
    return n * op.dt


def test_five_valid_subjects_that_differ():
    subj = load_subjects()
    assert sorted(subj) == ['s1', 's2', 's3', 's4', 's5']
    assert len({(s.plan_time, s.arm_stiffness, s.seed) for s in subj.values()}) == 5


def test_lemniscate_length_and_path_projection():
    path = PlanarPath(load_path('lemniscate'), P0)
    # Bernoulli's lemniscate with half-width a has length 5.2441 a (a = 0.15 m)
    assert path.length == pytest.approx(5.24411510858 * 0.15, rel=1e-3)
    np.testing.assert_allclose(path.points[0], P0, atol=1e-12)
    np.testing.assert_allclose(path.points[-1], P0, atol=1e-6)        # closed curve
    s = path.project(path.at(0.3) + np.array([0.0, 0.0, 0.05]), 0.28)
    assert s == pytest.approx(0.3, abs=2e-3)


def test_unresisted_operator_finishes_the_plan_on_time():
    cfg = OperatorConfig(t_start=0.2, subject_overrides={'noise_std': 0.0})
    op = Operator(cfg, 0.001, P0)
    _drive(op, 0.2 + op.subj.plan_time + 0.01)
    assert op.plan_done
    np.testing.assert_allclose(op.x_i, op.path.points[-1], atol=1e-4)   # + its small visual correction


def test_operator_slows_down_when_the_tool_resists():
    cfg = OperatorConfig(t_start=0.0)
    op = Operator(cfg, 0.001, P0)
    T = _drive(op, 5.0, tool=P0.copy())          # the tool does not move
    assert np.linalg.norm(op.f_grip) > 2 * op.subj.comfort_force
    assert op.phi < 0.8 * T                      # the plan clock fell behind
    free = Operator(cfg, 0.001, P0)
    _drive(free, 5.0)
    assert free.phi == pytest.approx(5.0, abs=0.01)


def test_noise_is_seeded_per_subject():
    a, b = (Operator(OperatorConfig(subject='s2', t_start=0.0), 0.001, P0) for _ in range(2))
    c = Operator(OperatorConfig(subject='s3', t_start=0.0), 0.001, P0)
    for op in (a, b, c):
        _drive(op, 1.0)
    assert np.array_equal(a.x_h, b.x_h)
    assert not np.allclose(a.x_h, c.x_h)


def test_scene_refuses_bad_operator_settings():
    with pytest.raises(ValueError):
        SceneConfig.from_dict({'robot': 'lwr4', 'operator': {'task': 'dance'}})
    with pytest.raises(ValueError):
        SceneConfig.from_dict({'robot': 'lwr4', 'operator': {'speed': 3}})
    with pytest.raises(ValueError):
        SceneConfig.from_dict({'robot': 'lwr4', 'actuation_delay': -1})


def test_writing_metrics_of_a_perfect_and_a_cut_trace():
    path = PlanarPath(load_path('lemniscate'), P0)
    t = np.linspace(0.0, 10.0, len(path.points))
    m = writing_metrics(t, path.points, np.zeros((len(t), 3)), path, 0.0)
    assert m['completed'] and m['e_m'] < 1e-3 and m['H_s'] == pytest.approx(10.0, abs=0.2)
    half = len(t) // 2
    m2 = writing_metrics(t[:half], path.points[:half], np.ones((half, 3)), path, 0.0)
    assert not m2['completed'] and m2['H_s'] is None
    assert m2['force_mean_N'] == pytest.approx(np.sqrt(3))


def test_oscillation_detector_verdicts():
    t = np.arange(0.0, 3.5, 0.002)
    x0 = np.zeros(3)
    decaying = np.outer(0.01 * np.exp(-3 * np.clip(t - 1.3, 0, None)) * np.sin(2 * np.pi * 3 * t), [1, 0, 0])
    sustained = np.outer(0.005 * np.sin(2 * np.pi * 15 * t), [1, 0, 0])
    tau = np.zeros((len(t), 7))
    lim = np.full(7, 100.0)
    assert oscillation_verdict(t, decaying, tau, lim, 1.3, x0=x0)['stable']
    v = oscillation_verdict(t, sustained, tau, lim, 1.3, x0=x0)
    assert not v['stable'] and v['reason'] == 'sustained oscillation'
    sat = tau.copy()
    sat[t > 2.0, 3] = 100.0
    assert oscillation_verdict(t, decaying, sat, lim, 1.3, x0=x0)['reason'] == 'torque saturated'


def test_operator_alone_trades_speed_for_accuracy_fitts():
    """Item 3 of issue 16: the operator with signal-dependent motor noise and tremor
    (config/operators/subjects_motor.yaml) moving a free 0.2 kg tool, no robot: the
    faster the reach, the larger the endpoint scatter, and MT = a + b ID_e has a
    positive slope (seeded trials)."""
    from robot_impedance.sim.operator import fitts_study
    r = fitts_study('s1', plan_times=(0.3, 0.6, 1.1), trials=8)
    sd = [row['endpoint_sd_mm'] for row in r['rows']]
    assert sd[0] > 2 * sd[-1], sd                  # 0.3 s reaches scatter more than twice 1.1 s ones
    assert sd[0] > sd[1] > sd[2] * 0.95, sd
    assert r['fitts_b_s_per_bit'] > 0 and r['r'] > 0.8, r
    # without the motor noise the scatter does not depend on the speed that much
    base = fitts_study('s1', plan_times=(0.3, 1.1), trials=8, subjects='subjects')
    sd0 = [row['endpoint_sd_mm'] for row in base['rows']]
    assert sd0[0] < 1.5 * sd0[1], sd0


def test_motor_noise_off_draws_nothing_and_tremor_is_in_band():
    """Gains 0: the operator's numbers are those without the feature (no draw from
    its generator); tremor alone: a force whose spectrum peaks in 8-12 Hz with the
    configured standard deviation."""
    a = Operator(OperatorConfig(subject='s2', t_start=0.0), 0.001, P0)
    b = Operator(OperatorConfig(subject='s2', t_start=0.0, subject_overrides={'sdn_hz': 7.0}), 0.001, P0)
    for op in (a, b):
        _drive(op, 0.5)
    assert np.array_equal(a.x_h, b.x_h)
    op = Operator(OperatorConfig(subject='s2', t_start=0.0, subject_overrides={'tremor_std': 0.5, 'tremor_hz': 10.0}),
                  0.001, P0)
    f = []
    for k in range(20000):
        op.force(k * 0.001, op.x_h.copy(), op.v_h.copy())
        f.append(op.f_motor[0])
    f = np.asarray(f[2000:])
    assert np.std(f) == pytest.approx(0.5, rel=0.15)
    spec = np.abs(np.fft.rfft(f)) ** 2
    freq = np.fft.rfftfreq(len(f), 0.001)
    band = (freq >= 8) & (freq <= 12)
    assert 8 <= freq[np.argmax(spec)] <= 12
    assert spec[band].sum() > 0.4 * spec.sum()        # a 4 Hz band of 500 Hz holds 40 % of the power


def test_noise_drawn_in_blocks_is_the_pair_by_pair_sequence(monkeypatch):
    """The planning noise's normals drawn ahead in blocks give the operator, bit for bit,
    the run it has when they are drawn a pair per step (a block of 2), across block ends
    (1.2 s of 1 ms steps: ~9 blocks of 256); the path point and tangent of one lookup
    are those of at_tuple and tangent_tuple."""
    import robot_impedance.sim.operator as opmod
    runs = []
    for block in (opmod._NOISE_BLOCK, 2):
        monkeypatch.setattr(opmod, '_NOISE_BLOCK', block)
        op = Operator(OperatorConfig(subject='s2', t_start=0.0), 0.001, P0)
        rows = []
        for k in range(1200):
            f = op.force(k * op.dt, op.x_h.copy() + 1e-3 * np.sin(k * 1e-2), op.v_h.copy())
            rows.append(np.concatenate((f, op.x_h, op.noise, [op.phi, op.s_seen])))
        runs.append(np.array(rows))
    assert np.array_equal(runs[0], runs[1])
    assert np.abs(runs[0][:, 6:8]).max() > 0.0   # the noise was on
    path = PlanarPath(load_path('lemniscate'), P0)
    n = len(path.s)
    for s in np.concatenate((np.linspace(-0.1, path.length + 0.1, 997), [0.0, -0.0, path.length])).tolist():
        a, t = path.at_tangent_tuple(s)
        assert a == path.at_tuple(s) and t == path.tangent_tuple(s)
        c = min(max(s, 0.0), path.length)          # the segment lookup in builtins
        i, sc = path._segment(s)
        assert (i, sc) == (min(int(c / path.length * (n - 1)), n - 2), c) and str(sc) == str(c)
    with pytest.raises(ValueError):
        path._segment(float('nan'))


def test_min_jerk_clamps_as_min_max_do():
    """_min_jerk's clamp by comparisons gives the values of min(max(u, 0), 1) bit for bit
    (-0.0, the ends, ±inf) and NaN for NaN."""
    import math

    from robot_impedance.sim.operator import _min_jerk

    def plain(u):
        u = min(max(u, 0.0), 1.0)
        return u ** 3 * (10 - 15 * u + 6 * u * u), 30 * u * u * (1 - u) ** 2
    for u in np.linspace(-0.5, 1.5, 2001).tolist() + [-0.0, 0.0, 1.0, math.inf, -math.inf]:
        assert str(_min_jerk(u)) == str(plain(u))
    assert all(math.isnan(x) for x in _min_jerk(math.nan))
