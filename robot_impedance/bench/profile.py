"""``benchmark --profile``: one lockstep scenario with every node under cProfile."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from robot_impedance.bench.compute import seed2_loop
from robot_impedance.bench.graphs import GraphMonitor, _variant


def _profiled_node_process(prof_dir: Path):
    """A NodeProcess whose command line runs the node's module under cProfile."""
    from robot_impedance.nodes.procs import NodeProcess

    class ProfiledNodeProcess(NodeProcess):
        def __init__(self, executable, **kw):
            super().__init__(executable, **kw)
            i = self.cmd.index('-m')
            self.cmd[i:i] = ['-m', 'cProfile', '-o', str(prof_dir / f'{executable}.prof')]
    return ProfiledNodeProcess


# (category, substrings of the pstats label); the first match wins. Pinocchio's
# Boost.Python functions are invisible to cProfile: their time is the own time of
# their Python caller (dynamics.py).
_CATEGORIES = (
    ('startup (imports)', ('<frozen importlib', 'marshal.loads', '_imp.create_dynamic', '_imp.exec_dynamic')),
    ('waiting (wait set / executor)', ('_rclpy_pybind11.wait>', 'spin_once', "method 'acquire' of")),
    ('publish (serialise + rmw)', ('_rclpy_pybind11.publish>', 'publish')),
    ('take (rmw + deserialise)', ('take_message',)),
    ('MuJoCo', ('mujoco', 'simulator.py')),
    ('Pinocchio (dynamics.py)', ('dynamics.py',)),
    ('numpy', ('/numpy/', "of 'numpy.", 'numpy.')),
    ('message conversion (msgconv)', ('msgconv.py',)),
    ('laws / observers / supervisor (own Python)', ('/robot_impedance/control/', '/robot_impedance/safety/',
                                                    '/robot_impedance/kernels/')),
    ('YAML', ('/yaml/',)),
    ('sleep', ('time.sleep',)),
)


def _categorise(prof_path: Path, top: int = 15) -> dict:
    import pstats
    st = pstats.Stats(str(prof_path))
    cats = {name: 0.0 for name, _ in _CATEGORIES}
    cats['other Python'] = 0.0
    funcs = []
    for (file, line, fn), (cc, nc, tt, ct, callers) in st.stats.items():
        label = f'{file}:{line}({fn})' if file != '~' else fn
        funcs.append((tt, ct, nc, label))
        for name, keys in _CATEGORIES:
            if any(k in label for k in keys):
                cats[name] += tt
                break
        else:
            cats['other Python'] += tt
    total = sum(cats.values())
    funcs.sort(reverse=True)
    return {'total_s': round(total, 3), 'running_s': round(total - cats['startup (imports)'], 3),
            'categories_s': {k: round(v, 3) for k, v in cats.items()},
            'top_tottime': [{'tottime_s': round(tt, 4), 'cumtime_s': round(ct, 4), 'calls': nc, 'function': lbl}
                            for tt, ct, nc, lbl in funcs[:top]]}


