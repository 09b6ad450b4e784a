"""The compiled kernels of the simulation bridge and the command path
(robot_impedance/kernels/sim.py) and the code paths built on them, each against the
numpy/Python formula it replaces, written out here. The comparisons are exact
(bit for bit): the kernels do the same element-wise operations in the same order.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from robot_impedance.control.command_limits import CommandLimiter, LimitParams
from robot_impedance.kernels.sim import ball_near, clamp_count, limit_command, path_project, NONFINITE
from robot_impedance.io.msgconv import BadMessage, JointIndex, fill_joint_state, make_joint_state
from robot_impedance.sim.operator import Operator, OperatorConfig, PlanarPath, load_path
from robot_impedance.sim.scene import load_scene
from robot_impedance.sim.simulator import CommandError, Simulator, sanitize_command

from numeric import assert_close, assert_ulp

RNG_SEED = 20261214


# ------------------------------------------------------------------ references

def _sanitize_ref(tau, tau_max):
    tau = np.asarray(tau, dtype=float)
    if not np.all(np.isfinite(tau)):
        raise CommandError('non-finite')
    clamped = np.clip(tau, -tau_max, tau_max)
    return clamped, int(np.count_nonzero(clamped != tau))


class _LimiterRef:
    """CommandLimiter.apply as it was in numpy (the reference of limit_command)."""

    def __init__(self, p: LimitParams):
        self.p = p
        self.saturated = self.rate_limited = self.nonfinite = self.ramps = self.bad_dt = 0
        self._t0 = self._t_prev = self._prev = None

    def apply(self, t_ns, tau_law, hold):
        p = self.p
        dt = None
        if self._t_prev is not None:
            dt = (t_ns - self._t_prev) * 1e-9
            if dt > p.max_dt:
                self._t0 = self._t_prev = self._prev = None
                dt = None
        if self._t0 is None:
            self._t0 = t_ns
            self.ramps += 1
        tau = np.asarray(tau_law, dtype=float)
        hold_v = None
        if not np.all(np.isfinite(tau)):
            self.nonfinite += 1
            hold_v = tau = np.asarray(hold, dtype=float)
        a = 1.0 if p.ramp_time <= 0.0 else min(1.0, max(0.0, (t_ns - self._t0) * 1e-9 / p.ramp_time))
        if a < 1.0:
            hold_v = np.asarray(hold, dtype=float) if hold_v is None else hold_v
            tau = (1.0 - a) * hold_v + a * tau
        if self._prev is not None:
            if dt is None or not (dt > 0.0):
                self.bad_dt += 1
                dt = p.nominal_dt
            lo, hi = self._prev - p.rate_max * dt, self._prev + p.rate_max * dt
            if np.any(tau < lo) or np.any(tau > hi):
                self.rate_limited += 1
                tau = np.clip(tau, lo, hi)
        if np.any(np.abs(tau) > p.tau_max):
            self.saturated += 1
            tau = np.clip(tau, -p.tau_max, p.tau_max)
        else:
            tau = np.array(tau, dtype=float)
        self._prev = tau
        self._t_prev = t_ns if self._t_prev is None or t_ns > self._t_prev else self._t_prev
        return tau.copy()


def _project_ref(path, p, s_near, window=0.05):
    lo = np.searchsorted(path.s, s_near - window)
    hi = np.searchsorted(path.s, s_near + window) + 1
    d = path.points[lo:hi, :2] - p[:2]
    return float(path.s[lo + int(np.argmin(np.einsum('ij,ij->i', d, d)))])


class _OperatorRef:
    """The simulated operator's step as it was, on numpy arrays."""

    def __init__(self, cfg, dt, p0):
        self.cfg, self.dt = cfg, dt
        self.subj = cfg.resolve_subject()
        self.x0 = np.array(p0, dtype=float)
        self.path = PlanarPath(load_path(cfg.path), self.x0) if cfg.task == 'path' else None
        self.x_h, self.v_h = self.x0.copy(), np.zeros(3)
        self.phi = self.s_seen = 0.0
        self.noise = np.zeros(2)
        self.rng = np.random.default_rng(self.subj.seed)
        nd = max(int(round(self.subj.reaction_delay / dt)), 0) + 1
        self.buf_p, self.buf_f, self.k = np.tile(self.x0, (nd, 1)), np.zeros(nd), 0

    def _intention(self, t, p_seen, f_seen):
        c, s = self.cfg, self.subj
        if t < c.t_start:
            return self.x0, np.zeros(3)
        if self.path is None:
            tt = t - c.t_start
            if tt >= c.shake_time:
                return self.x0, np.zeros(3)
            w = 2 * np.pi * c.shake_frequency
            ax = np.asarray(c.shake_axis)
            return self.x0 + c.shake_amplitude * np.sin(w * tt) * ax, c.shake_amplitude * w * np.cos(w * tt) * ax
        rho = min(1.0, s.comfort_force / f_seen) if f_seen > 0 else 1.0
        self.phi = min(self.phi + rho * self.dt, s.plan_time)
        u = min(max(self.phi / s.plan_time, 0.0), 1.0)
        sm, dsm = u ** 3 * (10 - 15 * u + 6 * u * u), 30 * u * u * (1 - u) ** 2
        L = self.path.length
        pts, ss = self.path.points, self.path.s

        def seg(x):
            x = min(max(x, 0.0), L)
            return min(int(x / L * (len(ss) - 1)), len(ss) - 2), x

        def at(x):
            i, x = seg(x)
            return pts[i] + (x - ss[i]) / (ss[i + 1] - ss[i]) * (pts[i + 1] - pts[i])

        i, _ = seg(L * sm)
        d = pts[i + 1] - pts[i]
        vel = d / max(np.linalg.norm(d), 1e-12) * L * dsm / s.plan_time * rho
        target = at(L * sm)
        self.s_seen = _project_ref(self.path, p_seen, self.s_seen)
        corr = at(self.s_seen) - p_seen
        corr[2] = 0.0
        a = np.exp(-2 * np.pi * s.noise_hz * self.dt)
        self.noise = a * self.noise + s.noise_std * np.sqrt(1 - a * a) * self.rng.standard_normal(2)
        x_i = target + s.correction * corr
        x_i[:2] += self.noise
        x_i[2] = self.path.origin[2]
        return x_i, vel

    def force(self, t, p, v):
        s = self.subj
        j = self.k % len(self.buf_p)
        x_i, v_i = self._intention(t, self.buf_p[j].copy(), float(self.buf_f[j]))
        f_arm = s.arm_stiffness * (x_i - self.x_h) + s.arm_damping * (v_i - self.v_h)
        f_grip = s.grip_stiffness * (self.x_h - p) + s.grip_damping * (self.v_h - v)
        self.v_h = self.v_h + self.dt * (f_arm - f_grip) / s.hand_mass
        self.x_h = self.x_h + self.dt * self.v_h
        self.buf_p[j] = p
        self.buf_f[j] = np.linalg.norm(f_grip)
        self.k += 1
        self.x_i = x_i
        return f_grip


