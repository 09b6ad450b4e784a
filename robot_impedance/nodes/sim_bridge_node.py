"""The `sim_bridge` node: MuJoCo behind standard ROS 2 topics.

Publishes (stamps are simulated time; frame ids the robot's base frame ``world``):
  joint_states          sensor_msgs/JointState   q [rad], q̇ [rad/s], effort = torque applied [Nm]
  sim/external_torque   sensor_msgs/JointState   effort = true τ_ext [Nm] (project sign convention)
  ee_wrench             geometry_msgs/WrenchStamped  wrench of the environment on the tool, at
                                                 the tool point, world axes (ideal F/T sensor)
  sim/status            diagnostic_msgs/DiagnosticStatus  counters and faults (latched; also on
                                                 /diagnostics, diagnostic_msgs/DiagnosticArray)
  /clock                rosgraph_msgs/Clock      simulated time, every clock_period (publish_clock,
                                                 on by default)
  /robot_description    std_msgs/String          the URDF it simulates (transient local)
Subscribes:
  joint_torque_command  sensor_msgs/JointState   effort [Nm], joints by name, header stamp = stamp
                                                 of the state it answers
  head_pose             geometry_msgs/PoseStamped  moves the head sphere (frame must be world,
                                                 position within ±5 m, unit quaternion)
  sim/tool_wrench       geometry_msgs/WrenchStamped  a wrench applied at the tool (world axes) until
                                                 the next one, or for ``tool_wrench_lifetime``
                                                 s; refused beyond max_tool_force / max_tool_torque
Services:
  ~/reset               std_srvs/Trigger         initial state, schedule restarts, time goes on

Modes. lockstep: after publishing state k the bridge waits for the command stamped
t_k, then advances one control period; it re-sends state k every ``resend_period``
s while waiting (a subscriber may still be matching) and after ``lockstep_timeout``
s ends with a clear error (on_timeout: exit) or holds with the safe torque at wall
pace until commands resume (on_timeout: hold). realtime: one control period per
wall period; the newest valid command is applied, a period whose command does not
answer the latest state counts as late, and after ``max_late_periods`` consecutive
late periods the safe torque applies until a fresh command arrives: gravity
compensation from the simulator's own model with a damped stop,
τ = g(q) − safe_damping · M(q) q̇ (see Simulator.safe_torque).

Input guards (each refusal counted in the status, logged throttled, the last reason
in ``last_refusal``): a command that is not finite, of the wrong joints, or beyond
``command_plausibility`` × the joint's limit is refused as corrupt (one within it
is clamped at the limit); a command with the stamp of one already taken is counted
and dropped (the first is kept). A head pose or tool wrench stamped more than
``max_stamp_lead`` after the simulated time is refused. A state MuJoCo flags as
unstable is refused (the last good configuration restored at rest) and latched as
a fault in the status (Simulator.unstable).
"""
from __future__ import annotations

from robot_impedance.nodes import quiet_start  # noqa: F401,I001 - first: a signal during the imports ends quietly

import time
from collections import deque

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, Vector3Stamped, WrenchStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from robot_impedance.nodes.cdr import JointStateWire, WrenchStampedWire
from robot_impedance.control.guards import Refusals, quat_norm_error
from robot_impedance.io.msgconv import BadMessage, pose_to_arrays, stamp_to_ns, wrench_to_arrays
from robot_impedance.kernels.bounds import exceeds as _exceeds
from robot_impedance.nodes.node_util import (CONTROL_QOS, LATCHED_QOS, HotInputs, HotLoop, StatusPublisher,
                                             make_status, run_node)
from robot_impedance.control.params import P, ParamSet

from robot_impedance.sim.scene import load_scene
from robot_impedance.sim.command import CommandError, sanitize_command
from robot_impedance.sim.simulator import Simulator

WORLD = 'world'

