"""robot_impedance.sim.head_trajectory: interpolation, hold, loop, validation, files.
Pure: no ROS."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st

from robot_impedance.sim.head_trajectory import (HeadTrajectory, TrajectoryError, from_dict, load_csv, load_yaml,
                                                 resolve_csv)
from robot_impedance.model.resources import config_dir

pytestmark = pytest.mark.timeout(60)

T = [0.0, 1.0, 3.0]
P3 = [[0.0, 0.0, 0.0], [1.0, 2.0, 0.0], [1.0, 2.0, -4.0]]


def _numeric_velocity(tr, t, h=1e-6):
    return (tr.position(t + h) - tr.position(t - h)) / (2 * h)


def test_linear_values_at_and_between_waypoints_and_velocity():
    tr = HeadTrajectory(T, P3)
    for t, p in zip(T, P3):
        np.testing.assert_array_equal(tr.position(t), p)
    np.testing.assert_allclose(tr.position(0.25), [0.25, 0.5, 0.0], atol=1e-15)
    np.testing.assert_allclose(tr.position(2.0), [1.0, 2.0, -2.0], atol=1e-15)
    np.testing.assert_allclose(tr.velocity(0.5), [1.0, 2.0, 0.0])
    np.testing.assert_allclose(tr.velocity(2.5), [0.0, 0.0, -2.0])
    # At an inner waypoint: the velocity of the segment that starts there.
    np.testing.assert_allclose(tr.velocity(1.0), [0.0, 0.0, -2.0])
    for t in (0.3, 1.7, 2.9):
        np.testing.assert_allclose(tr.velocity(t), _numeric_velocity(tr, t), atol=1e-6)


def test_smooth_is_minimum_jerk_with_zero_velocity_at_waypoints():
    tr = HeadTrajectory(T, P3, interpolation='smooth')
    for t, p in zip(T, P3):
        np.testing.assert_allclose(tr.position(t), p, atol=1e-15)
        np.testing.assert_allclose(tr.velocity(t), 0.0, atol=1e-15)
    # Midpoint of a rest-to-rest segment: half way, at 15/8 of the mean speed.
    np.testing.assert_allclose(tr.position(0.5), [0.5, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(tr.velocity(0.5), 15 / 8 * np.array([1.0, 2.0, 0.0]), atol=1e-12)
    # s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ at τ = 0.25 on the second segment (T = 2 s).
    tau = 0.25
    s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    np.testing.assert_allclose(tr.position(1.5), [1.0, 2.0, -4.0 * s], atol=1e-15)
    rng = np.random.default_rng(0)
    for t in rng.uniform(0.01, 2.99, 20):
        np.testing.assert_allclose(tr.velocity(t), _numeric_velocity(tr, t), atol=1e-6)
    # Zero acceleration at the waypoints as well (the numeric derivative of v).
    h = 1e-5
    np.testing.assert_allclose((tr.velocity(1.0 + h) - tr.velocity(1.0 - h)) / (2 * h), 0.0, atol=1e-3)


def test_holds_first_before_start_and_last_after_end():
    tr = HeadTrajectory([2.0, 4.0], [[1.0, 1.0, 1.0], [3.0, 1.0, 1.0]], interpolation='smooth')
    for t in (-100.0, 0.0, 1.999):
        np.testing.assert_array_equal(tr.position(t), [1.0, 1.0, 1.0])
        np.testing.assert_array_equal(tr.velocity(t), 0.0)
    for t in (4.0, 4.5, 1e6):
        np.testing.assert_array_equal(tr.position(t), [3.0, 1.0, 1.0])
        np.testing.assert_array_equal(tr.velocity(t), 0.0)


def test_vectorised_evaluation_matches_scalar():
    tr = HeadTrajectory(T, P3, interpolation='smooth')
    ts = np.linspace(-1.0, 4.0, 37)
    np.testing.assert_array_equal(tr.position(ts), np.array([tr.position(t) for t in ts]))
    np.testing.assert_array_equal(tr.velocity(ts), np.array([tr.velocity(t) for t in ts]))
    assert tr.position(ts).shape == (37, 3) and tr.orientation(ts).shape == (37, 4)


@settings(max_examples=200, derandomize=True, deadline=None)
@given(st.integers(2, 6), st.integers(0, 2 ** 31 - 1), st.sampled_from(['linear', 'smooth']), st.booleans(),
       st.lists(st.floats(-20.0, 40.0, allow_nan=False), min_size=1, max_size=12))
def test_one_time_python_float_path_is_the_array_path_bit_for_bit(n, seed, interpolation, loop, extra):
    """A Python float t takes the scalar path (HeadTrajectory._at: Python floats, what a
    control loop calls once a tick): its position and velocity are the array path's,
    bit for bit, at random times, at the waypoints, just around them and at ±0."""
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.01, 2.0, n)) - rng.uniform(0.0, 2.0)
    pos = rng.normal(size=(n, 3))
    if loop:
        pos[-1] = pos[0]
    tr = HeadTrajectory(times, pos, interpolation=interpolation, loop=loop)
    ts = extra + times.tolist() + [math.nextafter(x, -math.inf) for x in times.tolist()] + [-0.0, 0.0]
    for t in ts:
        for f in (tr.position, tr.velocity):
            a, b = f(float(t)), f(np.array([t]))[0]
            assert a.shape == (3,) and a.dtype == np.float64
            assert a.tobytes() == b.tobytes(), (f.__name__, t, a, b)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match='finite'):
            tr.position(bad)
        with pytest.raises(ValueError, match='finite'):
            tr.velocity(bad)


def test_single_waypoint_is_a_constant():
    tr = HeadTrajectory([5.0], [[0.1, 0.2, 0.3]], loop=True)
    for t in (-1.0, 5.0, 50.0):
        np.testing.assert_array_equal(tr.position(t), [0.1, 0.2, 0.3])
        np.testing.assert_array_equal(tr.velocity(t), 0.0)
    assert tr.max_speed() == 0.0 and tr.duration == 0.0


def test_loop_repeats_with_the_period_and_must_be_closed():
    pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]]
    tr = HeadTrajectory([1.0, 2.0, 3.0, 5.0], pts, loop=True)
    assert tr.duration == 4.0
    for t in (1.3, 2.5, 4.2):
        for k in (1, 2, 7):
            np.testing.assert_allclose(tr.position(t + 4.0 * k), tr.position(t), atol=1e-12)
            np.testing.assert_allclose(tr.velocity(t + 4.0 * k), tr.velocity(t), atol=1e-12)
    np.testing.assert_allclose(tr.position(5.0), pts[0], atol=1e-15)   # the end is the start again
    np.testing.assert_allclose(tr.velocity(5.0), [1.0, 0.0, 0.0])       # moving on into period 2
    np.testing.assert_array_equal(tr.position(0.0), pts[0])             # before the start: held
    np.testing.assert_array_equal(tr.velocity(0.0), 0.0)
    # Not looping: the same waypoints hold the last one.
    np.testing.assert_array_equal(tr.with_loop(False).position(6.3), pts[-1])
    with pytest.raises(TrajectoryError, match='closing waypoint'):
        HeadTrajectory([0.0, 1.0], [[0, 0, 0], [1, 0, 0]], loop=True)
    with pytest.raises(TrajectoryError, match='closing waypoint'):
        HeadTrajectory([0.0, 1.0], [[0, 0, 0], [1, 0, 0]]).with_loop(True)
    with pytest.raises(TrajectoryError, match='orientation'):
        HeadTrajectory([0.0, 1.0, 2.0], [[0, 0, 0], [1, 0, 0], [0, 0, 0]],
                       [[0, 0, 0, 1], [0, 0, 1, 0], [0, 0, 1, 0]], loop=True)


def test_orientation_slerp_and_identity_default():
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)   # 90° yaw
    tr = HeadTrajectory([0.0, 2.0], [[0, 0, 0], [1, 0, 0]], [[0, 0, 0, 1], [0, 0, s, c]])
    np.testing.assert_allclose(tr.orientation(1.0), [0, 0, math.sin(math.pi / 8), math.cos(math.pi / 8)],
                               atol=1e-15)
    np.testing.assert_allclose(tr.orientation(0.5), [0, 0, math.sin(math.pi / 16), math.cos(math.pi / 16)],
                               atol=1e-15)
    p, q = tr.pose(2.0)
    np.testing.assert_allclose(p, [1, 0, 0])
    np.testing.assert_allclose(q, [0, 0, s, c], atol=1e-15)
    # The shorter arc: −q is the same rotation, so the path does not turn the long way.
    tr2 = HeadTrajectory([0.0, 2.0], [[0, 0, 0], [1, 0, 0]], [[0, 0, 0, 1], [0, 0, -s, -c]])
    np.testing.assert_allclose(tr2.orientation(1.0), tr.orientation(1.0), atol=1e-15)
    # Quaternions are normalised.
    tr3 = HeadTrajectory([0.0], [[0, 0, 0]], [[0, 0, 0, 2.0]])
    np.testing.assert_array_equal(tr3.orientation(3.0), [0, 0, 0, 1])
    np.testing.assert_array_equal(HeadTrajectory(T, P3).orientation(1.5), [0, 0, 0, 1])


def test_max_speed_is_the_exact_peak():
    lin = HeadTrajectory(T, P3)
    assert lin.max_speed() == pytest.approx(math.sqrt(5.0))   # segment 1: √5 m in 1 s; segment 2: 4 m in 2 s
    smooth = HeadTrajectory(T, P3, interpolation='smooth')
    assert smooth.max_speed() == pytest.approx(15 / 8 * math.sqrt(5.0))
    ts = np.linspace(0.0, 3.0, 30001)
    assert np.linalg.norm(smooth.velocity(ts), axis=1).max() == pytest.approx(smooth.max_speed(), rel=1e-8)
    assert np.linalg.norm(lin.velocity(ts), axis=1).max() == pytest.approx(lin.max_speed(), rel=1e-12)


@pytest.mark.parametrize('times, positions, match', [
    ([], np.zeros((0, 3)), 'at least one waypoint'),
    ([0.0, 1.0, 1.0], np.zeros((3, 3)), 'strictly increasing'),
    ([0.0, 2.0, 1.0], np.zeros((3, 3)), 'strictly increasing'),
    ([0.0, math.nan], np.zeros((2, 3)), 'finite'),
    ([0.0, math.inf], np.zeros((2, 3)), 'finite'),
    ([0.0, 1.0], [[0, 0, 0], [0, math.nan, 0]], 'non-finite position'),
    ([0.0, 1.0], [[0, 0], [0, 0]], 'xyz'),
])
def test_bad_waypoints_are_refused(times, positions, match):
    with pytest.raises(TrajectoryError, match=match):
        HeadTrajectory(times, positions)


def test_bad_options_and_times_are_refused():
    with pytest.raises(TrajectoryError, match='interpolation'):
        HeadTrajectory(T, P3, interpolation='cubic')
    with pytest.raises(TrajectoryError, match='quaternion'):
        HeadTrajectory([0.0], [[0, 0, 0]], [[0, 0, 0, 0]])
    with pytest.raises(TrajectoryError, match='frame'):
        HeadTrajectory([0.0], [[0, 0, 0]], frame='')
    with pytest.raises(ValueError, match='finite'):
        HeadTrajectory(T, P3).position(math.nan)


GOOD = {'frame': 'world', 'interpolation': 'smooth', 'loop': False,
        'waypoints': [{'t': 0.0, 'position': [0, 0, 0]}, {'t': 1.5, 'position': [1, 2, 3]}]}


def test_yaml_file_and_name(tmp_path):
    path = tmp_path / 'h.yaml'
    path.write_text(yaml.safe_dump(GOOD))
    tr = load_yaml(path)
    assert tr.interpolation == 'smooth' and not tr.loop and tr.frame == 'world'
    np.testing.assert_array_equal(tr.times, [0.0, 1.5])
    np.testing.assert_allclose(tr.position(0.75), [0.5, 1.0, 1.5])
    # Names resolve in config/heads, and every shipped file loads.
    names = sorted(p.stem for p in (config_dir() / 'heads').glob('*.yaml'))
    assert 'seed2_approach' in names
    for name in names:
        t = load_yaml(name)
        assert t.max_speed() < 2.0, name   # the shipped scripts are plausible heads
    # The YAML form reads back to the same trajectory.
    back = from_dict(yaml.safe_load(yaml.safe_dump(load_yaml('seed2_sway').to_dict())))
    ref = load_yaml('seed2_sway')
    ts = np.linspace(-1, 20, 211)
    np.testing.assert_array_equal(back.position(ts), ref.position(ts))
    np.testing.assert_allclose(back.orientation(ts), ref.orientation(ts), atol=1e-15)
    assert back.loop


@pytest.mark.parametrize('change, match', [
    ({'speed': 1.0}, r"unknown keys \['speed'\]"),
    ({'interpolation': 'spline'}, 'interpolation'),
    ({'loop': 'yes'}, 'loop must be true or false'),
    ({'waypoints': []}, 'non-empty list'),
    ({'waypoints': [{'t': 0.0, 'pos': [0, 0, 0]}]}, r"unknown keys \['pos'\]"),
    ({'waypoints': [{'t': 0.0}]}, "no 'position'"),
    ({'waypoints': [{'t': 'zero', 'position': [0, 0, 0]}]}, 't must be a number'),
    ({'waypoints': [{'t': 0.0, 'position': [0, 0]}]}, 'list of 3 numbers'),
    ({'waypoints': [{'t': 0.0, 'position': [0, 0, 0], 'orientation': [0, 0, 0, 1]},
                    {'t': 1.0, 'position': [0, 0, 0]}]}, 'every waypoint or at none'),
    ({'waypoints': [{'t': 1.0, 'position': [0, 0, 0]}, {'t': 0.5, 'position': [0, 0, 0]}]},
     'strictly increasing'),
    ({'waypoints': [{'t': 0.0, 'position': [0, 0, 0]}, {'t': 1.0, 'position': [1, 0, 0]}], 'loop': True},
     'closing waypoint'),
])
def test_bad_yaml_is_refused_with_a_clear_error(tmp_path, change, match):
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump({**GOOD, **change}))
    with pytest.raises(TrajectoryError, match=match) as e:
        load_yaml(path)
    assert str(path) in str(e.value)


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(FileNotFoundError, match='seed2_approach'):
        load_yaml('no_such_head')


def test_csv_round_trip(tmp_path):
    rng = np.random.default_rng(7)
    times = np.cumsum(rng.uniform(0.01, 1.0, 12))
    pos = rng.normal(0.0, 1.0, (12, 3))
    quat = rng.normal(0.0, 1.0, (12, 4))
    for q in (None, quat):
        tr = HeadTrajectory(times, pos, q)
        back = load_csv(tr.to_csv(tmp_path / 'h.csv'))
        np.testing.assert_array_equal(back.times, tr.times)
        np.testing.assert_array_equal(back.positions, tr.positions)
        if q is None:
            assert back.orientations is None
        else:
            np.testing.assert_allclose(back.orientations, tr.orientations, atol=1e-15)
        ts = np.linspace(times[0] - 1, times[-1] + 1, 500)
        np.testing.assert_allclose(back.position(ts), tr.position(ts), atol=1e-15)


def test_csv_columns_comments_and_errors(tmp_path):
    path = tmp_path / 'h.csv'
    path.write_text('# a comment\n\nz, t, y, x\n3, 0, 2, 1\n6, 2, 5, 4\n')
    tr = load_csv(path, interpolation='smooth', frame='map')
    np.testing.assert_array_equal(tr.positions, [[1, 2, 3], [4, 5, 6]])
    assert tr.frame == 'map' and tr.interpolation == 'smooth'
    for text, match in (('t,x,y\n0,1,2\n', 'header'), ('t,x,y,z,w\n0,1,2,3,4\n', 'header'),
                        ('t,x,y,z\n0,1,2\n', '3 values'), ('t,x,y,z\n0,1,a,3\n', 'not a number'),
                        ('t,x,y,z\n1,0,0,0\n0,0,0,0\n', 'strictly increasing'), ('# only\n', 'empty'),
                        ('t,x,y,z\n', 'at least one'), ('t,x,y,z\n0,nan,0,0\n', 'non-finite')):
        path.write_text(text)
        with pytest.raises(TrajectoryError, match=match):
            load_csv(path)
    # The shipped example resolves by name.
    walk = load_csv(resolve_csv('walk_by'))
    assert walk.max_speed() == pytest.approx(0.5)
    with pytest.raises(FileNotFoundError, match='walk_by.csv'):
        resolve_csv('nope')