# ------------------------------------------------------------------ kernels

def test_ball_broad_phase_is_the_numpy_test():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(200):
        xpos = rng.uniform(-1, 1, (15, 3))
        ids = rng.choice(15, 9, replace=False).astype(np.int64)
        rbound = rng.uniform(0.0, 0.5, 9)
        c, radius = rng.uniform(-1, 1, 3), float(rng.uniform(0.01, 0.5))
        # three geoms on the boundary (to rounding), where a changed test would differ
        D = xpos[ids[:3]] - c
        rbound[:3] = np.sqrt((D * D).sum(axis=1)) - radius + np.array([0.0, 1e-15, -1e-15])
        out = np.zeros(9, dtype=np.int64)
        m = ball_near(xpos, ids, c, radius, rbound, out)
        D = xpos[ids] - c
        ref = np.flatnonzero(np.sqrt((D * D).sum(axis=1)) <= radius + rbound)
        assert np.array_equal(out[:m], ref)
    assert ball_near(xpos, ids, np.full(3, 50.0), 0.1, rbound, out) == 0


def test_sanitize_command_is_the_numpy_clip_and_count():
    rng = np.random.default_rng(RNG_SEED)
    tau_max = np.array([87.0, 87, 87, 87, 12, 12, 12])
    for _ in range(300):
        tau = rng.normal(0, 60, 7)
        got, n = sanitize_command(tau, tau_max)
        ref, n_ref = _sanitize_ref(tau, tau_max)
        assert np.array_equal(got, ref) and n == n_ref
    assert n_ref > 0
    # read-only inputs (e.g. Dynamics results) and lists go the same way
    ro, ro_max = tau.copy(), tau_max.copy()
    ro.setflags(write=False)
    ro_max.setflags(write=False)
    assert np.array_equal(sanitize_command(ro, ro_max)[0], ref)
    assert np.array_equal(sanitize_command(list(tau), tau_max)[0], ref)
    for bad in (np.nan, np.inf, -np.inf):
        tau[3] = bad
        with pytest.raises(CommandError, match='non-finite'):
            sanitize_command(tau, tau_max)
        assert clamp_count(tau, tau_max, np.zeros(7)) == -1
    with pytest.raises(CommandError, match='shape'):
        sanitize_command(np.zeros(6), tau_max)