PARAMS = [
    P('scene', 'panda_gravity', 'Scene: a YAML path or the name of a scene in config/scenes.', read_only=True),
    P('robot', '', "Robot override ('panda' or 'lwr4'); empty keeps the scene's.", read_only=True,
      choices=('', 'panda', 'lwr4')),
    P('mode', 'lockstep', 'Stepping mode.', choices=('lockstep', 'realtime'), read_only=True),
    P('physics_dt', 0.0, "Physics step; 0 keeps the scene's (default 1 ms).", lo=0.0, hi=0.01, unit='s',
      read_only=True),
    P('control_period', 0.0, "Control period, a multiple of physics_dt; 0 keeps the scene's.", lo=0.0, hi=0.1,
      unit='s', read_only=True),
    P('duration', -1.0, "Simulated seconds to run, then exit; 0 runs until stopped, -1 keeps the scene's.",
      lo=-1.0, hi=1e6, unit='s', read_only=True),
    P('lockstep_timeout', 5.0, 'Lockstep: longest wait for the command answering a state.', lo=0.01, hi=600.0,
      unit='s'),
    P('resend_period', 0.25, 'Lockstep: re-send the waiting state this often.', lo=0.001, hi=60.0, unit='s'),
    P('lockstep_wait_delta', False, "Lockstep with seed 2's supervisor in predictive mode: before stepping also wait "
      'for its scbf/nullspace_delta answering the state (stamped for the next one), so the controller finds the '
      'delta stamped for each state it receives (deterministic; the controller itself never waits).',
      read_only=True),
    P('on_timeout', 'hold', 'Lockstep timeout: exit with an error, or hold with the safe torque.',
      choices=('exit', 'hold')),
    P('max_late_periods', 20, 'Consecutive late periods before the safe torque applies.', lo=1, hi=100000),
    P('safe_damping', 20.0, 'Braking rate of the safe torque g(q) − rate·M(q)q̇ (capped at 0.5/control period).',
      lo=0.0, hi=1000.0, unit='1/s'),
    P('publish_clock', True, 'Publish /clock, the simulated time (for nodes with use_sim_time).'),
    P('clock_period', 0.01, '/clock every this many simulated seconds; 0 = every control period.', lo=0.0,
      hi=1.0, unit='s', read_only=True),
    P('require_subscribers', ['joint_states:1'],
      "Before the first step wait until each 'topic:count' has that many subscribers matched by the bridge's "
      'publisher (an endpoint in the graph is not yet one that receives).', read_only=True),
    P('require_publishers', ['joint_torque_command:1'],
      "Before the first step wait until each 'topic:count' has that many publishers matched by the bridge's "
      'subscription.', read_only=True),
    P('start_timeout', 60.0, 'Longest wait for the required subscribers and publishers (then exit with code 3); '
      '0 waits until stopped.', lo=0.0, hi=3600.0, unit='s'),
    P('command_plausibility', 2.0, 'A torque command beyond this times the joint\'s limit is refused as corrupt '
      '(not clamped); one within it is clamped at the limit.', lo=1.0, hi=1e3),
    P('max_tool_force', 200.0, 'sim/tool_wrench: a force larger than this is refused.', lo=0.0, hi=1e4, unit='N'),
    P('max_tool_torque', 20.0, 'sim/tool_wrench: a torque larger than this is refused.', lo=0.0, hi=1e3,
      unit='Nm'),
    P('tool_wrench_lifetime', 0.0, 'sim/tool_wrench: the wrench falls to zero this long (simulated time) after '
      'its message; 0 = it stays until the next message.', lo=0.0, hi=1e6, unit='s'),
    P('max_stamp_lead', 0.5, 'A head pose or tool wrench stamped more than this after the simulated time is '
      'refused.', lo=1e-4, hi=3600.0, unit='s'),
    P('status_period', 0.5, 'Wall seconds between status messages.', lo=0.01, hi=60.0, unit='s'),
    P('summary_file', '', "At exit, write the final counters as JSON to this file ('' = none): a record "
      'that does not depend on a subscriber having heard the last status.', read_only=True),
]


