"""The `head_pose_publisher` node: where the operator's head is (seed 2), as a
geometry_msgs/PoseStamped, from a scripted trajectory or from a real tracker.

Publishes:   head_pose (geometry_msgs/PoseStamped, frame ``frame_id``: the head
                 centre [m] and orientation; to sim_bridge and the supervisor)
             head_pose_publisher/status (diagnostic_msgs/DiagnosticStatus, latched)
Subscribes:  ``relay_topic`` (geometry_msgs/PoseStamped; source relay only,
                 best-effort so that both reliable and sensor-data trackers match)

Sources (parameter ``source``, read-only):

- ``trajectory``: the YAML waypoints of ``trajectory`` (a name in config/heads or a
  path; robot_impedance.sim.head_trajectory), published at ``rate`` Hz;
- ``csv``: the CSV waypoints of ``csv`` (a path, or a name in config/heads),
  linear interpolation, published at ``rate`` Hz;
- ``relay``: each valid pose on ``relay_topic`` is republished at once in
  ``frame_id`` (``rate`` is unused), with the tracker's stamp or, if ``restamp``, the
  node clock at arrival. Refused (counted, logged once per burst, not published): a
  non-finite value or a quaternion whose norm is not 1 ± 1e-3; a frame other than
  ``frame_id`` and not in ``accept_frames`` (an accepted frame is republished as
  ``frame_id`` untransformed: it must coincide with it); a stamp not newer than the
  last published one.

Time. The trajectory clock is the node clock: with ``use_sim_time:=true`` and /clock
from sim_bridge the trajectory plays in simulated time. Poses are stamped on the
grid t0 + k/rate of the node clock (the latest grid point not after the clock at
the tick, i.e. the tick's scheduled time) and each is the trajectory at its own
stamp, pose = trajectory(stamp − t0); the stamps do not depend on how late the
executor ran the tick, so a lockstep run with the same t0 publishes the same
stamps and poses every time (a tick late by a whole period is skipped, counted as
``missed_ticks``, never published twice). t0 is the parameter ``t0`` or, if it is
negative, the first clock value seen (with use_sim_time a clock of 0 means "no
/clock yet"; pass t0:=0.0 to start at simulated time zero, which is also what makes
the stamps independent of when the node saw its first /clock). The status carries
``t0_ns``. A new ``rate`` starts a new grid at the last stamp.

Clock going backward (a sim reset that rewinds time, a bag replayed in a loop, a
switch of use_sim_time): the node never publishes a stamp older than or equal to
the last one. It HOLDS: nothing is published until the clock passes the last
published stamp again; t0 is kept, so publishing then resumes on the same
pose(stamp) mapping (the trajectory is not restarted). The jump is counted
(``clock_jumps_back``) and logged, and the status is ERROR while holding. A new
time base far behind (system time → sim time) therefore silences the node:
consumers see the head go stale, which is the safe reading; restart the node to
use the new base.

Parameters are validated on set (robot_impedance.control.params); ``rate``, ``restamp``,
``accept_frames`` and ``status_period`` can change while running and take effect
between ticks.
"""
from __future__ import annotations

from robot_impedance.nodes import quiet_start  # noqa: F401,I001 - first: a signal during the imports ends quietly

import math

from geometry_msgs.msg import PoseStamped
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from robot_impedance.sim.head_trajectory import load_csv, load_yaml, resolve_csv
from robot_impedance.io.msgconv import BadMessage, fill_pose, pose_to_arrays, set_stamp
from robot_impedance.nodes.node_util import (
    CONTROL_QOS, FaultCounter, StatusPublisher, make_status, run_node, status_timer)
from robot_impedance.control.params import P, ParamSet

SOURCES = ('trajectory', 'csv', 'relay')
# The supervisor's plausibility limit on head speed; a faster script is allowed
# (it may be meant to test that check) but is warned about at start.
PLAUSIBLE_SPEED = 2.0  # m/s
QUAT_NORM_TOL = 1e-3
# Tracker input: best effort matches reliable and best-effort publishers alike.
RELAY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)