def test_limit_command_refuses_nonfinite_and_clips_nan_as_numpy():
    out = np.zeros(3)
    tau = np.array([1.0, np.nan, 0.0])
    assert limit_command(tau, tau, 1.0, tau, False, 0.0, np.ones(3), out) == NONFINITE
    assert np.array_equal(out, np.zeros(3))
    # a NaN bound passes through the clip as through np.clip
    prev = np.array([np.nan, 0.0, 0.0])
    x = np.array([0.5, 5.0, -5.0])
    limit_command(x, x, 1.0, prev, True, 1.0, np.full(3, 10.0), out)
    assert np.array_equal(out, np.clip(x, prev - 1.0, prev + 1.0), equal_nan=True)


@pytest.mark.parametrize('ramp_time', [0.0, 0.05])
def test_command_limiter_matches_the_numpy_reference(ramp_time):
    rng = np.random.default_rng(RNG_SEED)
    p = LimitParams(tau_max=np.array([10.0, 10, 10, 10, 5, 5, 5]), rate_max=1000.0, ramp_time=ramp_time)
    lim, ref = CommandLimiter(p), _LimiterRef(p)
    t = 0
    for k in range(600):
        # regular periods, repeated and backward stamps, gaps (a new ramp)
        t += {0: 0, 1: -3, 2: 200_000_000}.get(k % 11, 1_000_000)
        tau = rng.normal(0, 8, 7)
        if k % 13 == 0:
            tau[k % 7] = (np.nan, np.inf, -np.inf)[k % 3]
        hold = rng.normal(0, 3, 7)
        if k % 2:
            hold.setflags(write=False)           # as Dynamics gives it
        got = lim.apply(t, tau, (lambda h=hold: h) if k % 3 else hold)
        want = ref.apply(t, tau, hold)
        assert np.array_equal(got, want), k
        assert (lim.saturated, lim.rate_limited, lim.nonfinite, lim.ramps, lim.bad_dt) == \
            (ref.saturated, ref.rate_limited, ref.nonfinite, ref.ramps, ref.bad_dt), k
    assert min(ref.saturated, ref.rate_limited, ref.nonfinite, ref.ramps - 1, ref.bad_dt) > 0
    got[:] = 1e9                                 # the caller's copy: the limiter's state is its own
    assert np.array_equal(lim.apply(t + 1_000_000, tau, hold), ref.apply(t + 1_000_000, tau, hold))


def test_command_limiter_steady_ticks_and_new_params_match_the_reference():
    """Long runs of regular ticks after the ramp (the limiter's short path), then new
    params mid-run (a longer ramp_time takes the blend back below 1, a lower rate
    limit acts at once), stamps that stall or jump back, and NaN commands in the
    steady state: the numpy reference throughout."""
    from dataclasses import replace
    rng = np.random.default_rng(RNG_SEED + 1)
    p = LimitParams(tau_max=np.full(7, 10.0), rate_max=1000.0, ramp_time=0.02)
    lim, ref = CommandLimiter(p), _LimiterRef(p)
    t = 0
    for k in range(400):
        if k == 150:
            p = replace(p, ramp_time=0.3)          # elapsed 0.15 s < 0.3 s: ramping again
        elif k == 250:
            p = replace(p, ramp_time=0.0, rate_max=200.0)
        if k in (150, 250):
            lim.configure(p)
            ref.p = p
        t += 0 if k % 37 == 5 else (-2_000_000 if k % 53 == 7 else 1_000_000)
        tau = rng.normal(0, 6, 7)
        if k % 41 == 3:
            tau[k % 7] = np.nan
        hold = rng.normal(0, 3, 7)
        assert np.array_equal(lim.apply(t, tau, lambda h=hold: h), ref.apply(t, tau, hold)), k
        assert (lim.saturated, lim.rate_limited, lim.nonfinite, lim.ramps, lim.bad_dt) == \
            (ref.saturated, ref.rate_limited, ref.nonfinite, ref.ramps, ref.bad_dt), k
    assert min(ref.rate_limited, ref.nonfinite, ref.bad_dt) > 0 and ref.ramps == 1


