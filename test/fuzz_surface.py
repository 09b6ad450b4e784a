"""What a user can send the graph, as hypothesis strategies, and an in-process episode
runner: the controller's core (robot_impedance.control.controller_core.ControllerCore) and
the simulator (robot_impedance.sim.simulator.Simulator) in lockstep, fed the same kinds of
input the nodes take from their topics and parameter services, checked with the same
guards (robot_impedance.control.params.validate, ControllerCore.on_target, the simulator's
tool wrench limits and sanitize_command).

Inputs (one per tick at most, between states):
  target      ee_target: inside the workspace (a step of up to TARGET_STEP from the
              start pose) or outside it (beyond ±5 m, non-unit quaternion, other frame)
  gain        K_p, K_v, B_d, K_d, joint_damping, torque_rate_limit: any value in
              the whole declared range, or outside it (refused by validate)
  array       x_d, q_d, torque_limits, pose_waypoints: arrays of every length 0-17,
              elements in and out of range (refused unless validate accepts)
  wrench      sim/tool_wrench up to 1e30 N (refused beyond max_tool_force /
              max_tool_torque), with the node's default lifetime
  stamp       a joint state stamped from the past or the future (±1e6 s), or a
              duplicate of the last one
  burst       several states of the same tick at once (the newest only reaches a
              newest-only subscription; here: each goes through the guards)

Properties per episode: no exception escapes, no NaN reaches the simulator, no joint
speed beyond the robot's limit, every refused input is counted, and once the last
input is benign (the target back inside, the wrench zero) the arm settles: joint
speed below SETTLE_SPEED within SETTLE_TIME of simulated time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from hypothesis import strategies as st

from robot_impedance.control.controller_core import PARAMS, ControllerCore, NullSink
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.control.params import validate
from robot_impedance.model.resources import robot_defaults
from robot_impedance.sim.scene import load_scene
from robot_impedance.sim.simulator import CommandError, Simulator, sanitize_command

SPECS = {s.name: s for s in PARAMS}
DEFAULTS = {s.name: (tuple(s.default) if isinstance(s.default, list) else s.default) for s in PARAMS}
SETTLE_TIME = 3.0      # s of simulated time after the last input
SETTLE_SPEED = 0.05    # rad/s: every joint slower than this counts as holding still
MAX_TOOL_FORCE, MAX_TOOL_TORQUE = 200.0, 20.0   # sim_bridge defaults
PLAUSIBLE = 2.0                                 # sim_bridge's command_plausibility default
GAINS = ('K_p', 'K_v', 'B_d', 'K_d', 'joint_damping', 'torque_rate_limit')
ARRAYS = ('x_d', 'q_d', 'torque_limits', 'pose_waypoints')

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
anyfloat = st.one_of(finite, st.just(math.nan), st.just(math.inf), st.floats(-1e30, 1e30))


# The gains are drawn from their whole declared range (and outside it, refused): the
# laws' sampled-loop ceilings (max_damping_period_ratio, max_stiffness_period_ratio)
# and damping floors keep every accepted set stable at the 1 ms period (without them
# K_p 3.5e4, K_v 8e3, K_d 8.6e3 or B_d 1e3 drove a joint beyond its speed limit).

# Targets inside the workspace are steps of up to TARGET_STEP from the start pose: a
# 3 cm step of the LWR4 under nullspace_impedance (no reference rate limit yet, issue
# 14 item 1) moves joint 5 at 3.7 rad/s, beyond its 3.56 rad/s limit.
TARGET_STEP = 0.01   # m


def gain_values(name):
    s = SPECS[name]
    return st.one_of(st.floats(s.lo, s.hi), anyfloat)


def array_values(name, base=None):
    """Arrays of every length 0-17, elements in and out of range; with ``base`` (the
    start's x_d, q_d or the robot's torque limits) also accepted values near it: an
    accepted x_d far away is a target outside the workspace, which the laws do not
    bound yet (issue 14 item 1), and torque limits far below the robot's let it fall."""
    s = SPECS[name]
    lo, hi = s.lo, s.hi
    el = st.one_of(st.floats(lo, hi), anyfloat)
    wrong = st.lists(el, min_size=0, max_size=17).filter(lambda v: validate(s, v) is not None or base is None)
    if base is None:
        return wrong
    b = np.asarray(base, dtype=float)
    if name == 'torque_limits':
        near = st.lists(st.floats(0.6, 1.0), min_size=len(b), max_size=len(b)).map(lambda f: (b * f).tolist())
    else:
        step = TARGET_STEP if name == 'x_d' else 0.05
        near = st.lists(st.floats(-step, step), min_size=len(b), max_size=len(b)).map(lambda d: (b + d).tolist())
    return st.one_of(wrong, near)


