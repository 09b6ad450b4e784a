"""Per-message cost of a node's hot inputs: on a bare helper node (the old layout) or on
the named node itself, in a callback group no executor runs (node_util.HotInputs).

One process, two contexts' worth of nodes on a claimed domain: a publisher node sends
serialized JointStates one at a time; the receiving node's HotInputs waits for each and
dispatches it (wait + take + callback), while the named node's BackgroundSpin runs its
parameter services and a 2 Hz status timer as in a real node. Prints the median and
p99 of publish-to-callback per message for each layout, interleaved in rounds so both
see the same machine conditions.

    python tools/experiment_hot_inputs.py [--messages 3000] [--rounds 3]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from robot_impedance.nodes.procs import claim_domain_id  # noqa: E402

os.environ['ROS_DOMAIN_ID'] = str(claim_domain_id())
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from robot_impedance.nodes.cdr import JointStateWire  # noqa: E402
from robot_impedance.nodes.node_util import CONTROL_QOS, BackgroundSpin, HotInputs, status_timer  # noqa: E402

NAMES = tuple(f'j{i}' for i in range(7))


def measure(layout: str, n: int, topic: str) -> np.ndarray:
    named = Node(f'hot_{layout}')
    status_timer(named, 0.5, lambda: None)
    owner = named if layout == 'named' else Node(f'hot_{layout}_io', start_parameter_services=False,
                                                 enable_rosout=False)
    hot = HotInputs(owner)
    got = []
    hot.subscribe(JointState, topic, lambda data: got.append(time.perf_counter_ns()), raw=True)
    spin = BackgroundSpin(named)
    src = Node(f'src_{layout}')
    pub = src.create_publisher(JointState, topic, CONTROL_QOS)
    wire = JointStateWire(NAMES, ('position', 'velocity', 'effort'))
    q = np.zeros(7)
    deadline = time.monotonic() + 10
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    out = []
    for k in range(n):
        data = wire.encode(k, q, q, q)
        t0 = time.perf_counter_ns()
        pub.publish(data)
        while len(got) <= k:
            hot.wait(1.0)
        out.append(got[k] - t0)
    spin.stop()
    hot.destroy()
    for node in {src, owner, named}:
        node.destroy_node()
    return np.array(out[n // 10:], dtype=float) * 1e-3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--messages', type=int, default=3000)
    ap.add_argument('--rounds', type=int, default=3)
    a = ap.parse_args()
    rclpy.init()
    res = {'helper': [], 'named': []}
    try:
        for r in range(a.rounds):
            for layout in ('helper', 'named') if r % 2 == 0 else ('named', 'helper'):
                res[layout].append(measure(layout, a.messages, f'hot_{layout}_{r}'))
    finally:
        rclpy.shutdown()
    print(f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]}; {a.rounds} rounds of {a.messages} messages, '
          'publish to callback [us]')
    for layout, runs in res.items():
        x = np.concatenate(runs)
        per = ', '.join(f'{np.median(r):.1f}' for r in runs)
        print(f'  {layout:6s}  p50 {np.median(x):6.1f}  p99 {np.percentile(x, 99):6.1f}   (p50 per round: {per})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