def test_command_limiter_refuses_a_wrong_size():
    lim = CommandLimiter(LimitParams(tau_max=np.full(7, 10.0)))
    with pytest.raises(ValueError):
        lim.apply(0, np.zeros(6), np.zeros(7))


def test_path_projection_is_the_numpy_search():
    path = PlanarPath(load_path('lemniscate'), np.array([0.3, -0.1, 0.4]))
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(500):
        s_near = float(rng.uniform(0, path.length))
        p = path.at(s_near) + np.append(rng.normal(0, 0.02, 2), 0.0)
        window = float(rng.choice([0.05, 0.002, 1.0]))
        assert path.project(p, s_near, window) == _project_ref(path, p, s_near, window)
    # a NaN distance wins (np.argmin's first NaN), at either end of the path
    for s_near in (0.0, path.length):
        p = np.array([np.nan, 0.0, 0.0])
        assert path_project(path.s, path._uv, s_near, 0.05, np.nan, 0.0) == _project_ref(path, p, s_near)


@pytest.mark.parametrize('task', ['path', 'shake'])
def test_operator_matches_the_numpy_reference(task):
    cfg = OperatorConfig(task=task, subject='s2', t_start=0.05, shake_time=0.4)
    dt, p0 = 0.001, np.array([0.4, 0.1, 0.3])
    op, ref = Operator(cfg, dt, p0), _OperatorRef(cfg, dt, p0)
    rng = np.random.default_rng(RNG_SEED)
    p, v = p0.copy(), np.zeros(3)
    for k in range(1500):
        f = op.force(k * dt, p, v)
        f_ref = ref.force(k * dt, p.copy(), v.copy())
        assert_close(f, f_ref, err_msg=k)     # np.linalg.norm's sum is the machine's BLAS's
        # the tool lags the hand, so the grip force (and the slow-down) is not zero
        v = 0.9 * (op.x_h - p) / dt * 0.05 + rng.normal(0, 1e-3, 3)
        p = p + dt * v
    assert_close(op.x_h, ref.x_h) and assert_close(op.v_h, ref.v_h)
    assert_close(op.x_i, ref.x_i)
    assert_close(op.phi, ref.phi)
    assert_close(op.f_grip, f_ref)
    if task == 'path':
        assert_close(op.s_seen, ref.s_seen)
        assert_close(op.noise, ref.noise)
        assert op.s_seen > 0.01


# ------------------------------------------------------------------ simulator paths

def test_ball_mover_and_applied_force_follow_the_schedule():
    """The mover is written only when it moves, the applied force only when it
    changes: both must still be what the scene says at every step."""
    sim = Simulator(load_scene('lwr4_ball', control_period=0.001))
    ball = sim.scene.ball
    touched = 0
    for k in range(2600):
        st = sim.step(sim.safe_torque(20.0))
        assert np.array_equal(sim.data.mocap_pos[sim._ball_mocap], ball.position(sim.scene_time))
        np.testing.assert_array_equal(sim.data.qfrc_applied[:sim.n], st.tau_ext)   # no MuJoCo contact here
        touched += bool(np.any(st.tau_ext))
        if k == 2000:
            sim.set_tool_wrench([0.0, 0.0, -4.0], [0.0, 0.1, 0.0])
        if k == 2100:
            sim.set_tool_wrench([0.0, 0.0, 0.0])
    assert touched > 100
    sim.reset()
    assert not np.any(sim.data.qfrc_applied)
    st = sim.step(sim.safe_torque(20.0))
    assert not np.any(st.tau_ext) and not np.any(sim.data.qfrc_applied)


# ------------------------------------------------------------------ msgconv

NAMES = [f'j{i}' for i in range(7)]


