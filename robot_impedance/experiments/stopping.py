"""The robot's stopping time T_s and distance S_s for layer 3's protective separation
distance (safety/ssm.py), measured in simulation.

    python -m robot_impedance.experiments.stopping [--robot panda]
"""
from __future__ import annotations

import math

import numpy as np


def measure_stopping(robot: str = 'panda', *, stop_times=(1.6, 2.0, 2.25, 2.6, 5.6, 6.25), duration_after=1.0,
                     speed_tol=0.01) -> dict:
    """Stopping time T_s and distance S_s of the seed-2 task (config/scenarios/
    seed2_paper_ns_qp.yaml, the head far away) in simulation: for each stop instant, the
    protective stop (s = 0) commanded from that tick on, in process with the controller's
    law, command limits and the simulator. T_s: until every capsule end point moves slower
    than speed_tol [m/s]; S_s: the largest path length any of them travels meanwhile.
    Returns the worst over the stop instants and each run's figures."""
    from robot_impedance.experiments import seed2
    runs = []
    for t_stop in stop_times:
        tr = seed2.run_inprocess('ns_qp', 'paper', stop_at=t_stop, duration=t_stop + duration_after,
                                 head=_far_head())
        t, pts = tr['t'], tr['capsule_points']
        k0 = int(np.searchsorted(t, t_stop - 1e-9))
        v = np.linalg.norm(np.diff(pts, axis=0), axis=2) / np.diff(t)[:, None]   # (N-1, points)
        moving = np.flatnonzero(v[k0:].max(axis=1) >= speed_tol)
        k_end = k0 + (int(moving[-1]) + 1 if len(moving) else 0)
        seg = np.linalg.norm(np.diff(pts[k0:k_end + 1], axis=0), axis=2).sum(axis=0) if k_end > k0 else np.zeros(1)
        runs.append(dict(t_stop=float(t_stop), T_s=float(t[min(k_end, len(t) - 1)] - t[k0]), S_s=float(seg.max()),
                         speed_at_stop=float(v[max(k0 - 1, 0)].max())))
    return dict(robot=robot, T_s=max(r['T_s'] for r in runs), S_s=max(r['S_s'] for r in runs), runs=runs,
                speed_tol=speed_tol)


def _far_head():
    from robot_impedance.sim.head_trajectory import HeadTrajectory
    return HeadTrajectory([0.0, 100.0], np.array([[-2.0, 2.0, 2.0], [-2.0, 2.0, 2.0]]), interpolation='linear')


def main(argv=None) -> int:
    """python -m robot_impedance.experiments.stopping [--robot panda]: prints T_s, S_s
    (YAML) for config/robots/<robot>.yaml."""
    import argparse
    import json
    ap = argparse.ArgumentParser(prog='python -m robot_impedance.experiments.stopping')
    ap.add_argument('--robot', default='panda')
    a = ap.parse_args(argv)
    r = measure_stopping(a.robot)
    print(json.dumps(r, indent=2))
    print(
        f'scbf_supervisor:\n  ssm_T_s: {math.ceil(r["T_s"] * 1000) / 1000}\n'
        f'  ssm_S_s: {math.ceil(r["S_s"] * 1000) / 1000}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
