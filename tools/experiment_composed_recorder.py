"""Experiment (session 4, issue 6): a scenario in lockstep with the recorder in the
composed process too (its own rclpy context, its batch loop in a thread).

    PYTHONPATH=. .venv/bin/python tools/experiment_composed_recorder.py SCENARIO OUT_DIR SECONDS

Prints the simulator's state-to-command latency and the wall time including start-up;
two runs of different lengths give the stepping real-time factor as
(s2 - s1) / (wall2 - wall1). Measured: gravity_panda 2 s / 12 s -> 10 / (8.69 - 2.48)
= 1.61x (separate processes 1.61x, composed without the recorder 1.86x), latency p50
362 us; seed1_case3 (500 Hz) 1.65x (separate 1.83x). Not a supported mode: the
composed recorder is not drained on a signal.
"""
import sys
import threading
import time
import json
from pathlib import Path
import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions
from robot_impedance.nodes import compose
from robot_impedance.nodes import recorder
from robot_impedance.experiments.scenario import load_scenario, _node_params
from robot_impedance.nodes.procs import write_params_file
name = sys.argv[1]
out = Path(sys.argv[2])
out.mkdir(parents=True, exist_ok=True)
sc = load_scenario(name)
params = _node_params(sc, out, 'lockstep', float(sys.argv[3]))
params['sim_bridge']['status_period'] = 0.1
files = [write_params_file(out / f'{e}.yaml', e, params[e]) for e in params]
args = ['x', '--ros-args'] + sum([['--params-file', str(f)] for f in files], [])
ctx = Context()
rclpy.init(args=args, context=ctx, signal_handler_options=SignalHandlerOptions.NO)
stop = threading.Event()
rec = recorder.Recorder(context=ctx, stop_event=stop)
th = threading.Thread(target=rec.run_batches, args=(stop,), daemon=True)
th.start()
time.sleep(1.0)
nodes = [e for e in ('scbf_supervisor', 'torque_observer', 'head_pose_publisher',
                     'impedance_controller', 'sim_bridge') if e in params]
t0 = time.monotonic()
code = compose.run_composed(nodes, args=args)
wall = time.monotonic() - t0
stop.set()
th.join(5)
counts = rec.close()
rec.destroy_node()
rclpy.try_shutdown(context=ctx)
st = json.loads((out / 'sim_summary.json').read_text())
print(name, 'code', code, 'lat p50', st['latency_p50_us'], 'p99', st['latency_p99_us'],
      'periods', st['periods'], 'wall incl. start', round(wall, 2), 'counts', counts)
