"""The supervisor's step with the relaxed QP and layer 3 (issue 15: ≤ 100 µs p99).

    python -m robot_impedance.bench.ssm [--paths 3] [--duration S]

Runs the paper's task in process with layer 3 on (seed2.run_inprocess, as
config/scenarios/seed2_paper_ns_qp_ssm.yaml) for the paper's head and the first
``--paths`` paths of the random head set (relaxed QPs, scaling and protective stops
occur in them), timing per tick ssm.SeparationLayer.step and SafetySupervisor.step
(wall: perf_counter; CPU: thread time) and their sum, the supervisor's compute of
the issue's goal. Prints the statistics (µs) as JSON.
"""
from __future__ import annotations

import argparse
import json

import numpy as np


def _stats(ns) -> dict:
    a = np.asarray(ns, dtype=float) / 1e3
    return {'n': int(a.size), 'p50': float(np.percentile(a, 50)), 'p90': float(np.percentile(a, 90)),
            'p99': float(np.percentile(a, 99)), 'max': float(a.max())}


def run(paths: int = 3, duration: float | None = None) -> dict:
    from robot_impedance.experiments import seed2
    from robot_impedance.sim.head_trajectory import random_head_path
    T = {}
    heads = [None]
    if paths:
        targets, a, b, dur = seed2._task_geometry()
        heads += [random_head_path(seed2.HEADS_SEED, i, targets, a, b, duration=dur)[0] for i in range(paths)]
    for h in heads:
        seed2.run_inprocess('ns_qp', 'paper', head=h, supervisor={'ssm': True}, controller={'speed_scaling': True},
                            duration=duration, timings=T)
    wall = np.asarray(T['layer3_ns']) + np.asarray(T['step_ns'])
    cpu = np.asarray(T['layer3_cpu_ns']) + np.asarray(T['step_cpu_ns'])
    st = np.asarray(T['status'])
    out = {'ticks': int(wall.size), 'statuses': {k: int((st == k).sum()) for k in sorted(set(st.tolist()))},
           'layer3_plus_step_wall_us': _stats(wall), 'layer3_plus_step_cpu_us': _stats(cpu),
           'layer3_wall_us': _stats(T['layer3_ns']), 'step_wall_us': _stats(T['step_ns'])}
    rel = st == 'relaxed'
    if rel.any():
        out['relaxed_ticks_layer3_plus_step_wall_us'] = _stats(wall[rel])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m robot_impedance.bench.ssm', description=__doc__.split('\n')[0])
    ap.add_argument('--paths', type=int, default=3)
    ap.add_argument('--duration', type=float)
    a = ap.parse_args(argv)
    print(json.dumps(run(a.paths, a.duration), indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