class SimBridge(HotLoop, Node):
    """The sim_bridge node: a shell around sim.simulator.Simulator (commands, deltas, the
    head and a tool wrench in; the state, the clock and a status out) with the lockstep
    handshake and the speed watchdog.

    One class over 200 lines, on purpose: the callbacks, the lockstep wait and the publish
    path share the node's handles, counters and the one simulator; the physics per tick
    lives in the simulator.
    """

    def __init__(self):
        super().__init__('sim_bridge')
        self.params = ParamSet(self, PARAMS)
        v = self.params.values
        overrides = {}
        if v['robot']:
            overrides['robot'] = v['robot']
        if v['physics_dt'] > 0:
            overrides['physics_dt'] = v['physics_dt']
        if v['control_period'] > 0:
            overrides['control_period'] = v['control_period']
        if v['duration'] >= 0:
            overrides['duration'] = v['duration']
        scene = load_scene(v['scene'], **overrides)
        self.sim = Simulator(scene)
        self._dq_max = np.array(self.sim.desc.dq_max, dtype=float)   # the robot's velocity limits
        self.overspeed_states, self.max_speed_ratio, self.overspeed = 0, 0.0, ''
        log = self.get_logger()
        self.bad_command = Refusals(log.error, 'refused torque command')
        self.clamped = Refusals(log.error, 'torque command clamped at the joint limit')
        self.bad_head = Refusals(log.error, 'refused head pose')
        self.bad_wrench = Refusals(log.error, 'refused tool wrench')
        self._plausible = v['command_plausibility'] * self.sim.tau_max
        self.stale_command = 0
        self.duplicate_commands = 0
        self._unstable_seen = 0
        self.late = 0
        self.safe_periods = 0
        self.fault = ''
        self.latencies_ns: deque = deque(maxlen=100_000)   # bounded: the last 100 s at 1 kHz
        self.periods = 0
        self._stepping = (0.0, 0.0)   # wall [s] of the first state sent and of the last step (_loop)
        self.published_states = 0
        self.published_clock = 0

        self.pub_state = self.create_publisher(JointState, 'joint_states', CONTROL_QOS)
        self.pub_ext = self.create_publisher(JointState, 'sim/external_torque', CONTROL_QOS)
        self.pub_wrench = self.create_publisher(WrenchStamped, 'ee_wrench', CONTROL_QOS)
        self.pub_status = StatusPublisher(self, 'sim/status')
        self.pub_clock = self.create_publisher(Clock, '/clock', 10) if v['publish_clock'] else None
        # What robot_state_publisher would latch: the URDF the simulated arm is built from.
        self.pub_description = self.create_publisher(String, '/robot_description', LATCHED_QOS)
        self.pub_description.publish(String(data=self.sim.desc.urdf))
        # Every input that touches the physics is taken in the stepping thread.
        self.hot = HotInputs(self)
        subs = [self.hot.subscribe(JointState, 'joint_torque_command', self._on_command, raw=True),  # each checked
                self.hot.subscribe(PoseStamped, 'head_pose', self._on_head, newest_only=True),
                self.hot.subscribe(WrenchStamped, 'sim/tool_wrench', self._on_tool_wrench)]
        self._delta_stamp = -1   # lockstep_wait_delta: the newest scbf/nullspace_delta stamp
        if v['lockstep_wait_delta']:
            subs.append(self.hot.subscribe(Vector3Stamped, 'scbf/nullspace_delta', self._on_delta))
        # The start condition counts matched endpoints on the bridge's own topics (see _graph_ready).
        pubs = [p for p in (self.pub_state, self.pub_ext, self.pub_wrench, self.pub_status, self.pub_clock)
                if p is not None]
        self._matched = {'require_subscribers': {p.topic_name: p.get_subscription_count for p in pubs},
                         'require_publishers': {s.topic_name: s.get_publisher_count for s in subs}}
        self.create_service(Trigger, '~/reset', self._on_reset)

        # The control-rate messages in their wire form (robot_impedance.nodes.cdr).
        self._wire_state = JointStateWire(self.sim.joint_names, ('position', 'velocity', 'effort'))
        self._wire_effort = JointStateWire(self.sim.joint_names, ('effort',))
        self._wire_wrench = WrenchStampedWire(WORLD)
        self._clock_msg = Clock()
        self._next_clock_ns = 0
        self._cmd_tau: np.ndarray | None = None  # newest valid command
        self._cmd_stamp = -1                     # the state stamp it answers
        self._cmd_wall_ns = 0
        self._state_wall_ns = 0
        self._reset_requested = False
        self._hold_since = self._next_wait_log = 0.0
        self._spinner = None
        log.info(f'sim_bridge: {scene.robot}, {v["mode"]}, physics {scene.physics_dt * 1e3:g} ms, '
                 f'control {scene.control_period * 1e3:g} ms, joints {list(self.sim.joint_names)}')

    # ------------------------------------------------------------ callbacks
    def _on_command(self, data: bytes) -> None:
        try:
            stamp, _, _, effort = self._wire_effort.read(data, effort=True)
            tau, n_clamped = sanitize_command(effort, self.sim.tau_max, self._plausible)
        except (BadMessage, CommandError) as e:
            self.bad_command(str(e))
            return
        if stamp == self._cmd_stamp:
            self.duplicate_commands += 1   # the first command for a state is kept
            return
        if stamp < self._cmd_stamp or stamp > self.sim.t_ns:
            # Out of order, or answering a state that was never published.
            self.stale_command += 1
            return
        if n_clamped:
            self.clamped(f'{n_clamped} joint(s) beyond ±tau_max {self.sim.tau_max.tolist()}')
        self._cmd_tau, self._cmd_stamp = tau, stamp
        self._cmd_wall_ns = time.perf_counter_ns()

    def _on_delta(self, msg: Vector3Stamped) -> None:
        self._delta_stamp = max(self._delta_stamp, stamp_to_ns(msg.header.stamp))

    def _check_stamp(self, stamp: int) -> None:
        lead = self.params.values['max_stamp_lead']
        if stamp > self.sim.t_ns + int(round(lead * 1e9)):
            raise ValueError(f'stamp {stamp * 1e-9:.6f} s is more than max_stamp_lead {lead} s after the simulated '
                             f'time {self.sim.t_ns * 1e-9:.6f} s')

    def _on_head(self, msg: PoseStamped) -> None:
        try:
            stamp, frame, pos, quat = pose_to_arrays(msg)
            if frame not in ('', WORLD):
                raise BadMessage(f'frame {frame!r} is not {WORLD!r}')
            if np.abs(pos).max() > 5.0:
                raise ValueError(f'head position {pos.tolist()} beyond ±5 m')
            if quat.any() and quat_norm_error(quat) > 1e-3:
                raise ValueError(f'head quaternion {quat.tolist()} is not a unit one')
            self._check_stamp(stamp)
            self.sim.set_head(pos)
        except (BadMessage, ValueError) as e:
            self.bad_head(str(e))

    def _on_tool_wrench(self, msg: WrenchStamped) -> None:
        v = self.params.values
        try:
            stamp, frame, force, torque = wrench_to_arrays(msg)
            if frame not in ('', WORLD):
                raise BadMessage(f'frame {frame!r} is not {WORLD!r}')
            self._check_stamp(stamp)
            self.sim.set_tool_wrench(force, torque, lifetime=v['tool_wrench_lifetime'], max_force=v['max_tool_force'],
                                     max_torque=v['max_tool_torque'])
        except (BadMessage, ValueError) as e:
            self.bad_wrench(str(e))

    def _on_reset(self, request, response):
        self._reset_requested = True
        response.success = True
        response.message = 'reset at the next control period'
        return response

    # ------------------------------------------------------------ publishing
    def _publish(self, st) -> None:
        self._state_wall_ns = time.perf_counter_ns()
        self.pub_state.publish(self._wire_state.encode(st.t_ns, st.q, st.dq, st.tau))
        # the F/T wrench (an input of the law admittance) before the ground-truth
        # external torque (monitoring only)
        self.pub_wrench.publish(self._wire_wrench.encode(st.t_ns, st.ee_force, st.ee_torque))
        self.pub_ext.publish(self._wire_effort.encode(st.t_ns, effort=st.tau_ext))
        self.published_states += 1     # one each on joint_states, sim/external_torque, ee_wrench
        if _exceeds(st.dq, self._dq_max):  # a joint beyond the robot's velocity limit: reported (status)
            self._overspeed(st)
        if self.pub_clock is not None and st.t_ns >= self._next_clock_ns:
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = divmod(st.t_ns, 1_000_000_000)
            self.pub_clock.publish(self._clock_msg)
            self.published_clock += 1
            self._next_clock_ns = st.t_ns + int(round(self.params.values['clock_period'] * 1e9))

    def _overspeed(self, st) -> None:
        ratio = np.abs(st.dq) / self._dq_max
        i = int(np.argmax(ratio))
        self.overspeed_states += 1
        if ratio[i] > self.max_speed_ratio:
            self.max_speed_ratio = float(ratio[i])
        if not self.overspeed:
            self.overspeed = (f'joint {i + 1} at {st.dq[i]:.3g} rad/s at t = {st.t_ns * 1e-9:.6f} s, beyond its '
                              f'limit {self._dq_max[i]:.3g} rad/s')
            self.get_logger().warning(f'overspeed: {self.overspeed}')
            self._publish_status()

    def counters(self) -> dict:
        lat = np.array(self.latencies_ns, dtype=float) * 1e-3
        out = {
            'mode': self.params.values['mode'], 'sim_time': f'{self.sim.t_ns * 1e-9:.6f}',
            'periods': self.periods, 'late': self.late, 'safe_periods': self.safe_periods,
            'refused_commands': self.bad_command.count, 'clamped_commands': self.clamped.count,
            'stale_commands': self.stale_command, 'refused_head_poses': self.bad_head.count,
            'refused_tool_wrenches': self.bad_wrench.count, 'duplicate_commands': self.duplicate_commands,
            'unstable_states': self.sim.unstable, 'last_refusal': '; '.join(
                f'{r.what}: {r.last_reason}' for r in (self.bad_command, self.bad_head, self.bad_wrench) if r.count),
            'fault': self.fault,
            'published:joint_states': self.published_states, 'published:sim/external_torque': self.published_states,
            'published:ee_wrench': self.published_states, 'published:clock': self.published_clock,
            'overspeed_states': self.overspeed_states, 'max_speed_ratio': f'{self.max_speed_ratio:.4g}',
            'overspeed': self.overspeed,
            # wall seconds from the first state sent to the last step: with periods, the run's
            # own real-time factor (periods · control period / stepping_wall_s)
            'stepping_wall_s': f'{self._stepping[1] - self._stepping[0]:.6f}',
        }
        if lat.size:
            out.update(latency_p50_us=f'{np.percentile(lat, 50):.1f}', latency_p99_us=f'{np.percentile(lat, 99):.1f}',
                       latency_max_us=f'{lat.max():.1f}')
        return out

    def _publish_status(self, message: str = '') -> None:
        self.pub_status.publish(make_status('sim_bridge', not self.fault, message or self.fault or 'running',
                                            self.counters()))

    # ------------------------------------------------------------ main loop
    def _spin_until(self, pred, deadline: float) -> bool:
        """Spin callbacks until pred() or the wall deadline (perf_counter s)."""
        while not pred():
            left = deadline - time.perf_counter()
            if left <= 0 or not rclpy.ok(context=self.context):
                return pred()
            self.hot.wait(min(left, 0.05))
        return True

    def _graph_ready(self) -> bool:
        return not self._missing()

    def _missing(self) -> list[str]:
        """What of the required endpoints is not there yet (empty: all is). On the bridge's own topics the
        count is of the endpoints its publisher (subscription) has matched: a reader
        in the graph that the writer has not matched yet gets nothing of what is
        published before the match (a volatile reader is sent a gap for the writer's
        history), and discovery (graph) and matching are asynchronous. Other topics
        fall back to the graph counts."""
        v = self.params.values
        missing = []
        for key, graph_count in (('require_publishers', self.count_publishers),
                                 ('require_subscribers', self.count_subscribers)):
            for item in v[key]:
                if not item:
                    continue
                topic, _, n = item.rpartition(':')
                if not topic:
                    topic, n = n, '1'
                matched = self._matched[key].get(self.resolve_topic_name(topic))
                have = matched() if matched is not None else graph_count(topic)
                if have >= int(n):
                    continue
                if key == 'require_publishers' and topic.lstrip('/') == 'joint_torque_command':
                    missing.append(f'a controller on {topic}')
                else:
                    what = 'subscriber' if key == 'require_subscribers' else 'publisher'
                    missing.append(f'{int(n) - have} more {what}(s) on {topic}')
        return missing

    WAITING_LOG_PERIOD = 5.0   # s (wall): how often a wait for the graph or for commands is logged

    def _wait_for_graph(self, timeout: float) -> bool:
        """Wait until every required endpoint is there, logging what is missing every
        WAITING_LOG_PERIOD s; ``timeout`` 0 waits until stopped."""
        start = time.perf_counter()
        next_log = start + 1.0
        while rclpy.ok(context=self.context):
            now = time.perf_counter()
            missing = self._missing()
            if not missing:
                return True
            if timeout > 0 and now - start >= timeout:
                return False
            if now >= next_log:
                self.get_logger().info(f'waiting for {" and ".join(missing)} ({now - start:.0f} s)')
                next_log = now + self.WAITING_LOG_PERIOD
            left = min(0.05, next_log - now) if timeout <= 0 else min(0.05, next_log - now, start + timeout - now)
            self.hot.wait(max(left, 0.0))
        return False

    def run(self) -> int:
        """The simulator's own loop (not HotLoop's): lockstep or real-time periods."""
        self.start()
        v = self.params.values
        if not self._wait_for_graph(v['start_timeout']):
            if not rclpy.ok(context=self.context):
                return 0     # stopped by a signal while it waited: not a start timeout
            self.fault = (f'start timeout: needed subscribers {list(v["require_subscribers"])} and publishers '
                          f'{list(v["require_publishers"])} within {v["start_timeout"]} s')
            self.get_logger().error(self.fault)
            self._publish_status()
            return 3
        self._code = None
        try:
            self._code = self._loop(v)
        finally:
            # also when a signal ends the loop (KeyboardInterrupt): the summary is written
            self._finish(self._code if self._code is not None else 0, stopped=self._code is None)
        return self._code

    def _loop(self, v) -> int:
        lockstep = v['mode'] == 'lockstep'
        sim = self.sim
        duration_ns = int(round(sim.scene.duration * 1e9))
        self.periods = 0
        period_s = sim.control_dt_ns * 1e-9
        st = sim.state()
        t_end_ns = st.t_ns + duration_ns if duration_ns > 0 else None
        self._publish(st)
        next_status = time.perf_counter()
        self._stepping = (next_status, next_status)   # wall [s] of the first state sent and of the last step
        next_tick = time.perf_counter() + period_s
        late_run = 0
        code = 0
        while rclpy.ok(context=self.context):
            self._spinner.check()
            new = self.params.take()
            if new is not None:
                v = new
                self._plausible = v['command_plausibility'] * sim.tau_max
            if lockstep:
                tau = self._wait_lockstep(st, v)
                if tau is None:
                    if not rclpy.ok(context=self.context):
                        break    # stopped by a signal while it waited: not a lockstep timeout
                    if v['on_timeout'] == 'exit':
                        code = 4
                        break
                    tau = sim.safe_torque(v['safe_damping'])
                    self.safe_periods += 1
                    time.sleep(period_s)
            else:
                self._spin_until(lambda: False, next_tick)
                next_tick += period_s
                if time.perf_counter() > next_tick:  # fell behind: do not try to catch up
                    next_tick = time.perf_counter() + period_s
                if self._cmd_stamp == st.t_ns:
                    if late_run >= v['max_late_periods']:
                        self.get_logger().info('commands resumed')
                    late_run = 0
                    self.latencies_ns.append(self._cmd_wall_ns - self._state_wall_ns)
                else:
                    late_run += 1
                    self.late += 1
                if self._cmd_tau is not None and late_run < v['max_late_periods']:
                    tau = self._cmd_tau
                else:
                    if late_run == v['max_late_periods'] or (self._cmd_tau is None and self.safe_periods == 0):
                        self.get_logger().warning(
                            f'{late_run} late periods in a row: falling back to the safe torque '
                            'g(q) - safe_damping M(q) dq until a command answers the latest state')
                    tau = sim.safe_torque(v['safe_damping'])
                    self.safe_periods += 1
            if self._reset_requested:
                self._reset_requested = False
                st = sim.reset(advance=True)
                self.get_logger().info('reset')
            else:
                st = sim.step(tau)
            self.periods += 1
            self._stepping = (self._stepping[0], time.perf_counter())
            if sim.unstable != self._unstable_seen:
                self._unstable_seen = sim.unstable
                self.fault = sim.unstable_reason     # latched: the physics was not to be trusted
                self.get_logger().error(self.fault)
                self._publish_status()
            self._publish(st)
            if time.perf_counter() >= next_status:
                self._publish_status()
                next_status = time.perf_counter() + v['status_period']
            if t_end_ns is not None and st.t_ns >= t_end_ns:
                break
        return code

    def _finish(self, code: int, stopped: bool = False) -> None:
        message = 'stopped by a signal' if stopped else ('done' if code == 0 else self.fault)
        try:
            self._publish_status(message)
        except Exception:  # noqa: BLE001 - the context may be down (a signal): the file still gets written
            pass
        final = self.counters()
        try:
            self.get_logger().info(f'sim_bridge finished: {final}')
        except Exception:  # noqa: BLE001
            pass
        v = self.params.values
        if v['summary_file']:
            import json
            with open(v['summary_file'], 'w') as f:
                json.dump({k: str(x) for k, x in final.items()} | {'_message': message}, f)

    def _wait_lockstep(self, st, v):
        """The command answering state ``st``, or None after the timeout. Once timed
        out (holding with the safe torque), each state waits one control period, so
        the hold goes on at wall pace, and the wait is logged every WAITING_LOG_PERIOD s."""
        t0 = time.perf_counter()
        holding = self.fault.startswith('lockstep timeout')
        deadline = t0 + (self.sim.control_dt_ns * 1e-9 if holding else v['lockstep_timeout'])
        resend = t0 + v['resend_period']
        if v['lockstep_wait_delta']:   # and the supervisor's (predictive) answer to this state
            answered = lambda: self._cmd_stamp == st.t_ns and self._delta_stamp > st.t_ns  # noqa: E731
        else:
            answered = lambda: self._cmd_stamp == st.t_ns  # noqa: E731
        while not answered():
            if self._spin_until(answered, min(deadline, resend)):
                break
            if not rclpy.ok(context=self.context):
                return None
            now = time.perf_counter()
            if now >= deadline:
                if not holding:  # once per outage, not per period
                    self.fault = (f'lockstep timeout: no command answered the state at t={st.t_ns * 1e-9:.6f} s '
                                  f'within {v["lockstep_timeout"]} s (is the controller running?)')
                    if v['on_timeout'] == 'exit':
                        self.get_logger().error(self.fault)
                    else:
                        self.get_logger().warning(f'{self.fault}; falling back to the safe torque '
                                                  'g(q) - safe_damping M(q) dq until commands resume')
                    self._hold_since = now
                    self._next_wait_log = now + self.WAITING_LOG_PERIOD
                    self._publish_status()
                elif now >= self._next_wait_log:
                    self.get_logger().info(f'waiting for a controller on joint_torque_command (holding with the '
                                           f'safe torque for {now - self._hold_since:.0f} s)')
                    self._next_wait_log = now + self.WAITING_LOG_PERIOD
                return None
            self._publish(st)  # re-send: a late-matching subscriber may have missed it
            resend = now + v['resend_period']
        if self.fault.startswith('lockstep timeout'):
            self.get_logger().info('commands resumed')
            self.fault = ''
        self.latencies_ns.append(self._cmd_wall_ns - self._state_wall_ns)
        return self._cmd_tau


def main(args=None):
    raise SystemExit(run_node(SimBridge, args=args, spin=False))


if __name__ == '__main__':
    main()
