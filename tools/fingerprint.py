#!/usr/bin/env python3
"""A SHA-256 over what every scenario computes: q, q̇, τ_cmd and τ_ext of each
scenario's in-process run (config/scenarios/*.yaml), and optionally of one lockstep
run through ROS. Two code versions that give the same digests give the same numbers,
bit for bit, on this machine (refactoring check; not a cross-machine reference).

    python tools/fingerprint.py                 # every scenario in process
    python tools/fingerprint.py --ros seed1_case1   # and one lockstep ROS run
    python tools/fingerprint.py --only seed1_case1 gravity_panda

Prints one line per scenario (name, digest) and the digest over all of them.
"""
from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
from pathlib import Path

import numpy as np


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _closed_loop(name: str) -> str:
    """A scenario without a supervisor: the in-process closed loop the benchmark
    and the experiments drive (robot_impedance.experiments.closed_loop)."""
    from robot_impedance.experiments.closed_loop import run_closed_loop
    from robot_impedance.nodes.controller_node import PARAMS
    from robot_impedance.experiments.scenario import load_scenario
    from robot_impedance.sim.scene import load_scene
    nodes = load_scenario(name)['nodes']
    p = {s.name: s.default for s in PARAMS}
    p.update(nodes.get('impedance_controller') or {})
    obs = nodes.get('torque_observer')
    k_i = np.asarray(obs.get('K_I', 8.0), dtype=float) if obs is not None else None
    sim_p = nodes['sim_bridge']
    kw = {'robot': sim_p['robot']} if sim_p.get('robot') else {}
    if sim_p.get('control_period'):
        kw['control_period'] = float(sim_p['control_period'])
    scene = load_scene(sim_p.get('scene'), **kw)
    law = p['law'] if 'impedance_controller' in nodes else 'zero'
    tr = run_closed_loop(scene, law, p, observer_gain=k_i)
    return _digest(tr.t, tr.q, tr.dq, tr.tau_cmd, tr.tau_ext)


def _seed1(name: str) -> str:
    from robot_impedance.experiments import seed1
    case = {v: k for k, v in seed1.CASES.items()}[name]
    tr, _ = seed1.run_inprocess(case)
    return _digest(tr.t, tr.q, tr.dq, tr.tau_cmd, tr.tau_ext)


def _seed2(name: str) -> str:
    """A seed-2 scenario through seed2.run_inprocess: one of its experiments' own, or
    another on the same scene and law (e.g. with layer 3 on), its node parameters
    given over that one's."""
    from robot_impedance.experiments import seed2
    from robot_impedance.experiments.scenario import load_scenario
    nodes = load_scenario(name)['nodes']
    kw, fallback = None, None
    for experiment, variants in seed2.EXPERIMENTS.items():
        for variant, scenario in variants.items():
            if scenario == name:
                kw = dict(variant=variant, experiment=experiment)
            other = load_scenario(scenario)['nodes']
            if fallback is None and all(other[n].get(k) == nodes[n].get(k) for n, k in (
                    ('sim_bridge', 'scene'), ('impedance_controller', 'law'), ('impedance_controller', 'nullspace'))):
                fallback = dict(variant=variant, experiment=experiment, supervisor=nodes.get('scbf_supervisor'),
                                controller=nodes.get('impedance_controller'))
    tr = seed2.run_inprocess(**(kw or fallback))
    return _digest(tr['t'], tr['q'], tr['dq'], tr['tau_cmd'], tr['k_n'], tr['d_n'], tr['h_min'])


def inprocess(name: str) -> str:
    from robot_impedance.experiments import seed1
    from robot_impedance.experiments.scenario import load_scenario
    if name in seed1.CASES.values():
        return _seed1(name)
    if 'scbf_supervisor' in load_scenario(name)['nodes']:
        return _seed2(name)
    return _closed_loop(name)


def through_ros(name: str) -> str:
    """One lockstep run through the ROS graph: joint states and torque commands from
    its bag (sim time stamps)."""
    from robot_impedance.io.bag import joint_state_series, read_bag
    from robot_impedance.experiments.scenario import run
    with tempfile.TemporaryDirectory() as tmp:
        run(name, out=Path(tmp), mode='lockstep', report=False, quiet=True)
        data = read_bag(Path(tmp) / 'bag', topics=['/joint_states', '/joint_torque_command'])
        js = _last_per_stamp(joint_state_series(data['/joint_states'], strict=False))
        cmd = _last_per_stamp(joint_state_series(data['/joint_torque_command'], strict=False))
        return _digest(js[0], js[1].position[js[2]], js[1].velocity[js[2]], cmd[0], cmd[1].effort[cmd[2]])


def _last_per_stamp(series):
    """Lockstep re-sends repeat a stamp (how many depends on timing): keep the last."""
    stamps = np.asarray(series.stamp_ns)
    rev = stamps[::-1]
    _, first_in_rev = np.unique(rev, return_index=True)
    idx = np.sort(len(stamps) - 1 - first_in_rev)
    return stamps[idx].astype(np.float64), series, idx


def main(argv=None) -> int:
    from robot_impedance.model.resources import config_dir
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--only', nargs='*', help='these scenarios only')
    ap.add_argument('--ros', metavar='SCENARIO', help='also one lockstep run through ROS')
    a = ap.parse_args(argv)
    names = a.only or sorted(p.stem for p in (config_dir() / 'scenarios').glob('*.yaml'))
    total = hashlib.sha256()
    for name in names:
        d = inprocess(name)
        total.update(d.encode())
        print(f'{name:28s} {d}', flush=True)
    if a.ros:
        d = through_ros(a.ros)
        total.update(d.encode())
        print(f'{"ros:" + a.ros:28s} {d}', flush=True)
    print(f'{"all":28s} {total.hexdigest()}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
