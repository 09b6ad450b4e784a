"""Reproducer of the rare SIGSEGV at a node's stop (fixed by node_util.quiet_signals).

    PYTHONPATH=. .venv/bin/python tools/shutdown_race.py N K MODE

N stop cycles with K executors each; MODE 'none' (the old run_node order: executors
shut down right after the signal), 'join' (rclpy's signal thread joined first, the
core of the fix) or 'quiet' (node_util.quiet_signals itself; slow, ~2 s a cycle: it
leaves rclpy's handlers off, so each later signal waits for the spin's timeout).
Measured here (session 4): `250 2 none` died with SIGSEGV (exit 139) after 163
cycles; `250 2 join` ran all 250.

Amplifier of the race: the main thread waits in an executor; SIGINT; rclpy's signal
thread triggers that executor's SIGINT guard condition, which wakes the main thread
(on one core it preempts the signal thread mid-walk); the main thread gets
KeyboardInterrupt and destroys the executors (unregister = free the guard-condition
array, destroy the guard conditions) while the signal thread is still walking them.
mode 'quiet': robot_impedance.nodes.node_util.quiet_signals() first (the fix)."""
import os
import signal
import sys
import threading
import time
import rclpy
from rclpy.executors import SingleThreadedExecutor
N, K, MODE = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
if MODE == 'quiet':
    from robot_impedance.nodes.node_util import quiet_signals
for it in range(N):
    t0 = time.monotonic()
    if MODE == 'quiet':   # quiet_signals left SIG_IGN
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    rclpy.init(args=[])
    ctx = rclpy.get_default_context()
    exs = [SingleThreadedExecutor(context=ctx) for _ in range(K)]
    threading.Timer(0.005, os.kill, (os.getpid(), signal.SIGINT)).start()
    ki = False
    try:
        exs[0].spin_once(timeout_sec=2.0)
        time.sleep(0.05)
    except KeyboardInterrupt:
        ki = True
    if MODE == 'quiet':
        quiet_signals()
    elif MODE == 'join':   # the core of quiet_signals, re-installable in one process
        rclpy.signals.uninstall_signal_handlers()
    for e in exs:
        e.shutdown(timeout_sec=0)
    del exs, e
    t = time.monotonic()
    while ctx.ok() and time.monotonic() - t < 0.2:
        time.sleep(0.001)
    rclpy.try_shutdown()
    print('it', it, 'ki' if ki else 'no-ki', round(time.monotonic() - t0, 2), flush=True)
print('done', N, flush=True)
