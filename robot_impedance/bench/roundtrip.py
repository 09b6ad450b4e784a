"""The floor of a lockstep tick: a bare two-process rclpy round trip, as the nodes do it.

    python -m robot_impedance.bench.roundtrip [--robot lwr4] [--ticks 2000]      # prints the figures (JSON)

One process (this one, the "simulator") publishes a 7-joint state as the sim_bridge
does (raw CDR bytes of cdr.JointStateWire with position, velocity and effort, the
robot's joint names; ``CONTROL_QOS``) and waits for the answer on a wait set holding
only the answer's subscription (node_util.HotInputs, raw). The other process (the
"controller", ``python -m robot_impedance.bench.roundtrip echo``) waits the same way for the
state, reads its stamp and answers at once with a torque command (raw CDR, effort
only, the same stamp), as impedance_controller answers with zero compute. Lockstep:
the next state goes out when the answer to the last one is in. Nothing else runs in
either process (no executor, no recorder, no status): the round trip is what two
Python processes and Fast DDS cost per tick on this machine, the floor of a two-hop
graph (simulator → controller → simulator); a graph with k hops per tick (an
observer or supervisor in the path) has a floor of k/2 round trips.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

from robot_impedance.bench.common import _stats_us

__all__ = ['measure_roundtrip', 'main']

STATE_TOPIC = 'floor/joint_states'
COMMAND_TOPIC = 'floor/joint_torque_command'


def _echo(robot: str) -> int:
    """The controller side: answer every state with a command of the same stamp."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from robot_impedance.nodes.cdr import JointStateWire
    from robot_impedance.nodes.node_util import CONTROL_QOS, HotInputs
    from robot_impedance.model.robots import load_robot
    names = load_robot(robot).joint_names
    rclpy.init(args=[])
    node = Node('floor_echo', start_parameter_services=False, enable_rosout=False)
    hot = HotInputs(node)
    wire = JointStateWire(names, ('effort',))
    zero = np.zeros(len(names))
    pub = node.create_publisher(JointState, COMMAND_TOPIC, CONTROL_QOS)

    def on_state(data):
        pub.publish(wire.encode(JointStateWire.stamp(data), effort=zero))
    hot.subscribe(JointState, STATE_TOPIC, on_state, raw=True)
    try:
        while rclpy.ok():
            hot.wait(0.2)
            if sys.stdin.closed:
                break
    except (KeyboardInterrupt, Exception):  # noqa: BLE001 - the parent ended it
        pass
    return 0


def measure_roundtrip(ticks: int = 2000, robot: str = 'lwr4', domain_id: int | None = None,
                      warmup: int = 200, timeout_s: float = 60.0) -> dict:
    """Round-trip times of ``ticks`` lockstep ticks (after ``warmup``) between this
    process and an echo process: p50/p99/max/mean [µs] and the real-time factor the
    floor allows at each rate."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from robot_impedance.nodes.cdr import JointStateWire
    from robot_impedance.nodes.node_util import CONTROL_QOS, HotInputs
    from robot_impedance.nodes.procs import ros_isolation_env
    from robot_impedance.model.robots import load_robot
    env = ros_isolation_env(domain_id)
    names = load_robot(robot).joint_names
    load0 = _load()
    child = subprocess.Popen([sys.executable, '-m', 'robot_impedance.bench.roundtrip', 'echo', '--robot', robot],
                             env=env,
                             stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ctx = Context()
    # this process's own graph must be the child's: the same domain and discovery range
    import os
    saved = {k: os.environ.get(k) for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    os.environ.update({k: env[k] for k in saved if k in env})
    rclpy.init(context=ctx, args=[])
    node = Node('floor_sim', context=ctx, start_parameter_services=False, enable_rosout=False)
    hot = HotInputs(node)
    wire = JointStateWire(names, ('position', 'velocity', 'effort'))
    q, dq, tau = np.linspace(0.1, 0.7, 7), np.zeros(7), np.zeros(7)
    got = {'stamp': -1}

    def on_cmd(data):
        got['stamp'] = JointStateWire.stamp(data)
    pub = node.create_publisher(JointState, STATE_TOPIC, CONTROL_QOS)
    sub = hot.subscribe(JointState, COMMAND_TOPIC, on_cmd, raw=True)
    out = {'robot': robot, 'ticks': ticks, 'warmup': warmup, 'state_bytes': len(wire.encode(0, q, dq, tau)),
           'command_bytes': len(JointStateWire(names, ('effort',)).encode(0, effort=tau)), 'qos': 'CONTROL_QOS',
           'ok': False}
    try:
        deadline = time.monotonic() + timeout_s
        while pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1:
            if time.monotonic() > deadline or child.poll() is not None:
                raise TimeoutError('the echo process did not match within '
                                   f'{timeout_s:g} s: {child.stderr.read().decode()[-500:] if child.poll() else ""}')
            hot.wait(0.05)
        time.sleep(0.3)
        rt = []
        pc = time.perf_counter_ns
        for k in range(1, warmup + ticks + 1):
            t_ns = k * 1_000_000
            t0 = pc()
            pub.publish(wire.encode(t_ns, q, dq, tau))
            while got['stamp'] != t_ns:
                hot.wait(1.0)
                if pc() - t0 > 5e9:
                    raise TimeoutError(f'no answer to tick {k} within 5 s')
            if k > warmup:
                rt.append(pc() - t0)
        out.update(_stats_us(rt), ok=True)
        p50 = out['p50_us']
        out['floor_rtf'] = {str(r): round(1e6 / (p50 * r), 3) for r in (500, 1000)}
    except Exception as e:  # noqa: BLE001 - reported, the benchmark goes on
        out['error'] = f'{type(e).__name__}: {e}'
    finally:
        try:
            child.stdin.close()
            child.terminate()
            child.wait(timeout=10)
        except Exception:  # noqa: BLE001
            child.kill()
        node.destroy_node()
        hot.destroy()
        rclpy.shutdown(context=ctx)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    out['loadavg_1min_before'], out['loadavg_1min_after'] = load0, _load()
    return out


def _load() -> float:
    import os
    return round(os.getloadavg()[0], 2)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='roundtrip', description=__doc__.split('\n')[0])
    ap.add_argument('role', nargs='?', choices=('measure', 'echo'), default='measure')
    ap.add_argument('--robot', default='lwr4')
    ap.add_argument('--ticks', type=int, default=2000)
    ap.add_argument('--domain-id', type=int)
    a = ap.parse_args(argv)
    if a.role == 'echo':
        return _echo(a.robot)
    from robot_impedance.nodes.procs import claim_domain_id
    dom = a.domain_id if a.domain_id is not None else claim_domain_id()
    print(json.dumps(measure_roundtrip(a.ticks, a.robot, dom), indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