def profile_lockstep(name: str, seconds: float, rate_hz: int, folder: Path, domain_id: int | None,
                     say=print) -> dict:
    """One lockstep run of ``name`` with every node process under cProfile (main
    thread: the control loop), plus the in-process loop under cProfile. Returns the
    time per category and the top functions of each node."""
    import cProfile

    from robot_impedance.experiments import scenario as scenario_mod
    from robot_impedance.experiments.closed_loop import run_closed_loop
    prof_dir = folder / 'profile'
    prof_dir.mkdir(parents=True, exist_ok=True)
    path = _variant(name, rate_hz, folder / 'scenarios', 'profile')
    if domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    orig = scenario_mod.NodeProcess
    scenario_mod.NodeProcess = _profiled_node_process(prof_dir)
    say(f'  profiling {name} lockstep at {rate_hz} Hz for {seconds:g} s (every node under cProfile) ...')
    mon = GraphMonitor()
    try:
        summary = scenario_mod.run(str(path), out=folder / f'{name}_profile_{rate_hz}hz', mode='lockstep',
                                   duration=seconds, domain_id=domain_id, report=False, quiet=True)
    finally:
        scenario_mod.NodeProcess = orig
        mon.stop()
    periods = int(summary.get('sim_status', {}).get('periods', 0) or 0)
    out = {'scenario': name, 'rate_hz': rate_hz, 'sim_seconds': seconds, 'periods': periods,
           'wall_time_s': summary.get('wall_time_s'), 'stepping': mon.rtf(),
           'fault': summary.get('sim_status', {}).get('fault', ''), 'nodes': {}}
    for p in sorted(prof_dir.glob('*.prof')):
        out['nodes'][p.stem] = _categorise(p)
        (prof_dir / f'{p.stem}.txt').write_text(_pstats_text(p))
    # The in-process loop, same scenario and rate.
    from robot_impedance.sim.scene import load_scene

    from robot_impedance.nodes.controller_node import PARAMS
    from robot_impedance.experiments.scenario import load_scenario
    sc = load_scenario(name)
    p = {s.name: s.default for s in PARAMS}
    p.update(sc['nodes'].get('impedance_controller') or {})
    obs = sc['nodes'].get('torque_observer')
    k_i = np.asarray(obs.get('K_I', 8.0), dtype=float) if obs is not None else None
    scene = load_scene(sc['nodes']['sim_bridge'].get('scene'), control_period=1.0 / rate_hz)
    pr = cProfile.Profile()
    if 'scbf_supervisor' in sc['nodes']:  # seed 2: the loop with the supervisor and the head
        pr.enable()
        seed2_loop(name, seconds, timed=False, control_period=1.0 / rate_hz)
    else:
        pr.enable()
        run_closed_loop(scene, p['law'], p, observer_gain=k_i, duration=seconds)
    pr.disable()
    pr.dump_stats(str(prof_dir / 'inprocess.prof'))
    out['nodes']['inprocess'] = _categorise(prof_dir / 'inprocess.prof')
    (prof_dir / 'inprocess.txt').write_text(_pstats_text(prof_dir / 'inprocess.prof'))
    out['prof_dir'] = str(prof_dir)
    return out


def _pstats_text(path: Path) -> str:
    import io
    import pstats
    buf = io.StringIO()
    st = pstats.Stats(str(path), stream=buf)
    st.sort_stats('tottime').print_stats(30)
    st.sort_stats('cumulative').print_stats(30)
    return buf.getvalue()


def format_profile(prof: dict) -> str:
    st = prof.get('stepping') or {}
    wall_tick = (1e6 * st['stepping_wall_s'] / max(1, prof['periods'])) if st.get('stepping_wall_s') else None
    L = [f'Profile: {prof["scenario"]} lockstep at {prof["rate_hz"]} Hz, {prof["sim_seconds"]:g} s simulated, '
         f'{prof["periods"]} periods' + (f', {wall_tick:.0f} us wall per tick under the profiler '
                                         f'(real-time factor {st.get("rtf")})' if wall_tick else ''),
         '(cProfile, main thread of each process. The profiler inflates Python-heavy parts: read shares. '
         '"busy" = own time of everything but start-up imports and waiting, per simulated tick. Exit codes '
         'under cProfile are always 0.)']
    if prof.get('fault'):
        L.append(f'  NOTE: the simulator reported a fault: {prof["fault"]}')
    idle = ('startup (imports)', 'waiting (wait set / executor)', 'sleep')
    for node, d in prof['nodes'].items():
        ticks = max(1, round(prof['sim_seconds'] * prof['rate_hz'])) if node == 'inprocess' else max(1, prof['periods'])
        cats = d['categories_s']
        busy = max(sum(v for k, v in cats.items() if k not in idle), 1e-12)
        L.append(f'  {node}: busy {1e6 * busy / ticks:.0f} us per tick')
        for k, v in sorted(cats.items(), key=lambda kv: -kv[1]):
            if v > 0 and k not in idle:
                L.append(f'    {k:32s} {1e6 * v / ticks:7.1f} us/tick {100 * v / busy:5.1f} %')
        L.append('    top functions (own time, whole run):')
        for f in d['top_tottime'][:6]:
            L.append(f'      {f["tottime_s"]:7.3f} s  {f["calls"]:>8} calls  {f["function"][-90:]}')
    return '\n'.join(L)