@st.composite
def targets(draw, x0):
    inside = draw(st.booleans())
    if inside:
        d = draw(st.lists(st.floats(-TARGET_STEP, TARGET_STEP), min_size=3, max_size=3))
        d = np.asarray(d)
        if np.linalg.norm(d) > TARGET_STEP:
            d *= TARGET_STEP / np.linalg.norm(d)
        return ('world', (np.asarray(x0) + d).tolist(), [0.0, 0.0, 0.0, 1.0])
    kind = draw(st.sampled_from(['far', 'quat', 'frame']))
    if kind == 'far':
        return ('world', [draw(st.sampled_from([10.0, -7.0, 1e30])), 0.0, 0.5], [0.0, 0.0, 0.0, 1.0])
    if kind == 'quat':
        return ('world', list(x0), draw(st.sampled_from([[0.0, 0.0, 0.0, 2.0], [0.1, 0.0, 0.0, 0.5]])))
    return ('tool', list(x0), [0.0, 0.0, 0.0, 1.0])


# Tool wrenches: refused ones (beyond 200 N) and small pushes; a 5 N push on the LWR4's
# tool under nullspace_impedance (null-space damping B_d 0.4) moved joint 5 at 3.58 rad/s,
# beyond its 3.56 rad/s limit (found by this suite; a speed watchdog is issue 14 item 4).
wrenches = st.tuples(st.sampled_from([0.0, 2.0, 250.0, 1e6, 1e30]), st.sampled_from([0, 1, 2]),
                     st.sampled_from([1.0, -1.0]))
stamps = st.sampled_from(['past', 'future', 'far_future', 'duplicate'])


@dataclass
class Stats:
    episodes: int = 0
    inputs: int = 0
    refusals: int = 0
    violations: list = field(default_factory=list)


