"""Seed 2's seeded random head set on the paper's task: one independent in-process run per
head path (`run_one`, head_trajectory.random_head_path), its table, and the command

    python -m robot_impedance.experiments.seed2 heads [--n 200] [--seed 0] [--workers 1]
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from robot_impedance.sim.scene import load_scene
from robot_impedance.sim.simulator import Simulator
from robot_impedance.safety.capsules import default_capsules
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.experiments.seed2 import (
    EXPERIMENTS, HEADS_N, HEADS_SEED, _scenario, _task_geometry, node_params, run_inprocess)

__all__ = ['run_one', 'heads_table', 'heads_main', 'HAND_REACH', 'TOWARD_SPEED']

HAND_REACH = 0.3    # [m] a head path closer than this to the hand's path A-B is within the hand's reach
TOWARD_SPEED = 0.05  # [m/s] a contact counts against the robot when its closest point moved toward the head faster


_NS_CACHE = {}


def _unsupervised_error():
    """Task error of the paper task without any supervisor (variant ns): the head does
    not touch the simulated arm (the scene's head does not collide), so one run serves
    every head path."""
    if 'e' not in _NS_CACHE:
        tr = run_inprocess('ns', 'paper')
        _NS_CACHE['e'], _NS_CACHE['t'] = tr['e'], tr['t']
    return _NS_CACHE['t'], _NS_CACHE['e']


def run_one(params) -> dict:
    """One head path of the random set on the paper's task, supervised, in process;
    independent of every other run (no shared state but a cached unsupervised run), so
    runs may go in parallel. `params`: an int (the path index, seed HEADS_SEED) or a
    dict with 'index' and optionally 'seed', 'ssm' (layer 3 on: the supervisor's ssm and
    the controller's speed_scaling, as config/scenarios/seed2_paper_ns_qp_ssm.yaml;
    default True), 'variant' ('ns_qp', or 'ns' for the unsupervised compare), 'duration'
    (simulated seconds, default the scenario's), 'prediction' (the supervisor mode, default
    the scenario's: synchronous; predictive runs without layer 3). Returns a flat dict: the
    path's description, h_min, the
    smallest clearance of the head sphere (the scene's radius) from the capsules [m],
    shutdowns (and those entered while every h ≥ recover_margin), relaxed ticks,
    protective stops and scaled ticks (layer 3), contact ticks (clearance < 0),
    contact ticks while the robot's closest point moved toward the head faster than
    TOWARD_SPEED, the task-error difference to the unsupervised run on the ticks with
    neither a stop nor a scaling, and whether the head stays out of the hand's reach
    and approaches no faster than 0.5 m/s (the issue's h ≥ 0 class)."""
    from robot_impedance.sim.head_trajectory import random_head_path
    p = {'index': int(params)} if not isinstance(params, dict) else dict(params)
    seed, idx, variant = int(p.get('seed', HEADS_SEED)), int(p['index']), p.get('variant', 'ns_qp')
    on = bool(p.get('ssm', p.get('prediction') != 'predictive')) and variant == 'ns_qp'
    targets, a, b, duration = _task_geometry()
    traj, info = random_head_path(seed, idx, targets, a, b, duration=duration)
    sc = _scenario(EXPERIMENTS['paper'][variant])
    r_head = float(load_scene(sc['nodes']['sim_bridge']['scene']).head.radius)
    tr = run_inprocess(variant, 'paper', head=traj, supervisor={'ssm': on} if variant == 'ns_qp' else None,
                       controller={'speed_scaling': on} if variant == 'ns_qp' else None, duration=p.get('duration'),
                       prediction=p.get('prediction'))
    d = tr['distance'] - r_head
    contact = d < 0.0
    toward = 0
    if contact.any():
        # The robot's closest point's own speed toward the head (the head's motion left
        # out): −n̂ᵀ J q̇ of the link with the smallest clearance, n̂ from the head to it.
        from robot_impedance.safety.barrier import barrier
        sim = Simulator(load_scene(sc['nodes']['sim_bridge']['scene']))
        dyn = Dynamics(sim.desc)
        caps = default_capsules(sim.desc)
        from robot_impedance.safety.supervisor_core import supervisor_params
        bp = supervisor_params(node_params(sc)[1]).barrier
        for k in np.flatnonzero(contact):
            dyn.update(tr['q'][k], tr['dq'][k])
            bt = barrier(tr['q'][k], tr['dq'][k], dyn, caps, tr['head'][k], bp)
            i = int(np.argmin(bt.clearance))
            toward += int(-bt.ddot[i] > TOWARD_SPEED)
    # Out of the hand's reach: the whole head path (centre) stays farther than HAND_REACH
    # from the hand's path A-B.
    ab = b - a
    P = np.asarray(tr['head'])
    s_ab = np.clip((P - a) @ ab / float(ab @ ab), 0.0, 1.0)
    hand_reach = float(np.linalg.norm(P - (a + s_ab[:, None] * ab), axis=1).min())
    h = tr['h_min'][np.isfinite(tr['h_min'])]
    sd = tr['shutdown']
    entered = np.flatnonzero(sd & ~np.concatenate(([False], sd[:-1])))
    margin = node_params(sc)[1]['recover_margin']
    # The task error against the unsupervised run's at the same point of the task (its
    # error at the task time τ), on the ticks with neither a stop nor a scaling.
    t_ns, e_ns = _unsupervised_error()
    if 'scale' not in tr:          # the predictive loop has no layer 3: never scaled, τ = t
        tr = {**tr, 'scale': np.ones(len(tr['t'])), 'stop': np.zeros(len(tr['t']), dtype=bool),
              'task_time': np.asarray(tr['t'], dtype=float), 'protective_stops': 0}
    free = (tr['scale'] == 1.0) & ~tr['stop'] & (tr['task_time'] <= t_ns[-1])
    e_at = np.stack([np.interp(tr['task_time'][free], t_ns, e_ns[:, j]) for j in range(3)], axis=1)
    de = np.linalg.norm(tr['e'][free, :3] - e_at, axis=1)
    return dict(seed=seed, **{k: v for k, v in info.items() if k not in ('start', 'end')}, variant=variant, ssm=on,
                prediction=p.get('prediction') or 'synchronous',
                h_min=float(h.min()), h_nonneg=bool(h.min() >= 0.0), clearance_min_m=float(np.nanmin(d)),
                shutdowns=int(tr['shutdowns']), shutdown_ticks=int(np.sum(sd)),
                shutdowns_above_margin=int(sum(tr['h_min'][k] >= margin for k in entered)),
                relaxed_ticks=int(np.sum(tr['relaxed'])), unmovable_ticks=int(np.sum(tr['unmovable'])),
                protective_stops=int(tr['protective_stops']) if on else 0,
                stop_ticks=int(np.sum(tr['stop'])) if on else 0,
                scaled_ticks=int(np.sum((tr['scale'] < 1.0) & ~tr['stop'])) if on else 0,
                contact_ticks=int(contact.sum()), contact_toward_ticks=toward,
                slow_and_out_of_reach=bool(info['speed'] <= 0.5 and hand_reach > HAND_REACH),
                head_to_hand_path_min_m=hand_reach,
                task_error_vs_unsupervised_mm=1e3 * float(de.max()) if de.size else 0.0,
                pos_error_max_mm=1e3 * float(np.linalg.norm(tr['e'][:, :3], axis=1).max()))


def heads_table(results) -> list[str]:
    """Markdown table of run_one results, overall and per kind."""
    rows = [('all', results)] + [(k, [r for r in results if r['kind'] == k])
                                 for k in sorted({r['kind'] for r in results})]
    rows.append(('slow, out of reach', [r for r in results if r['slow_and_out_of_reach']]))
    out = ['| paths | n | h ≥ 0 throughout | min clearance [m] | protective stops | shutdowns (above margin) | '
           'paths with contact | contacts while the robot moved toward the head | task error vs unsupervised, '
           'unscaled ticks [mm] |', '|---|---|---|---|---|---|---|---|---|']
    for name, rs in rows:
        if not rs:
            continue
        out.append(f"| {name} | {len(rs)} | {np.mean([r['h_nonneg'] for r in rs]):.2f} | "
                   f"{min(r['clearance_min_m'] for r in rs):.3f} | {sum(r['protective_stops'] for r in rs)} | "
                   f"{sum(r['shutdowns'] for r in rs)} ({sum(r['shutdowns_above_margin'] for r in rs)}) | "
                   f"{sum(r['contact_ticks'] > 0 for r in rs)} | {sum(r['contact_toward_ticks'] > 0 for r in rs)} | "
                   f"{max(r['task_error_vs_unsupervised_mm'] for r in rs):.3g} |")
    return out


def heads_main(argv) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog='seed2 heads', description='the random head set on the paper task')
    ap.add_argument('--n', type=int, default=HEADS_N)
    ap.add_argument('--seed', type=int, default=HEADS_SEED)
    ap.add_argument('--workers', type=int, default=1)
    ap.add_argument('--out', type=Path)
    ap.add_argument('--no-ssm', action='store_true', help='layer 3 off (the supervisor\'s QP alone)')
    a = ap.parse_args(argv)
    params = [dict(seed=a.seed, index=i, ssm=not a.no_ssm) for i in range(a.n)]
    rows = None
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        rows = open(a.out / 'heads.jsonl', 'w')   # one row per finished path, as it finishes (in order)
    results = []
    if a.workers > 1:
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(a.workers) as ex:
            it = ex.map(run_one, params)
            for r in it:
                results.append(r)
                if rows:
                    rows.write(json.dumps(r) + '\n')
                    rows.flush()
    else:
        for x in params:
            results.append(run_one(x))
            if rows:
                rows.write(json.dumps(results[-1]) + '\n')
                rows.flush()
    if rows:
        rows.close()
    lines = heads_table(results)
    print('\n'.join(lines))
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / 'heads.json').write_text(json.dumps(results, indent=2))
        (a.out / 'heads.md').write_text('\n'.join(lines) + '\n')
    return 0