PARAMS = [
    P('source', 'trajectory', 'Where the head pose comes from: YAML waypoints (trajectory), a CSV file (csv) or '
      "a tracker's PoseStamped topic (relay).", choices=SOURCES, read_only=True),
    P('trajectory', 'seed2_approach', 'source trajectory: a YAML waypoint file, a path or a name in config/heads; '
      'its frame must be frame_id.', read_only=True),
    P('csv', '', 'source csv: a CSV file t,x,y,z[,qx,qy,qz,qw], a path or a name in config/heads; linear '
      'interpolation, in frame_id.', read_only=True),
    P('relay_topic', 'head_tracker/pose', 'source relay: the PoseStamped topic of the tracker, republished on '
      'head_pose.', read_only=True),
    P('restamp', False, 'source relay: stamp with the node clock at arrival instead of keeping the tracker stamp.'),
    P('accept_frames', [''], 'source relay: input frame ids accepted besides frame_id, republished as frame_id '
      "without any transform (they must coincide with it); '' is an empty frame_id, read as world elsewhere in "
      'the project.'),
    P('rate', 50.0, 'sources trajectory and csv: publishing rate (node clock).', lo=0.1, hi=1000.0, unit='Hz'),
    P('frame_id', 'world', 'Frame of head_pose.', read_only=True),
    P('t0', -1.0, 'Node-clock time of trajectory time 0; negative: the first clock value seen.', lo=-1.0,
      hi=1e10, unit='s', read_only=True),
    P('loop', False, 'Loop the trajectory (it also loops when its file says loop: true); it must end where it '
      'starts.', read_only=True),
    P('status_period', 0.5, 'Wall (steady-clock) seconds between status messages.', lo=0.01, hi=60.0, unit='s'),
]


