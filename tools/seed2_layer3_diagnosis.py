#!/usr/bin/env python3
"""Why a head path has h < 0 under the seed-2 supervisor (docs/SEED2.md, layer 3, "the
finding"): per path of the seeded random head set (or the paper's head), with layer 3
on and off, over the ticks with some h_i < 0: the link of the smallest h, the phase
(protective stop, scaled, none), the row's state (robot_impedance.safety.barrier ROW_STATES),
the QP status, and the closest point's own speed toward the head split into its
null-space part −n̂ᵀ J_i Zᵀ N q̇ and its task part −n̂ᵀ J_i (q̇ − Zᵀ N q̇) (means over
those ticks, m/s; n̂ from the head to the point); and each contact tick (head sphere
inside a capsule) at which the closest point moved toward the head faster than
seed2_heads.TOWARD_SPEED, with the applied k_n + Δk_n, d_n + Δd_n.

    python tools/seed2_layer3_diagnosis.py paper 0 4 5 13     # one JSON line per path and layer-3 setting
"""
from __future__ import annotations

import collections
import json
import sys

import numpy as np


def diagnose(index, ssm: bool, seed: int = 0) -> dict:
    from robot_impedance.control.nullspace import null_basis, null_projector_terms
    from robot_impedance.experiments import seed2, seed2_heads
    from robot_impedance.model.dynamics import Dynamics
    from robot_impedance.safety.capsules import default_capsules
    from robot_impedance.safety.barrier import ROW_STATES, barrier
    from robot_impedance.safety.supervisor_core import supervisor_params
    from robot_impedance.sim.head_trajectory import load_yaml, random_head_path
    from robot_impedance.sim.scene import load_scene
    from robot_impedance.sim.simulator import Simulator
    sc = seed2._scenario(seed2.EXPERIMENTS['paper']['ns_qp'])
    if index == 'paper':
        traj, kind = load_yaml('seed2_paper'), 'paper'
    else:
        targets, a, b, duration = seed2._task_geometry()
        traj, info = random_head_path(seed, int(index), targets, a, b, duration=duration)
        kind = info['kind']
    tr = seed2.run_inprocess('ns_qp', 'paper', head=traj, supervisor={'ssm': ssm}, controller={'speed_scaling': ssm})
    scene = load_scene(sc['nodes']['sim_bridge']['scene'])
    sim = Simulator(scene)
    dyn = Dynamics(sim.desc)
    caps = default_capsules(sim.desc)
    bp = supervisor_params(seed2.node_params(sc)[1]).barrier
    names = [c.link for c in caps]
    phase = np.where(tr['stop'], 'stop', np.where(tr['scale'] < 1.0, 'scaled', 'none'))
    out = dict(index=index, kind=kind, ssm=ssm, h_min=float(np.nanmin(tr['h_min'])))
    rows, toward = [], []
    bad = np.flatnonzero(np.nanmin(tr['h'], axis=1) < 0.0)
    contact = np.flatnonzero(tr['distance'] - float(scene.head.radius) < 0.0)
    for k in sorted(set(bad.tolist()) | set(contact.tolist())):
        q, dq = tr['q'][k], tr['dq'][k]
        dyn.update(q, dq)
        bt = barrier(q, dq, dyn, caps, tr['head'][k], bp, head_vel=np.asarray(traj.velocity(tr['t'][k]), float))
        J = dyn.frame_jacobian(sim.desc.tool_frame, 'pose')
        ns = null_projector_terms(dyn.mass(), J, null_basis(J), dq)
        dq_ns = ns.Z.T @ (ns.N @ dq)
        for i, keep in ((int(np.argmin(bt.h)), k in set(bad.tolist())),
                        (int(np.argmin(bt.clearance)), k in set(contact.tolist()))):
            if not keep:
                continue
            n = bt.drho[i] / bt.dist[i]
            v_ns, v_task = float(-n @ (bt.J[i] @ dq_ns)), float(-n @ (bt.J[i] @ (dq - dq_ns)))
            if i == int(np.argmin(bt.h)) and k in set(bad.tolist()):
                rows.append((names[i], str(phase[k]), v_ns, v_task, ROW_STATES.get(int(tr['row_state'][k][i]), '?'),
                             str(tr['status'][k])))
            if k in set(contact.tolist()) and v_ns + v_task > seed2_heads.TOWARD_SPEED:
                toward.append(dict(t=round(float(tr['t'][k]), 3), link=names[i], phase=str(phase[k]),
                                   v_ns=round(v_ns, 4), v_task=round(v_task, 4), k_n=float(tr['k_n'][k]),
                                   d_n=float(tr['d_n'][k])))
            break
    out['h_negative_ticks'] = len(rows)
    if rows:
        for j, key in enumerate(('link', 'phase')):
            out[f'by_{key}'] = dict(collections.Counter(r[j] for r in rows))
        out['by_row_state'] = dict(collections.Counter(r[4] for r in rows))
        out['by_status'] = dict(collections.Counter(r[5] for r in rows))
        out['toward_ns_mean'] = float(np.mean([r[2] for r in rows]))
        out['toward_task_mean'] = float(np.mean([r[3] for r in rows]))
    out['contact_toward_ticks'] = len(toward)
    out['contact_toward_first'] = toward[:3]
    return out


def main(argv) -> int:
    for a in argv or ['paper']:
        for ssm in (False, True):
            print(json.dumps(diagnose(a if a == 'paper' else int(a), ssm)), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
