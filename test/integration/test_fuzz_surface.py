"""The fuzz suite of the graph's surface (test/fuzz_surface.py says what is sent
and what is checked): seeded hypothesis state machines, in process (ControllerCore
and the Simulator, >= 1000 episodes, `long`) and through the real nodes."""
from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, rule, run_state_machine_as_test

import fuzz_surface as fz

STATS = fz.Stats()


class Surface(RuleBasedStateMachine):
    """One episode: the arm under nullspace_impedance, whatever a user sends."""

    @initialize(robot=st.sampled_from(['lwr4', 'panda']))
    def start(self, robot):
        self.ep = fz.Episode(robot=robot)
        self.ep.tick(5)

    @rule(data=st.data())
    def target(self, data):
        self.ep.target(*data.draw(fz.targets(self.ep.x0)))

    @rule(name=st.sampled_from(fz.GAINS), data=st.data())
    def gain(self, name, data):
        self.ep.set_param(name, data.draw(fz.gain_values(name)))

    @rule(name=st.sampled_from(fz.ARRAYS), data=st.data())
    def array(self, name, data):
        self.ep.set_param(name, data.draw(fz.array_values(name, self.ep.base[name])))

    @rule(w=fz.wrenches)
    def wrench(self, w):
        self.ep.wrench(*w)

    @rule(kind=fz.stamps)
    def stamp(self, kind):
        self.ep.odd_stamp(kind)

    @rule(kinds=st.lists(fz.stamps, min_size=2, max_size=12))
    def burst(self, kinds):
        for k in kinds:
            self.ep.odd_stamp(k)

    @rule(n=st.integers(1, 25))
    def run(self, n):
        self.ep.tick(n)

    def teardown(self):
        ep = getattr(self, 'ep', None)
        if ep is None:
            return
        ep.tick(1)
        ep.settle()
        STATS.episodes += 1
        STATS.inputs += ep.inputs
        STATS.refusals += ep.refused
        # every refusal this harness saw is counted by a guard
        assert ep.counted() >= ep.refused, (ep.counted(), ep.refused)


def _run(episodes, steps):
    s = settings(max_examples=episodes, stateful_step_count=steps, derandomize=True, deadline=None,
                 suppress_health_check=list(HealthCheck), database=None)
    run_state_machine_as_test(Surface, settings=s)


def _rest_step(over, dq7=0.1, K_d=32.0, B_d=0.4):
    """The Panda at rest, then (within the declared ranges) K_d, B_d and a step of its
    null-space rest configuration q_d on joint 7, the wrist joint with 0.0067 kg m^2
    of inertia that does not move the tool: what the short fuzz run found."""
    ep = fz.Episode(robot='panda')
    ep.p.update(over)
    ep.tick(5)
    ep.set_param('K_d', K_d)
    ep.set_param('B_d', B_d)
    q = np.array(ep.base['q_d'])
    q[6] += dq7
    ep.set_param('q_d', q.tolist())
    return ep


def test_a_rest_step_on_the_pandas_wrist_stays_within_its_speed_limit():
    """A q_d step of 0.1 rad with K_d = 32 Nm/rad: as printed (eq. 3) the wrist springs
    to it at 2 sqrt(K_d/M_77) x 0.05 = 3.5 rad/s (limit 2.61); the rate-limited rest
    reference (max_rest_speed) keeps it near that speed."""
    with pytest.raises(AssertionError, match='joint speed'):
        _rest_step({'max_rest_speed': 0.0}).tick(300)
    ep = _rest_step({})
    peak = 0.0
    for _ in range(600):
        ep.tick()
        peak = max(peak, abs(ep.state.dq[6]))
    assert peak < 0.25 * ep.dq_max[6], peak
    ep.settle()


def test_an_undamped_null_space_settles_with_the_damping_floor():
    """B_d = 0 (in its range) leaves eq. (3)'s null space undamped: the wrist swings for
    good; the damping-ratio floor (min_null_damping_ratio) lets it settle."""
    with pytest.raises(AssertionError, match='not settled'):
        _rest_step({'min_null_damping_ratio': 0.0}, B_d=0.0).settle()
    assert _rest_step({}, B_d=0.0).settle() < fz.SETTLE_TIME