class HeadPosePublisher(Node):
    """The head_pose_publisher node: a scripted trajectory (sampled by the clock) or a relayed
    tracker pose, checked like its parameters, published as geometry_msgs/PoseStamped
    with a status.

    One class over 200 lines, on purpose: both sources, the hold of the last good pose and
    the parameter changes at run time share the node's one publisher and counters.
    """

    def __init__(self):
        super().__init__('head_pose_publisher')
        # Registered before ParamSet's own post-set callback, so it runs after it
        # (rclpy calls the newest first) and sees the change already staged.
        self._ready = False
        self.add_post_set_parameters_callback(self._after_set)
        self.params = ParamSet(self, PARAMS)
        v = self.p = self.params.values
        self.source = v['source']
        self.frame_id = v['frame_id']
        if not self.frame_id:
            raise ValueError('frame_id must not be empty')
        log = self.get_logger()
        self.bad_input = FaultCounter(log, 'refused tracker pose')
        self.wrong_frame = FaultCounter(log, 'refused tracker pose in another frame')
        self.stale_input = FaultCounter(log, 'refused tracker pose not newer than the last published')
        self.published = 0
        self.clock_jumps_back = 0
        self._last_ns = -1          # stamp of the last published pose
        self._prev_now = -1         # clock at the previous tick / input
        self._holding = False
        self._t0_ns: int | None = None if v['t0'] < 0 else int(round(v['t0'] * 1e9))
        # Ticks stamp the grid grid_ns + k·period_ns (see _tick); the timer is
        # re-phased to fire just after grid points whenever the grid is (re)set.
        self._period_ns = int(round(1e9 / v['rate']))
        self._grid_ns: int | None = None
        self._phase = 'align'       # 'align' -> 'restore' -> 'ok'
        self._count_gaps = False    # whether a gap since the last stamp is missed ticks
        self.missed_ticks = 0
        self._msg = PoseStamped()
        self._msg.header.frame_id = self.frame_id
        self.traj = None
        self._timer = None
        if self.source == 'relay':
            self.create_subscription(PoseStamped, v['relay_topic'], self._on_relay, RELAY_QOS)
            what = f'relaying {self.resolve_topic_name(v["relay_topic"])}'
        else:
            if self.source == 'trajectory':
                traj = load_yaml(v['trajectory'])
                what = f'trajectory {v["trajectory"]!r}'
            else:
                if not v['csv']:
                    raise ValueError("source csv needs the parameter csv (a CSV path or a name in config/heads)")
                traj = load_csv(resolve_csv(v['csv']), frame=self.frame_id)
                what = f'CSV {v["csv"]!r}'
            if traj.frame != self.frame_id:
                raise ValueError(f'{what} is in frame {traj.frame!r}, not frame_id {self.frame_id!r} (no transform '
                                 'is applied)')
            if v['loop'] and not traj.loop:
                traj = traj.with_loop(True)
            self.traj = traj
            if traj.max_speed() > PLAUSIBLE_SPEED:
                log.warning(f'{what}: peak speed {traj.max_speed():.3g} m/s exceeds the {PLAUSIBLE_SPEED} m/s '
                            'plausibility limit of the supervisor')
            what += f' ({len(traj)} waypoints, {traj.duration:g} s, {traj.interpolation}, loop {traj.loop}) ' \
                    f'at {v["rate"]:g} Hz'
            self._timer = self.create_timer(1.0 / v['rate'], self._tick)
        self.pub = self.create_publisher(PoseStamped, 'head_pose', CONTROL_QOS)
        self.pub_status = StatusPublisher(self, 'head_pose_publisher/status')
        self._status_timer = status_timer(self, v['status_period'], self._publish_status)
        self._ready = True
        self._publish_status()
        log.info(f'head_pose_publisher: {what}, frame {self.frame_id!r}')

    def run(self) -> int:
        """Spin timers, the relay input and the parameter services in this thread
        (one thread: a parameter change never lands mid-tick). A signal that shuts
        the context down while the executor is between checks makes rclpy raise
        RCLError instead of ExternalShutdownException; that is a clean end too."""
        executor = self._executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        while self.context.ok():
            try:
                executor.spin_once(timeout_sec=0.1)
            except ExternalShutdownException:
                break
            except _rclpy.RCLError:
                if self.context.ok():
                    raise
                break
        return 0

    _executor = None

    def close(self) -> None:
        """The executor goes here, called by run_node once rclpy's signal thread is
        joined (node_util.quiet_signals), not when run() ends: that thread may still be
        triggering the executor's SIGINT guard condition right after a signal."""
        if self._executor is not None:
            self._executor.remove_node(self)
            self._executor.shutdown(timeout_sec=0.5)
            self._executor = None

    # ------------------------------------------------------------ parameters
    def _after_set(self, _params) -> None:
        if not self._ready:
            return  # parameter declaration, before the node is built
        new = self.params.take()
        if new is None:
            return
        if new['rate'] != self.p['rate'] and self._timer is not None:
            # A new grid from the last stamp on (or t0 before the first pose).
            self._period_ns = int(round(1e9 / new['rate']))
            self._timer.timer_period_ns = self._period_ns
            self._timer.reset()
            if self._grid_ns is not None:
                self._grid_ns = self._last_ns if self._last_ns >= 0 else self._t0_ns
            self._phase, self._count_gaps = 'align', False
        if new['status_period'] != self.p['status_period']:
            self._status_timer.timer_period_ns = int(round(1e9 * new['status_period']))
            self._status_timer.reset()
        self.p = new

    # ------------------------------------------------------------ time
    def _clock_ns(self) -> int:
        """The node clock; a backward step since the last look is counted once."""
        now = self.get_clock().now().nanoseconds
        if 0 < now < self._prev_now:
            self.clock_jumps_back += 1
            self._phase, self._count_gaps = 'align', False
            self.get_logger().error(f'clock went back {(self._prev_now - now) * 1e-9:.6f} s to {now * 1e-9:.6f} s; '
                                    f'nothing older than the last stamp {self._last_ns * 1e-9:.6f} s is published')
        if now > 0:
            self._prev_now = now
        return now

    def _hold(self, now: int) -> bool:
        """True while the clock is behind the last published stamp."""
        holding = now < self._last_ns
        if holding != self._holding:
            self._holding = holding
            if not holding:
                self.get_logger().info(f'clock passed the last stamp again; publishing from {now * 1e-9:.6f} s')
            self._publish_status()
        return holding

    # ------------------------------------------------------------ publishing
    def _send(self, pub, msg) -> bool:
        """Publish; False if the context is being shut down (SIGINT/SIGTERM arrived
        while a callback was running), which ends the node cleanly, not as a fault."""
        try:
            pub.publish(msg)
        except _rclpy.RCLError:
            if self.context.ok():
                raise
            return False
        return True

    def _tick(self) -> None:
        """Publish the pose of the latest grid point t0 + k/rate not after the clock.

        Stamping the grid rather than the clock at the callback makes the stamps
        (and so the poses) independent of executor latency: in lockstep sim time
        the same t0 gives the same stamps every run. The timer is phased to fire
        just after each grid point (rcl timers never fire early), so each tick
        finds a new grid point; a tick late by a whole period skips one (counted
        as missed_ticks), never publishes it twice."""
        now = self._clock_ns()
        if now <= 0:
            return  # use_sim_time without /clock yet
        first = self._t0_ns is None
        if first:
            self._t0_ns = now
        if self._grid_ns is None:
            self._grid_ns = self._t0_ns
        period = self._period_ns
        stamp = self._grid_ns + (now - self._grid_ns) // period * period
        if self._phase == 'align':
            # One short period to land just after the next grid point, then the
            # real one from there ('restore').
            self._timer.timer_period_ns = max(1, stamp + period - now)
            self._timer.reset()
            self._phase = 'restore'
        elif self._phase == 'restore':
            self._timer.timer_period_ns = period
            self._timer.reset()
            self._phase = 'ok'
        if self._hold(now) or stamp <= self._last_ns:
            return
        if self._count_gaps and self._last_ns >= 0:
            self.missed_ticks += max(0, (stamp - self._last_ns) // period - 1)
        pos, quat = self.traj.pose((stamp - self._t0_ns) * 1e-9)
        if not self._send(self.pub, fill_pose(self._msg, stamp, self.frame_id, pos, quat)):
            return
        self._last_ns = stamp
        self._count_gaps = True
        self.published += 1
        if first:
            self._publish_status()  # t0_ns known from the first pose on

    def _on_relay(self, msg: PoseStamped) -> None:
        try:
            t_in, frame, pos, quat = pose_to_arrays(msg)
            n = math.sqrt(float(quat @ quat))
            if abs(n - 1.0) > QUAT_NORM_TOL:
                raise BadMessage(f'quaternion {quat.tolist()} has norm {n:.6g}, not 1')
        except BadMessage as e:
            self.bad_input(str(e))
            return
        if frame != self.frame_id and frame not in self.p['accept_frames']:
            self.wrong_frame(f'frame {frame!r} is not {self.frame_id!r} nor one of accept_frames '
                             f'{list(self.p["accept_frames"])}')
            return
        if self.p['restamp']:
            stamp = self._clock_ns()
            if stamp <= 0:
                self.stale_input('no clock yet (use_sim_time without /clock)')
                return
        else:
            stamp = t_in
        if stamp <= self._last_ns:
            self.stale_input(f'stamp {stamp * 1e-9:.9f} s is not after the last published {self._last_ns * 1e-9:.9f} s')
            return
        out = self._msg
        set_stamp(out.header, stamp)
        out.pose = msg.pose
        if not self._send(self.pub, out):
            return
        self._last_ns = stamp
        self.published += 1

    def _publish_status(self) -> None:
        if self._holding:
            message = (f'holding: the clock went back behind the last stamp {self._last_ns * 1e-9:.6f} s; nothing is '
                       'published until it passes it')
        elif self.source != 'relay' and self._prev_now < 0:
            message = 'waiting for the clock'
        else:
            message = 'running'
        values = {'source': self.source, 'frame_id': self.frame_id, 'published': self.published,
                  'last_stamp_ns': self._last_ns, 'clock_jumps_back': self.clock_jumps_back,
                  'holding': self._holding,
                  'matched:head_pose': self.pub.get_subscription_count()}  # subscriptions matched
        if self.traj is not None:
            values.update(rate=self.p['rate'], t0_ns='' if self._t0_ns is None else self._t0_ns,
                          missed_ticks=self.missed_ticks,
                          duration=self.traj.duration, loop=self.traj.loop, max_speed=self.traj.max_speed())
        else:
            values.update(restamp=self.p['restamp'], refused_inputs=self.bad_input.count,
                          wrong_frame_inputs=self.wrong_frame.count, stale_inputs=self.stale_input.count)
        self._send(self.pub_status, make_status('head_pose_publisher', not self._holding, message, values))


def main(args=None):
    raise SystemExit(run_node(HeadPosePublisher, args=args, spin=False))


if __name__ == '__main__':
    main()