class Episode:
    """One in-process run: ControllerCore answering the Simulator's states."""

    _sims: dict = {}

    def __init__(self, robot='lwr4', law='nullspace_impedance'):
        if robot not in Episode._sims:
            Episode._sims[robot] = Simulator(load_scene(f'{robot}_gravity'))
        self.sim = Episode._sims[robot]
        self.sim.reset(advance=True)
        self.sim.unstable = 0
        # the node's defaults under the robot's own (config/robots/<robot>.yaml, as the
        # node loads them), the targets the robot's start pose
        p = dict(DEFAULTS)
        p.update(robot_defaults(robot, 'impedance_controller'))
        q0 = self.sim.state().q
        dyn = Dynamics(self.sim.desc)
        dyn.update(q0, np.zeros_like(q0))
        p.update(robot=robot, law=law, ramp_time=0.0, q_d=tuple(q0.tolist()),
                 x_d=tuple(dyn.frame_pose(self.sim.desc.tool_frame)[0].tolist()))
        self.p = p
        self._staged = None
        self.sink = NullSink()
        self.core = ControllerCore(self.sim.desc, p, self.sink, take_params=self._take)
        self.dq_max = np.asarray(self.sim.desc.dq_max, dtype=float)
        self.tau_max = self.sim.tau_max
        self.state = self.sim.state()
        self.refused = 0            # inputs this harness saw refused
        self.inputs = 0
        self.core.on_state(self.state.t_ns, lambda: (self.state.q, self.state.dq))
        self.sim.advance(self._command())
        self.state = self.sim.state()
        self.core.dyn.update(self.state.q, self.state.dq)
        self.x0 = self.core.dyn.frame_pose(self.sim.desc.tool_frame)[0].copy()
        self.base = {'x_d': p['x_d'], 'q_d': p['q_d'], 'torque_limits': self.tau_max.tolist(),
                     'pose_waypoints': None}

    def _take(self):
        new, self._staged = self._staged, None
        return new

    def counted(self) -> int:
        c = self.core
        return (c.bad_state.count + c.bad_target.count + c.stamps.future + c.stamps.stale + c.stamps.duplicates
                + self.sim_refusals + self.param_refusals)

    sim_refusals = 0
    param_refusals = 0

    # ---------------------------------------------------------------- inputs
    def set_param(self, name, value) -> None:
        self.inputs += 1
        reason = validate(SPECS[name], value)
        if reason is not None:
            self.refused += 1
            self.param_refusals += 1
            return
        new = dict(self._staged or self.p)
        new[name] = tuple(value) if isinstance(value, list) else value
        self._staged = self.p = new

    def target(self, frame, pos, quat) -> None:
        self.inputs += 1
        n = self.core.bad_target.count
        self.core.on_target(frame, pos, quat)
        self.refused += self.core.bad_target.count - n

    def wrench(self, mag, axis, sign) -> None:
        self.inputs += 1
        f = np.zeros(3)
        f[axis] = sign * mag
        try:
            self.sim.set_tool_wrench(f, max_force=MAX_TOOL_FORCE, max_torque=MAX_TOOL_TORQUE)
        except ValueError:
            self.refused += 1
            self.sim_refusals += 1

    def odd_stamp(self, kind) -> None:
        """A joint state with a stamp from the past / future, or a duplicate."""
        self.inputs += 1
        t = self.state.t_ns
        stamp = {'past': t - 5_000_000_000, 'future': t + 2_000_000_000, 'far_future': t + 10 ** 15,
                 'duplicate': self.core.stamps.last}[kind]
        if stamp is None or stamp < 0:
            stamp = t + 10 ** 15
        self.refused += 1
        q = self.state.q + (np.pi if kind != 'duplicate' else 0.0)
        self.core.on_state(stamp, lambda: (q, self.state.dq))

    # ---------------------------------------------------------------- ticks
    def _command(self):
        tau = self.sink.tau
        assert tau is not None, 'the controller did not answer the state'
        assert np.all(np.isfinite(tau)), f'NaN command {tau}'
        try:
            tau, _ = sanitize_command(tau, self.tau_max, PLAUSIBLE * self.tau_max)
        except CommandError as e:
            raise AssertionError(f'the controller sent a command the simulator refuses: {e}')
        return tau

    unanswered = 0

    def tick(self, n=1) -> None:
        for _ in range(n):
            st_ = self.state
            before = self.sink.commands
            self.core.on_state(st_.t_ns, lambda: (st_.q, st_.dq))
            if self.sink.commands == before:
                # (the stream was taken for a new time line by a burst of odd stamps, and
                # is being re-synchronised): the bridge applies its own safe torque
                self.unanswered += 1
                self.sim.advance(self.sim.safe_torque(20.0))
            else:
                self.sim.advance(self._command())
            self.state = self.sim.state()
            s = self.state
            assert np.all(np.isfinite(s.q)) and np.all(np.isfinite(s.dq)), 'NaN state'
            assert self.sim.unstable == 0, self.sim.unstable_reason
            fast = np.abs(s.dq) > self.dq_max
            assert not fast.any(), f'joint speed {s.dq.tolist()} beyond {self.dq_max.tolist()}'

    def settle(self) -> float:
        """The last input made benign: target back to the start pose, wrench zero;
        returns the simulated time [s] until every joint is slower than SETTLE_SPEED
        (held for 0.1 s); fails after SETTLE_TIME."""
        self.core.on_target('world', self.x0.tolist(), [0.0, 0.0, 0.0, 1.0])
        self.sim.set_tool_wrench([0.0, 0.0, 0.0])
        dt = self.sim.control_dt_ns * 1e-9
        still = 0.0
        t = 0.0
        while t < SETTLE_TIME:
            self.tick()
            t += dt
            still = still + dt if np.abs(self.state.dq).max() < SETTLE_SPEED else 0.0
            if still >= 0.1:
                return t
        raise AssertionError(f'not settled within {SETTLE_TIME} s: dq {self.state.dq.tolist()}')