def _x_d_step(over, unchecked=None, **gains):
    """The LWR4 at rest under nullspace_impedance, ``over`` in its parameters from the
    start, then an x_d step of 7.8 mm up with ``gains`` (through validate) and
    ``unchecked`` (not) in the same update: the 1000-episode soak's two finds."""
    ep = fz.Episode(robot='lwr4')
    ep.p.update(over)
    ep.tick(5)
    x = list(ep.base['x_d'])
    x[2] += 0.0078125
    ep.set_param('x_d', x)
    for k, v in gains.items():
        ep.set_param(k, v)
    if unchecked:
        ep._staged = ep.p = {**(ep._staged or ep.p), **unchecked}
    ep.tick(14)
    return ep


def test_an_undamped_task_settles_with_the_damping_floor():
    """K_v = 0 (in its range) leaves eq. (2)'s task loop undamped: the tool oscillates for
    good; the damping-ratio floor (min_task_damping_ratio: K_v >= 2 zeta sqrt(K_p)) lets
    it settle."""
    with pytest.raises(AssertionError, match='not settled'):
        _x_d_step({'min_task_damping_ratio': 0.0}, K_v=0.0).settle()
    assert _x_d_step({}, K_v=0.0).settle() < fz.SETTLE_TIME


def test_a_torque_rate_limit_too_slow_for_gravity_is_out_of_its_range():
    """A command slewing at 10 Nm/s cannot follow the gravity torque of the moving arm:
    the LWR4 swings past its speed limits. The range starts at 100 Nm/s (a tenth of
    libfranka's 1000)."""
    assert fz.validate(fz.SPECS['torque_rate_limit'], 10.0) is not None
    assert fz.validate(fz.SPECS['torque_rate_limit'], 100.0) is None
    with pytest.raises(AssertionError, match='joint speed'):
        _x_d_step({}, {'torque_rate_limit': 10.0}).settle()
    assert _x_d_step({}, torque_rate_limit=100.0).settle() < fz.SETTLE_TIME


def _wrist(over, **gains):
    ep = fz.Episode(robot='lwr4')
    ep.p.update(over)
    ep.tick(5)
    for k, v in gains.items():
        ep.set_param(k, v)
    ep.tick(1)
    return ep


NO_CEILINGS = {'max_damping_period_ratio': 0.0, 'max_stiffness_period_ratio': 0.0}


def test_a_null_space_damping_at_its_maximum_keeps_the_lwr4_wrist_within_its_speed_limit():
    """B_d = 1000 Nm s/rad (the top of its range) on the LWR4's wrist, m_7 = 0.010 kg m^2:
    applied one 1 ms period late, -B_d dq overshoots each tick (B T / m = 99) and joint 7
    spins past 3.21 rad/s (what a random fuzz run found); the sampled-loop ceiling
    B_d,i <= 0.5 m_i / T keeps it still."""
    with pytest.raises(AssertionError, match='joint speed'):
        _wrist(NO_CEILINGS, B_d=1000.0).settle()
    assert _wrist({}, B_d=1000.0).settle() < fz.SETTLE_TIME


@pytest.mark.parametrize('robot', ['lwr4', 'panda'])
def test_every_gain_at_the_top_of_its_range_settles(robot):
    """K_p, K_v, K_d, B_d all at their maxima (1e5, 1e4, 1e4, 1e3) and a 1 cm x_d step:
    within the robot's speed limits and still within SETTLE_TIME."""
    ep = fz.Episode(robot=robot)
    ep.tick(5)
    x = list(ep.base['x_d'])
    x[2] += 0.01
    ep.set_param('x_d', x)
    for k in ('K_p', 'K_v', 'K_d', 'B_d'):
        ep.set_param(k, fz.SPECS[k].hi)
    ep.tick(300)
    assert ep.settle() < fz.SETTLE_TIME