def test_joint_state_round_trip_and_permutation():
    rng = np.random.default_rng(RNG_SEED)
    q, dq, e = rng.normal(size=(3, 7))
    msg = fill_joint_state(make_joint_state(NAMES), 1_500_000_123, q, dq, e)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 500_000_123)
    idx = JointIndex(NAMES)
    for a, b in zip(idx.read(msg, position=True, velocity=True, effort=True), (q, dq, e)):
        assert np.array_equal(a, b)
    q[0] = 99.0                                    # the message owns its values
    assert msg.position[0] != 99.0
    perm = [3, 0, 6, 1, 5, 2, 4]
    pm = fill_joint_state(make_joint_state([NAMES[i] for i in perm]), 7, q[perm], list(dq[perm]))
    got_q, got_dq, got_e = idx.read(pm, position=True, velocity=True)
    assert np.array_equal(got_q, q) and np.array_equal(got_dq, dq) and got_e is None
    # an absent field is emptied; huge but finite values are values
    fill_joint_state(msg, 8, effort=np.full(7, 1.7e308))
    assert len(msg.position) == 0 and len(msg.velocity) == 0
    assert np.array_equal(idx.read(msg, effort=True)[2], np.full(7, 1.7e308))   # its sum overflows
    with pytest.raises(BadMessage, match='position has 0 values'):
        idx.read(msg, position=True)
    with pytest.raises(TypeError):
        fill_joint_state(msg, 9, position=np.zeros((7, 1)))


@pytest.mark.parametrize('bad', [np.nan, np.inf, -np.inf])
def test_joint_index_refuses_nonfinite_and_wrong_counts(bad):
    idx = JointIndex(NAMES)
    v = np.ones(7)
    v[4] = bad
    msg = fill_joint_state(make_joint_state(NAMES), 1, np.ones(7), v)
    with pytest.raises(BadMessage, match='non-finite velocity'):
        idx.read(msg, position=True)             # a field present is checked, asked for or not
    fill_joint_state(msg, 1, np.ones(7), effort=v[::-1])
    with pytest.raises(BadMessage, match='non-finite effort'):
        idx.read(msg, effort=True)
    assert np.array_equal(idx.read(fill_joint_state(msg, 1, np.ones(7)), position=True)[0], np.ones(7))
    with pytest.raises(BadMessage, match='6 values for 7 joints'):
        idx.read(fill_joint_state(msg, 1, np.ones(6)), position=True)
    with pytest.raises(BadMessage, match='unknown joint names'):
        JointIndex(NAMES[:6] + ['x']).read(fill_joint_state(msg, 1, np.ones(7)), position=True)


def _quat_ref(R):
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def test_pose_and_wrench_conversions_match_the_numpy_reference():
    from geometry_msgs.msg import PoseStamped, WrenchStamped

    from robot_impedance.io.msgconv import fill_pose, fill_wrench, pose_to_arrays, quat_from_matrix, wrench_to_arrays
    rng = np.random.default_rng(RNG_SEED)
    for k in range(2000):
        A = rng.normal(size=(3, 3))
        Q, _ = np.linalg.qr(A)
        R = Q * np.sign(np.linalg.det(Q))              # a rotation, every branch of the trace test
        if k % 5 == 0:
            R = R @ np.diag([1.0, -1.0, -1.0])
        assert_ulp(quat_from_matrix(R), _quat_ref(R), err_msg=k)
    for R in (np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])):
        assert_ulp(quat_from_matrix(R), _quat_ref(R))
    pos = rng.normal(size=3)
    t_ns, frame, p, q = pose_to_arrays(fill_pose(PoseStamped(), 3_000_000_001, 'world', pos, R))
    assert (t_ns, frame) == (3_000_000_001, 'world') and np.array_equal(p, pos)
    assert_ulp(q, _quat_ref(R))
    force, torque = rng.normal(size=(2, 3))
    _, frame, f, m = wrench_to_arrays(fill_wrench(WrenchStamped(), 5, 'tool', force, list(torque)))
    assert frame == 'tool' and np.array_equal(f, force) and np.array_equal(m, torque)
    msg = fill_wrench(WrenchStamped(), 5, 'tool', [1.7e308, 1.7e308, 1.7e308], [0.0, 0.0, -1e300])
    assert np.array_equal(wrench_to_arrays(msg)[2], np.full(3, 1.7e308))   # the sum overflows: still finite
    for bad in (np.nan, np.inf):
        msg.wrench.torque.y = bad
        with pytest.raises(BadMessage, match='non-finite wrench'):
            wrench_to_arrays(msg)
        pm = fill_pose(PoseStamped(), 1, 'w', pos, [0.0, 0.0, 0.0, 1.0])
        pm.pose.position.z = bad
        with pytest.raises(BadMessage, match='non-finite pose'):
            pose_to_arrays(pm)
    with pytest.raises(ValueError):
        fill_wrench(msg, 1, 'tool', [1.0, 2.0], [0.0, 0.0, 0.0])
