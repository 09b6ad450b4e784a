"""Benchmark part 4 and the scenarios: which run, at which rate, the richest; the
in-process closed loop."""
from __future__ import annotations

import math
import time

import numpy as np

from robot_impedance.nodes.procs import EXECUTABLES
from robot_impedance.bench.common import PAPER_RATE_HZ
from robot_impedance.bench.compute import seed2_loop


def scenario_names() -> list[str]:
    """The scenarios of config/scenarios whose nodes all have an executable."""
    from robot_impedance.model.resources import config_dir
    from robot_impedance.experiments.scenario import load_scenario
    names = []
    for path in sorted((config_dir() / 'scenarios').glob('*.yaml')):
        try:
            sc = load_scenario(str(path))
        except Exception:  # noqa: BLE001 - a broken scenario is not benchmarked
            continue
        if all(n in EXECUTABLES for n in sc['nodes']):
            names.append(path.stem)
    return names


def scenario_rate(name: str) -> dict:
    """A scenario's robot, its control rate (the sim_bridge's control_period, else its
    scene's), the paper's rate for that robot, and its hops per tick (messages on the
    lockstep critical path: simulator -> [observer ->] [supervisor ->] controller ->
    simulator)."""
    from robot_impedance.sim.scene import load_scene

    from robot_impedance.experiments.scenario import load_scenario
    nodes = load_scenario(name)['nodes']
    sim = nodes.get('sim_bridge') or {}
    scene = load_scene(sim.get('scene'), **({'robot': sim['robot']} if sim.get('robot') else {}))
    period = float(sim.get('control_period') or scene.control_period)
    robot = scene.robot
    hops = 2 + ('torque_observer' in nodes) + ('scbf_supervisor' in nodes)
    return {'robot': robot, 'rate_hz': int(round(1.0 / period)), 'paper_rate_hz': PAPER_RATE_HZ.get(robot),
            'hops': hops}


_NULLSPACE_WEIGHT = {'scbf': 2, 'compliance': 1}
_LAW_WEIGHT = {'momentum_observer': 4, 'task_observer': 3, 'nullspace_impedance': 2, 'gravity_compensation': 1}


def richest_scenario(names=None) -> str:
    """The scenario with the most node processes (then the heaviest controller) among ``names``."""
    from robot_impedance.experiments.scenario import load_scenario
    names = list(names) if names is not None else scenario_names()

    def key(name):
        sc = load_scenario(name)
        ctl = sc['nodes'].get('impedance_controller') or {}
        law = ctl.get('law', 'gravity_compensation')
        # Most processes first; then a controller that applies the supervisor's gains
        # (seed 2's nullspace: scbf); then the heaviest seed-1 law.
        return (len(sc['nodes']) + (1 if sc.get('record') else 0), _NULLSPACE_WEIGHT.get(ctl.get('nullspace'), 0),
                _LAW_WEIGHT.get(law, 0))
    return max(names, key=key)


def inprocess_benchmark(names, seconds: float = 5.0, rate_hz: int | None = None) -> dict:
    """robot_impedance.experiments.closed_loop for each scenario at ``rate_hz`` (default: the
    scenario's own rate, its robot's): steps per second (setup excluded: the wall
    time of a one-tick run is subtracted)."""
    from robot_impedance.sim.scene import load_scene

    from robot_impedance.experiments.closed_loop import run_closed_loop
    from robot_impedance.nodes.controller_node import PARAMS
    from robot_impedance.experiments.scenario import load_scenario
    out = {}
    fixed_rate = rate_hz
    for name in names:
        sc = load_scenario(name)
        nodes = sc['nodes']
        rate_hz = fixed_rate or scenario_rate(name)['rate_hz']
        if 'scbf_supervisor' in nodes:
            # Seed 2: the loop with the supervisor and the head (closed_loop has neither).
            try:
                seed2_loop(name, 0.0, timed=False, control_period=1.0 / rate_hz)
                r = seed2_loop(name, seconds, timed=False, control_period=1.0 / rate_hz)
            except Exception as e:  # noqa: BLE001
                out[name] = {'available': False, 'reason': f'{type(e).__name__}: {e}', 'rtf': math.nan}
                continue
            loop = max(r['wall_s'], 1e-9)
            out[name] = {'law': (nodes.get('impedance_controller') or {}).get('law'), 'observer': False,
                         'supervisor': True, 'rate_hz': rate_hz, 'sim_seconds': seconds, 'steps': r['steps'],
                         'wall_s': round(r['wall_s'] + r['setup_s'], 3), 'setup_s': round(r['setup_s'], 3),
                         'steps_per_s': round(r['steps'] / loop, 1), 'rtf': round(r['steps'] / rate_hz / loop, 3)}
            continue
        p = {s.name: s.default for s in PARAMS}
        p.update(nodes.get('impedance_controller') or {})
        obs = nodes.get('torque_observer')
        k_i = np.asarray(obs.get('K_I', 8.0), dtype=float) if obs is not None else None
        sim_p = nodes['sim_bridge']
        scene = load_scene(sim_p.get('scene'), control_period=1.0 / rate_hz)
        if 'robot' in sim_p and sim_p['robot']:
            scene = load_scene(sim_p.get('scene'), control_period=1.0 / rate_hz, robot=sim_p['robot'])
        law = p['law'] if 'impedance_controller' in nodes else 'zero'
        t0 = time.perf_counter()
        run_closed_loop(scene, law, p, observer_gain=k_i, duration=0.0)
        setup = time.perf_counter() - t0
        t0 = time.perf_counter()
        tr = run_closed_loop(scene, law, p, observer_gain=k_i, duration=seconds)
        wall = time.perf_counter() - t0
        steps = len(tr.t) - 1
        loop = max(wall - setup, 1e-9)
        out[name] = {'law': law, 'observer': k_i is not None, 'rate_hz': rate_hz, 'sim_seconds': seconds,
                     'steps': steps, 'wall_s': round(wall, 3), 'setup_s': round(setup, 3),
                     'steps_per_s': round(steps / loop, 1), 'rtf': round(steps / rate_hz / loop, 3)}
    return out