def test_fuzz_in_process_short():
    _run(60, 12)


@pytest.mark.long
@pytest.mark.timeout(1800)
@pytest.mark.skipif(os.environ.get('ROBOT_IMPEDANCE_SOAK') != '1',
                    reason='a soak of 1000 episodes (several minutes): ROBOT_IMPEDANCE_SOAK=1 runs it')
def test_fuzz_in_process_1000_episodes():
    before = STATS.episodes
    _run(int(os.environ.get('FUZZ_EPISODES', 1000)), 15)
    n = STATS.episodes - before
    print(f'fuzz in process: {n} episodes, {STATS.inputs} inputs, {STATS.refusals} refusals, 0 violations')
    assert n >= 1000


# ---------------------------------------------------------------- through the real nodes
@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    from robot_impedance.nodes.procs import NodeProcess
    base = tmp_path_factory.mktemp('fuzz_nodes')
    sim = NodeProcess('sim_bridge', params={'scene': 'lwr4_gravity', 'duration': 0.0, 'on_timeout': 'hold',
                                            'lockstep_timeout': 2.0, 'status_period': 0.1},
                      log_path=base / 'sim.log')
    ctl = NodeProcess('impedance_controller', params={'robot': 'lwr4', 'law': 'nullspace_impedance',
                                                      'status_period': 0.1}, log_path=base / 'ctl.log')
    ctl.start()
    sim.start()
    yield sim, ctl
    codes = ctl.stop(), sim.stop()
    assert codes == (0, 0), (codes, ctl.log_text()[-2000:], sim.log_text()[-2000:])


class Wire:
    """The test's side of the graph: publishers of everything a user can send, the
    states, commands and statuses it hears."""

    def __init__(self, c):
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from sensor_msgs.msg import JointState

        from robot_impedance.io.msgconv import JointIndex
        from robot_impedance.model.robots import load_robot
        from rosutil import CONTROL_QOS, LATCHED_QOS, status_values
        self.c = c
        self.desc = load_robot('lwr4')
        from robot_impedance.sim.scene import load_scene
        self.dt = load_scene('lwr4_gravity').control_period
        self.index = JointIndex(self.desc.joint_names)
        self.dq, self.cmd_bad, self.poses = [], 0, []
        self.status = {'sim': {}, 'ctl': {}}
        self.pub_target = c.node.create_publisher(PoseStamped, 'ee_target', CONTROL_QOS)
        self.pub_wrench = c.node.create_publisher(WrenchStamped, 'sim/tool_wrench', CONTROL_QOS)
        self.pub_head = c.node.create_publisher(PoseStamped, 'head_pose', CONTROL_QOS)
        self.pub_js = c.node.create_publisher(JointState, 'joint_states', CONTROL_QOS)
        c.node.create_subscription(JointState, 'joint_states', self._on_state, CONTROL_QOS)
        c.node.create_subscription(JointState, 'joint_torque_command', self._on_cmd, CONTROL_QOS)
        c.node.create_subscription(PoseStamped, 'ee_pose', lambda m: self.poses.append(m), CONTROL_QOS)
        c.node.create_subscription(DiagnosticStatus, 'sim/status',
                                   lambda m: self.status['sim'].update(status_values(m)), LATCHED_QOS)
        c.node.create_subscription(DiagnosticStatus, 'controller/status',
                                   lambda m: self.status['ctl'].update(status_values(m)), LATCHED_QOS)
        self.last_stamp = 0
        self.ours = set()     # the stamps of the states this test sent (not the simulator's)

    def _on_state(self, msg):
        from robot_impedance.io.msgconv import stamp_to_ns
        t = stamp_to_ns(msg.header.stamp)
        if t in self.ours:
            return     # one of ours (a bad one)
        try:
            _, dq, _ = self.index.read(msg, position=True, velocity=True)
        except ValueError:
            return
        self.dq.append(dq)
        self.last_stamp = max(self.last_stamp, t)

    def _on_cmd(self, msg):
        if not all(np.isfinite(msg.effort)):
            self.cmd_bad += 1


inputs = st.lists(st.one_of(
    st.tuples(st.just('target'), st.data()),
    st.tuples(st.just('gain'), st.sampled_from(fz.GAINS), st.data()),
    st.tuples(st.just('array'), st.sampled_from(fz.ARRAYS), st.data()),
    st.tuples(st.just('wrench'), fz.wrenches),
    st.tuples(st.just('stamp'), fz.stamps),
    st.tuples(st.just('head'), st.sampled_from([[0.5, 0.0, 0.5], [1e30, 0.0, 0.0], [9.0, 0.0, 0.0]]),
              st.sampled_from([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 3.0]])),
    st.tuples(st.just('burst'), st.integers(2, 30)),
), min_size=1, max_size=8)

NODE_STATS = fz.Stats()


@pytest.mark.long
@pytest.mark.timeout(1800)
def test_fuzz_through_the_real_nodes(graph):
    """The same inputs through the real nodes (the simulator in lockstep: it never runs
    ahead of the controller, so load changes when an input lands in simulated time, never
    whether a property holds). One graph for every episode; each episode starts from the
    same state through the services that exist: the controller's gains, targets and
    limits set back (SetParameters), the tool target and wrench back, /sim_bridge/reset,
    ~/clear_faults."""
    from hypothesis import given
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from std_srvs.srv import Trigger

    from robot_impedance.io.msgconv import fill_joint_state, fill_pose, fill_wrench, make_joint_state
    from rosutil import client
    sim, ctl = graph
    with client('fuzz_client') as c:
        w = Wire(c)
        assert c.spin_until(lambda: w.poses and w.status['sim'] and w.status['ctl'], 60), ctl.log_text()[-2000:]
        c.spin_for(1.0)
        p = w.poses[-1].pose.position
        x0 = [p.x, p.y, p.z]
        dq_max = np.asarray(w.desc.dq_max)
        start = c.get_params('impedance_controller', list(fz.GAINS) + ['q_d', 'torque_limits'])
        start = {k: (v if isinstance(v, (int, float)) else [float(e) for e in v]) for k, v in start.items()}
        start['x_d'] = x0
        base = {'x_d': x0, 'q_d': list(start['q_d']), 'torque_limits': list(w.desc.tau_max),
                'pose_waypoints': None}

        def reset():
            res = c.set_params('impedance_controller', start)
            assert all(r.successful for r in res), [r.reason for r in res]
            w.pub_target.publish(fill_pose(PoseStamped(), 0, 'world', x0, [0.0, 0.0, 0.0, 1.0]))
            w.pub_wrench.publish(fill_wrench(WrenchStamped(), 0, 'world', [0.0] * 3, [0.0] * 3))
            assert c.call(Trigger, '/sim_bridge/reset', Trigger.Request()).success
            n = len(w.dq)
            assert c.spin_until(lambda: len(w.dq) > n + 100, 120), (sim.log_text()[-1500:], ctl.log_text()[-1500:])
            c.call(Trigger, '/impedance_controller/clear_faults', Trigger.Request())

        @given(seq=inputs)
        @settings(max_examples=int(os.environ.get('FUZZ_NODE_EPISODES', 20)), derandomize=True, deadline=None,
                  suppress_health_check=list(HealthCheck), database=None)
        def episode(seq):
            refused_before = sum(int(w.status[k].get(n, 0)) for k, n in (
                ('ctl', 'refused_targets'), ('ctl', 'refused_states'), ('ctl', 'stale_states'),
                ('ctl', 'future_states'), ('ctl', 'duplicate_states'), ('sim', 'refused_tool_wrenches'),
                ('sim', 'refused_head_poses')))
            reset()
            expect = 0
            for item in seq:
                NODE_STATS.inputs += 1
                kind = item[0]
                if kind == 'target':
                    frame, pos, quat = item[1].draw(fz.targets(x0))
                    w.pub_target.publish(fill_pose(PoseStamped(), 0, frame, pos, quat))
                    expect += frame != 'world' or abs(pos[0]) > 5 or quat[3] != 1.0
                elif kind in ('gain', 'array'):
                    name = item[1]
                    value = item[2].draw(fz.gain_values(name) if kind == 'gain' else fz.array_values(name, base[name]))
                    if value == []:
                        value = [1e30]    # (an empty array has no parameter type)
                    res = c.set_params('impedance_controller', {name: value})[0]
                    bad = fz.validate(fz.SPECS[name], value) is not None
                    assert res.successful != bad, (name, value, res.reason)
                    NODE_STATS.refusals += bad
                elif kind == 'wrench':
                    mag, axis, sign = item[1]
                    f = [0.0, 0.0, 0.0]
                    f[axis] = sign * mag
                    w.pub_wrench.publish(fill_wrench(WrenchStamped(), 0, 'world', f, [0.0, 0.0, 0.0]))
                    expect += mag > fz.MAX_TOOL_FORCE
                elif kind == 'head':
                    w.pub_head.publish(fill_pose(PoseStamped(), 0, 'world', item[1], item[2]))
                    expect += abs(item[1][0]) > 5 or item[2][3] != 1.0
                else:
                    n = 1 if kind == 'stamp' else item[1]
                    for _ in range(n):
                        k = item[1] if kind == 'stamp' else 'far_future'
                        t = w.last_stamp
                        stamp = {'past': max(0, t - 5 * 10 ** 9), 'future': t + 2 * 10 ** 9,
                                 'far_future': t + 10 ** 15, 'duplicate': t}[k]
                        m = make_joint_state(w.desc.joint_names)
                        w.ours.add(stamp)
                        fill_joint_state(m, stamp, np.full(7, 3.0), np.zeros(7), np.zeros(7))
                        w.pub_js.publish(m)
                c.spin_for(0.05)
            # the last input benign: the target back at the start, no wrench
            w.pub_target.publish(fill_pose(PoseStamped(), 0, 'world', x0, [0.0, 0.0, 0.0, 1.0]))
            w.pub_wrench.publish(fill_wrench(WrenchStamped(), 0, 'world', [0.0] * 3, [0.0] * 3))
            n0 = len(w.dq)
            # within SETTLE_TIME of simulated time (counted in states: lockstep, so the
            # machine's load only stretches the wall time, bounded by a hang guard)
            n_settle = n0 + int(fz.SETTLE_TIME / w.dt)

            def still():
                return len(w.dq) > n0 + 200 and np.abs(np.array(w.dq[-100:])).max() < fz.SETTLE_SPEED
            c.spin_until(lambda: still() or len(w.dq) >= n_settle, 600)
            settled = still() and len(w.dq) <= n_settle + 50
            assert sim.poll() is None and ctl.poll() is None, (sim.log_text()[-2000:], ctl.log_text()[-2000:])
            dq = np.abs(np.array(w.dq[n0 - 1 if n0 else 0:]))
            assert np.all(np.isfinite(dq)) and w.cmd_bad == 0
            assert (dq <= dq_max).all(), dq.max(axis=0)
            assert settled, np.abs(np.array(w.dq[-100:])).max(axis=0)
            c.spin_for(0.25)      # (statuses every 0.1 s)
            refused_after = sum(int(w.status[k].get(n, 0)) for k, n in (
                ('ctl', 'refused_targets'), ('ctl', 'refused_states'), ('ctl', 'stale_states'),
                ('ctl', 'future_states'), ('ctl', 'duplicate_states'), ('sim', 'refused_tool_wrenches'),
                ('sim', 'refused_head_poses')))
            assert refused_after - refused_before >= expect, (refused_after - refused_before, expect)
            NODE_STATS.refusals += expect
            assert w.status['sim'].get('unstable_states') == '0', w.status['sim']
            NODE_STATS.episodes += 1

        episode()
    print(f'fuzz through the nodes: {NODE_STATS.episodes} episodes, {NODE_STATS.inputs} inputs, '
          f'{NODE_STATS.refusals} refusals, 0 violations')
    assert NODE_STATS.episodes >= 20
