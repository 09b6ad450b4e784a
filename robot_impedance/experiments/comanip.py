"""Seed 1, §3: human–robot co-manipulation on the LWR4, the seed's studies in
commands (simulation, simulated operators of robot_impedance/sim/operator.py).

    python -m robot_impedance.experiments.comanip stability [--out DIR] [--quick] [--workers N | --scheduler ADDR]
    python -m robot_impedance.experiments.comanip writing   [--out DIR] [--quick] [--no-ros]
                                                            [--workers N | --scheduler ADDR]
    python -m robot_impedance.experiments.comanip all       [--out DIR] [--quick] [--no-ros]
                                                            [--workers N | --scheduler ADDR]
    python -m robot_impedance.experiments.comanip fitts     [--out DIR] [--quick]
    ... [--reading paper|present] [--operators subjects_motor|subjects] [--limits]

``--reading`` chooses two readings of the seed's §3 (docs/COMANIP.md): 'paper'
(the default: the DCI of the off-diagonal terms, i.e. decoupling, and eq. 14 on the
tool speed) or 'present' (the DCI as distance to an isotropic inertia, eq. 14 per
world axis), for every run, in process and through ROS.

``--operators`` names the subjects file of config/operators/ the writing study's
operators come from: 'subjects_motor' (the default: signal-dependent motor noise and
tremor, so speed costs accuracy) or 'subjects' (without them).

``fitts``: the operators alone (a free 0.2 kg tool, no robot) reach 10 cm in
0.3-1.1 s; endpoint scatter per movement time and the fitted Fitts slope
(robot_impedance.sim.operator.fitts_study).

``--limits`` (stability): the shake grid in a configuration whose largest tool
inertia eigenvalue is the paper's Λ̄ = 4.2456 kg (``paper_lambda_configuration``),
with the scene's joint elasticity, torque-loop bandwidth and F/T sensor noise on
(``LIMITS``, docs/MODELS.md), on a coarse grid.

``stability`` (Fig. 7): in the worst-case configuration (the most uneven tool
inertia found by a seeded search, see ``worst_case_configuration``) an operator
holds the tool and shakes it along the direction of the largest inertia; for each
D in [5, 60] Ns/m, α is lowered from 1 (Λ = α Λ̄, Λ̄ the largest eigenvalue there)
and each run is judged by ``oscillation_verdict``; the full (D, α) grid is
plotted with the smallest stable α per D, and example time histories show the
detector's verdicts.

``writing`` (Figs. 8–11): {manipulability, DCI} × {Λ = 1.1 kg with D = 60 Ns/m;
Λ = 1.1 kg with D = 20 Ns/m; Λ = 1.1 kg with variable damping, eq. (14)}, five
subjects each, on the path config/paths/lemniscate.yaml: the length error
e = |l_d − l_e| (eq. 13), the execution time H and the mean contact force, plus
DCI time histories at low and high virtual inertia (Fig. 8). All in process
(robot_impedance.experiments.closed_loop, the nodes' core objects); unless ``--no-ros``, one
run per combination (subject s1) goes through the ROS graph in lockstep, and its
metrics, computed from the bag, are compared with the in-process ones.

The runs are independent and seeded: they go through robot_impedance.experiments.sweep, on
every core by default (``--workers 1``: one after the other in this process), or on
a Dask cluster (``--scheduler tcp://host:port``; the ROS runs stay on this machine,
two graphs at a time at most with ``--workers``), with the same results bit for bit.
Each finished run is kept in ``<out>/runs/`` (one JSON, and an ``.npz`` of its time
series, per run): the same command with the same ``--out`` resumes, running only
what is missing.

Everything measured is written to ``results.json`` (with ``meta``: wall time,
workers, load) and ``report.md`` beside the figures; nothing is assumed.
"""
from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from robot_impedance.sim.operator import OperatorConfig, PlanarPath, load_path
from robot_impedance.sim.scene import load_scene, scene_path

from robot_impedance.experiments.closed_loop import Trace, run_closed_loop
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.nodes.procs import experiment_cli
from robot_impedance.control.redundancy import dci
from robot_impedance.model.robots import load_robot
from robot_impedance.experiments.sweep import cli_options as sweep_options
from robot_impedance.experiments.sweep import run_sweep
from robot_impedance.experiments.comanip_figures import _plot_stability, _plot_writing
from robot_impedance.experiments.comanip_report import jsonable, markdown
from robot_impedance.experiments.comanip_metrics import (  # noqa: F401 - writing_metrics etc. re-exported (__all__)
    DONE_ARC, DONE_RADIUS, LIMITS, PAPER_LAMBDA_BAR, SCENE, oscillation_verdict, paper_lambda_configuration,
    tool_inertia, worst_case_configuration, writing_metrics)

__all__ = ['COMBOS', 'SUBJECTS', 'writing_metrics', 'oscillation_verdict', 'worst_case_configuration',
           'run_writing', 'run_shake', 'shake_task', 'writing_task', 'ros_writing_task', 'controller_params', 'main']

SUBJECTS = ('s1', 's2', 's3', 's4', 's5')
COMBOS = {
    'Man, D=60': dict(redundancy='manipulability', damping_mode='constant', damping=60.0, virtual_mass=1.1),
    'Man, D=20': dict(redundancy='manipulability', damping_mode='constant', damping=20.0, virtual_mass=1.1),
    'Man, variable': dict(redundancy='manipulability', damping_mode='variable', virtual_mass=1.1),
    'DCI, D=60': dict(redundancy='dci', damping_mode='constant', damping=60.0, virtual_mass=1.1),
    'DCI, D=20': dict(redundancy='dci', damping_mode='constant', damping=20.0, virtual_mass=1.1),
    'DCI, variable': dict(redundancy='dci', damping_mode='variable', virtual_mass=1.1),
}
T_MAX_FACTOR = 2.0     # a run lasts at most this times the subject's planned time (+ start)
FIG8_MASSES = [1.1, 0.2, 0.1, 0.085, 0.07, 0.06, 0.05, 0.04]   # [kg], Fig. 8's sweep


# The readings of --reading: admittance parameters every run of a study gets.
READINGS = {'present': {},
            'paper': {'dci_objective': 'decoupling', 'damping_argument': 'speed'}}
DEFAULT_READING = 'paper'
_reading: dict = dict(READINGS[DEFAULT_READING])
_reading_name = [DEFAULT_READING]
OPERATORS = 'subjects_motor'     # the writing study's subjects (config/operators/)


def set_reading(name: str) -> None:
    """Every later run of this process (controller_params, the ROS runs, the DCI
    series) uses the reading ``name`` of READINGS. A study's tasks carry the name
    (``reading``) and each task sets it first, so runs in other processes (the sweep's
    workers, a Dask cluster) use it too."""
    _reading.clear()
    _reading.update(READINGS[name])
    _reading_name[0] = name


def controller_params(**overrides) -> dict:
    """The controller's snapshot (declared defaults) for law admittance, with the
    chosen reading (`set_reading`)."""
    from robot_impedance.nodes.controller_node import PARAMS
    p = {s.name: s.default for s in PARAMS}
    p.update(law='admittance', **_reading)
    p.update(overrides)
    return p


# ---------------------------------------------------------------- runs
def _probe(st, law, sim):
    return {'f': st.ee_force}


def writing_scene(subject: str, subjects: str = 'subjects', **operator):
    sc = load_scene(SCENE)
    op = replace(sc.operator, subject=subject, subjects=subjects, **operator)
    return replace(sc, operator=op)


def run_writing(combo: dict, subject: str, *, duration: float | None = None, path: str | None = None,
                subjects: str = 'subjects'):
    """(Trace, metrics) of one writing run in process (``path``: a config/paths
    name; default the scene's; ``subjects``: the config/operators file)."""
    scene = writing_scene(subject, subjects, **({'path': path} if path else {}))
    subj = scene.operator.resolve_subject()
    dur = duration or scene.operator.t_start + T_MAX_FACTOR * subj.plan_time
    p = controller_params(**combo)
    tr = run_closed_loop(scene, 'admittance', p, observer_gain=None, duration=dur, probe=_probe)
    path = PlanarPath(load_path(scene.operator.path), tr.x[0])
    m = writing_metrics(tr.t, tr.x, tr.extra['f'], path, scene.operator.t_start)
    return tr, m


def shake_scene(q, axis, *, subject='s1', duration=3.5, limits: bool = False):
    sc = load_scene(SCENE, **(LIMITS if limits else {}))
    op = OperatorConfig(task='shake', subject=subject, t_start=0.3, shake_amplitude=0.02, shake_frequency=2.0,
                        shake_time=1.0, shake_axis=tuple(axis))
    return replace(sc, initial_q=tuple(q), operator=op, duration=duration)


def run_shake(q, axis, mass: float, D: float, limits: bool = False):
    scene = shake_scene(q, axis, limits=limits)
    p = controller_params(virtual_mass=mass, damping=D, damping_mode='constant', redundancy='none')
    tr = run_closed_loop(scene, 'admittance', p, observer_gain=None, probe=_probe)
    tau_max = np.asarray(load_robot('lwr4').tau_max)
    v = oscillation_verdict(tr.t, tr.x, tr.tau_cmd, tau_max, scene.operator.t_start + scene.operator.shake_time)
    return tr, v


# ---------------------------------------------------------------- studies
def shake_task(task: dict) -> dict:
    """One run of the stability grid (a sweep task: D, alpha, the worst-case q, its
    axis and Λ̄; reading): the verdict, and the tool trajectory for the figures."""
    set_reading(task.get('reading', DEFAULT_READING))
    tr, v = run_shake(task['q'], task['axis'], task['alpha'] * task['Lambda_bar_kg'], task['D'],
                      limits=task.get('limits', False))
    return {'verdict': v, 'arrays': {'t': tr.t, 'x': tr.x}}


def stability_study(out: Path, quick: bool = False, sweep: dict | None = None, limits: bool = False,
                    paper_lambda: bool = False) -> dict:
    """``sweep``: the options of sweep.run_sweep for the grid (workers, scheduler);
    its runs are kept in ``out/runs/stability`` (a later call resumes from them)."""
    paper_lambda = paper_lambda or limits
    wc = paper_lambda_configuration() if paper_lambda else worst_case_configuration(samples=600 if quick else 3000)
    Lb = wc['Lambda_bar_kg']
    Ds = [5.0, 20.0, 60.0] if quick else [5.0, 10.0, 15.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    alphas = [1.0, 0.1, 0.01, 0.003] if quick else [1.0, 0.5, 0.25, 0.12, 0.06, 0.04, 0.03, 0.02, 0.015, 0.01,
                                                    0.007, 0.005, 0.003]
    if paper_lambda:       # the coarse grid of the runs at the paper's Λ̄
        Ds = [2.0, 5.0, 20.0, 60.0] if not quick else [5.0, 60.0]
        alphas = [1.0, 0.5, 0.25, 0.12, 0.06, 0.03, 0.015] if not quick else [1.0, 0.12, 0.015]
    tasks = [{'key': f'shake_D{D:g}_alpha{a:g}' + ('_plam' if paper_lambda else '') + ('_limits' if limits else ''),
              'D': D, 'alpha': a,
              'Lambda_bar_kg': Lb, 'q': wc['q'], 'axis': wc['axis'], 'reading': _reading_name[0], 'limits': limits}
             for D in Ds for a in alphas]
    results = run_sweep('robot_impedance.experiments.comanip:shake_task', tasks, folder=out / 'runs' / 'stability',
                        label='stability grid', **(sweep or {}))
    grid, runs = {}, {}
    for task, r in zip(tasks, results):
        D, a, v = task['D'], task['alpha'], r['verdict']
        grid[(D, a)] = v
        runs[(D, a)] = (r['arrays']['t'], r['arrays']['x'])
        print(f'stability D={D:5.1f} α={a:5.3f} Λ={a * Lb:6.3f} kg: {v["reason"]:22s} '
              f'rms last 1 s {v["rms_speed_last_1s_mm_s"]:8.2f} mm/s, ratio {v["decay_ratio"]:.2f}', flush=True)
    smallest = {}
    for D in Ds:
        ok = None
        for a in alphas:       # from α = 1 down, as the seed: stop at the first unstable
            if not grid[(D, a)]['stable']:
                break
            ok = a
        smallest[D] = ok
    # the detector's verdicts on the two sides of the boundary, at the largest D
    # that has both, and the most unstable run
    examples = []
    for D in reversed(Ds):
        a_ok = smallest[D]
        below = [a for a in alphas if a_ok is not None and a < a_ok]
        if below:
            examples = [(D, a_ok), (D, below[0]), (D, alphas[-1])]
            break
    where = ("the paper's Λ̄" + (', elastic joints, torque lag, F/T noise' if limits else ', rigid arm')
             if paper_lambda else 'worst-case configuration')
    _plot_stability(out, Ds, alphas, grid, smallest, [(D, a, *runs[(D, a)], grid[(D, a)]) for D, a in examples],
                    Lb, where)
    return {'worst_case': wc, 'at_paper_lambda': paper_lambda, 'limits': LIMITS if limits else None, 'D': Ds,
            'alpha': alphas,
            'grid': [{'D': D, 'alpha': a, 'Lambda_kg': a * Lb, **grid[(D, a)]} for D in Ds for a in alphas],
            'smallest_stable_alpha': {str(D): smallest[D] for D in Ds},
            'unstable_pairs': sum(not v['stable'] for v in grid.values()), 'pairs': len(grid)}


def writing_task(task: dict) -> dict:
    """One writing run (a sweep task: combo, subject, path, trace): its metrics, the
    fraction of ticks with a torque at its limit, and (``trace``) the time series the
    figures and the ROS comparison use."""
    set_reading(task.get('reading', DEFAULT_READING))
    tr, m = run_writing(task['combo'], task['subject'], path=task['path'], subjects=task.get('subjects', 'subjects'))
    tau_max = np.asarray(load_robot('lwr4').tau_max)
    sat = float(np.mean(np.any(np.abs(tr.tau_cmd) >= 0.999 * tau_max, axis=1)))
    out = {'metrics': m, 'saturated_fraction': sat, 'joint_names': list(tr.joint_names)}
    if task['trace']:
        out['arrays'] = {'t': tr.t, 'q': tr.q, 'x': tr.x, 'f': tr.extra['f'], 'tau_cmd': tr.tau_cmd}
    return out


def _trace_of(r: dict) -> Trace:
    """The parts of a writing run's Trace the study uses (writing_task's arrays)."""
    a = r['arrays']
    return Trace(t=a['t'], q=a['q'], dq=None, tau_applied=None, tau_cmd=a['tau_cmd'], tau_ext=None, x=a['x'],
                 r=None, tau_hat=None, joint_names=tuple(r['joint_names']), extra={'f': a['f']})


def _writing_key(combo: dict, subject: str, path) -> str:
    c = combo
    damping = 'variable' if c['damping_mode'] == 'variable' else f'D{c["damping"]:g}'
    return f'writing_{c["redundancy"]}_{damping}_m{c["virtual_mass"]:g}_{subject}' + (f'_{path}' if path else '')


def _ci95(vals) -> list:
    """The 95 % confidence interval of the mean (Student's t, n − 1 degrees of
    freedom); [mean, mean] for a single value."""
    from scipy import stats
    v = np.asarray([x for x in vals if x is not None], dtype=float)
    if len(v) < 2:
        return [float(v.mean()), float(v.mean())] if len(v) else [None, None]
    h = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))
    return [float(v.mean() - h), float(v.mean() + h)]


def writing_study(out: Path, quick: bool = False, ros: bool = True, domain_id=None,
                  low_mass: float | None = None, path: str | None = None, sweep: dict | None = None,
                  subjects_file: str = OPERATORS) -> dict:
    """``sweep``: as stability_study (runs kept in ``out/runs/writing``): the writing
    runs of every combination and subject and every run of the Fig. 8 mass scan in
    one sweep (the scan's stop at the first failure is applied to the results, so
    the figures and numbers are those of the scan run one mass after the other)."""
    subjects = SUBJECTS[:2] if quick else SUBJECTS
    masses = [1.1, 0.1] if quick else FIG8_MASSES
    fig8_combos = {(mass, crit): dict(redundancy=crit, damping_mode='constant', damping=20.0, virtual_mass=mass)
                   for crit in ('manipulability', 'dci') for mass in masses}
    wanted = [(combo, s, s == 's1') for combo in COMBOS.values() for s in subjects] + \
        [(combo, 's1', True) for combo in fig8_combos.values()]
    tasks = [{'key': _writing_key(c, s, path), 'combo': c, 'subject': s, 'path': path, 'trace': keep,
              'reading': _reading_name[0], 'subjects': subjects_file} for c, s, keep in wanted]
    results = dict(zip((t['key'] for t in tasks),
                       run_sweep('robot_impedance.experiments.comanip:writing_task', tasks,
                                 folder=out / 'runs' / 'writing', label='writing study', **(sweep or {}))))

    def result(combo, s):
        return results[_writing_key(combo, s, path)]
    res = {}
    traces = {}
    for name, combo in COMBOS.items():
        res[name] = {}
        for s in subjects:
            r = result(combo, s)
            m = dict(r['metrics'])
            res[name][s] = m
            if 'arrays' in r:
                traces[(name, s)] = _trace_of(r)
            print(f'writing {name:14s} {s}: e {1e3 * m["e_m"]:6.1f} mm, H {m["H_s"]} s, '
                  f'F mean {m["force_mean_N"]:.2f} N, completed {m["completed"]}', flush=True)
    summary = {}
    for name in COMBOS:
        ms = list(res[name].values())
        done = [m for m in ms if m['completed']]
        summary[name] = {
            'completed': f'{len(done)}/{len(ms)}',
            'e_mean_mm': 1e3 * float(np.mean([m['e_m'] for m in ms])),
            'H_mean_s': float(np.mean([m['H_s'] for m in done])) if done else None,
            'force_mean_N': float(np.mean([m['force_mean_N'] for m in ms])),
            'deviation_rms_mm': float(np.mean([m['deviation_rms_mm'] for m in ms])),
            'n': len(ms),
            'e_ci95_mm': [None if c is None else 1e3 * c for c in _ci95([m['e_m'] for m in ms])],
            'H_ci95_s': _ci95([m['H_s'] for m in done]),
            'force_ci95_N': _ci95([m['force_mean_N'] for m in ms]),
        }
    # Fig. 8: how low the virtual mass can go in the writing task with each criterion
    # (subject s1, D = 20 Ns/m; masses from high to low, stop at the first failure),
    # then the DCI along the run at low (the smallest mass both complete, or the
    # worst-case boundary of the stability study) and high (1.1 kg) virtual inertia.
    smallest_ok, runs = {}, {}
    for crit in ('manipulability', 'dci'):
        smallest_ok[crit] = None
        for mass in masses:
            r = result(fig8_combos[(mass, crit)], 's1')
            m = dict(r['metrics'], saturated_fraction=r['saturated_fraction'])
            ok = m['completed'] and m['saturated_fraction'] <= 0.01
            runs[(mass, crit)] = (_trace_of(r), m, mass)
            print(f'Fig. 8 Λ={mass:.3f} kg {crit}: completed {m["completed"]}, H {m["H_s"]}, '
                  f'saturated {m["saturated_fraction"]:.3f}', flush=True)
            if not ok:
                break
            smallest_ok[crit] = mass
    ok_masses = smallest_ok.values()
    low = max(ok_masses) if None not in ok_masses else low_mass
    fig8 = {(label, c): runs[(mass, c)] for label, mass in (('low', low), ('high', 1.1)) for c in smallest_ok
            if (mass, c) in runs}
    _plot_writing(out, res, summary, traces, fig8, path or writing_scene('s1').operator.path, COMBOS, _dci_series)
    ros_cmp = {}
    if ros:
        # one graph per run; in parallel only when each can claim a domain of its own
        # (on this machine: a Dask worker need not have ROS; two graphs at a time at most)
        workers = (sweep or {}).get('workers') or os.cpu_count() or 1
        ros_sweep = {'workers': 1 if domain_id is not None else min(2, workers)}
        rtasks = [{'key': 'ros_' + _writing_key(combo, 's1', path),
                   'out': str(out / 'ros' / name.replace(', ', '_').replace('=', '')), 'combo': combo,
                   'subject': 's1', 'path': path, 'duration': float(traces[(name, 's1')].t[-1]),
                   'joint_names': list(traces[(name, 's1')].joint_names), 'domain_id': domain_id,
                   'reading': _reading_name[0], 'subjects': subjects_file}
                  for name, combo in COMBOS.items()]
        rres = run_sweep('robot_impedance.experiments.comanip:ros_writing_task', rtasks, folder=out / 'runs' / 'ros',
                         label='writing through ROS', **ros_sweep)
        for (name, combo), r in zip(COMBOS.items(), rres):
            ros_cmp[name] = ros_comparison(r, res[name]['s1'], traces[(name, 's1')])
            print(f'ROS {name}: {json.dumps(ros_cmp[name])}', flush=True)
    checks = _writing_checks(summary)
    return {'subjects_file': subjects_file, 'per_subject': res, 'summary': summary, 'checks': checks, 'ros': ros_cmp,
            'fig8_smallest_virtual_mass_kg': smallest_ok, 'fig8_masses_kg': masses,
            'fig8': {f'{k[0]} {k[1]}': {'virtual_mass_kg': v[2], **v[1],
                                        'dci_mean': float(np.nanmean(_dci_series(v[0])[1]))}
                     for k, v in fig8.items()}}


def _writing_checks(summary: dict) -> dict:
    """The seed's compromise claim, as measured (both redundancy criteria)."""
    out = {}
    for crit in ('Man', 'DCI'):
        var, lo, hi = summary[f'{crit}, variable'], summary[f'{crit}, D=20'], summary[f'{crit}, D=60']
        out[crit] = {
            'variable_e_no_worse_than_D20': var['e_mean_mm'] <= lo['e_mean_mm'],
            'variable_H_no_worse_than_D60': (var['H_mean_s'] is not None and hi['H_mean_s'] is not None
                                             and var['H_mean_s'] <= hi['H_mean_s']),
            'variable_force_no_worse_than_D60': var['force_mean_N'] <= hi['force_mean_N'],
            'D60_e_below_D20_e': hi['e_mean_mm'] < lo['e_mean_mm'],
        }
    out['DCI_vs_Man'] = {name.split(', ')[1]: {
        'e_DCI_below_Man': summary[f'DCI, {name.split(", ")[1]}']['e_mean_mm'] < summary[name]['e_mean_mm'],
        'H_DCI_below_Man': (summary[f'DCI, {name.split(", ")[1]}']['H_mean_s'] or np.inf)
        < (summary[name]['H_mean_s'] or np.inf)} for name in summary if name.startswith('Man')}
    return out


def _dci_series(tr: Trace, every: int = 10):
    desc = load_robot('lwr4')
    dyn = Dynamics(desc)
    idx = np.arange(0, len(tr.t), every)
    vals = []
    for i in idx:
        vals.append(dci(tool_inertia(dyn, tr.q[i], desc.tool_frame), _reading.get('dci_objective') == 'decoupling'))
    return tr.t[idx], np.array(vals)


# ---------------------------------------------------------------- through ROS
def ros_writing_task(task: dict) -> dict:
    """One writing run through the ROS graph (lockstep; a sweep task: out, combo,
    subject, path, duration, joint_names, domain_id): its metrics from the bag and
    the recorded joint states (``ros_trace``), to compare with the in-process run.
    Without a domain id the process claims one (procs.claim_domain_id), so runs in
    parallel processes have graphs of their own."""
    set_reading(task.get('reading', DEFAULT_READING))
    import shutil

    from robot_impedance.experiments import scenario as runner
    from robot_impedance.nodes.procs import claim_domain_id
    from robot_impedance.experiments.seed1 import ros_trace
    out = Path(task['out'])
    subject, combo, path = task['subject'], task['combo'], task['path']
    if (out / 'run').exists():
        shutil.rmtree(out / 'run')    # an interrupted run's leftovers (its result was not stored)
    out.mkdir(parents=True, exist_ok=True)
    domain_id = task['domain_id'] if task['domain_id'] is not None else claim_domain_id()
    joint_names = tuple(task['joint_names'])
    subjects = task.get('subjects', 'subjects')
    scene = writing_scene(subject, subjects, **({'path': path} if path else {}))
    scene_file = out / 'scene.yaml'
    with open(scene_path(SCENE)) as f:
        sdata = yaml.safe_load(f)
    sdata['operator']['subject'] = subject
    sdata['operator']['subjects'] = subjects
    sdata['operator']['path'] = scene.operator.path
    sdata['duration'] = task['duration']
    scene_file.write_text(yaml.safe_dump(sdata))
    sc = {'description': f'co-manipulation {combo} subject {subject}', 'mode': 'lockstep',
          'nodes': {'sim_bridge': {'scene': str(scene_file)},
                    'impedance_controller': {'robot': 'lwr4', 'law': 'admittance', 'observer_timeout': 10.0,
                                             **_reading, **combo}},
          'record': {'joint_states': 'sensor_msgs/msg/JointState', 'ee_wrench': 'geometry_msgs/msg/WrenchStamped',
                     'ee_pose': 'geometry_msgs/msg/PoseStamped',
                     'joint_torque_command': 'sensor_msgs/msg/JointState'}}
    sc_file = out / 'scenario.yaml'
    sc_file.write_text(yaml.safe_dump(sc))
    s = runner.run(str(sc_file), out=out / 'run', domain_id=domain_id, report=False, quiet=True)
    bag = out / 'run' / 'bag'
    rt = ros_trace(bag, joint_names)
    m = bag_writing_metrics(bag, scene, joint_names)
    return {'ok': s['ok'], 'metrics': m, 'arrays': {'stamp_ns': rt['stamp_ns'], 'q': rt['q']}}


def bag_writing_metrics(bag: Path, scene, joint_names) -> dict:
    """:func:`writing_metrics` of a recorded run: the states (one per stamp; another
    robot's joint_states refused) give the tool positions by the model, ee_wrench the
    contact force at each state's stamp."""
    from robot_impedance.io.bag import joint_state_series, read_bag
    data = read_bag(bag, topics=['/joint_states', '/ee_wrench'])
    js = joint_state_series(data['/joint_states'], names=joint_names)
    _, first = np.unique(js.stamp_ns, return_index=True)
    desc = load_robot('lwr4')
    dyn = Dynamics(desc)
    t = js.stamp_ns[first] * 1e-9
    x = []
    for q in js.position[first]:
        dyn.update(q, np.zeros(desc.nq))
        x.append(dyn.frame_pose(desc.tool_frame)[0])
    x = np.array(x).reshape(-1, 3)
    wr = {}
    for _, msg in data['/ee_wrench']:
        st = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
        f = msg.wrench.force
        wr[st] = (f.x, f.y, f.z)
    F = np.array([wr.get(int(st), (np.nan,) * 3) for st in js.stamp_ns[first]]).reshape(-1, 3)
    path = PlanarPath(load_path(scene.operator.path), x[0])
    m = writing_metrics(t, x, F, path, scene.operator.t_start)
    m['joint_states_refused'] = int(js.refused)
    return m


def ros_comparison(r: dict, m_inproc: dict, tr: Trace) -> dict:
    """A ROS writing run (ros_writing_task's result) against the in-process run."""
    from robot_impedance.experiments.seed1 import compare
    cmp = compare(r['arrays'], tr)
    m = r['metrics']
    diff = {k: abs((m[k] or 0) - (m_inproc[k] or 0)) for k in ('e_m', 'H_s', 'force_mean_N')}
    return {'ok': r['ok'], **cmp, 'metrics': m, 'abs_difference_vs_inprocess': diff}


def ros_writing(out: Path, combo: dict, subject: str, m_inproc: dict, tr: Trace, domain_id=None,
                path: str | None = None) -> dict:
    """One writing run through the ROS graph (lockstep), its metrics from the bag,
    compared with the in-process run."""
    task = {'out': str(out), 'combo': combo, 'subject': subject, 'path': path, 'duration': float(tr.t[-1]),
            'joint_names': list(tr.joint_names), 'domain_id': domain_id}
    return ros_comparison(ros_writing_task(task), m_inproc, tr)


# ---------------------------------------------------------------- command
def main(argv=None) -> int:
    def add(ap):
        ap.add_argument('study', choices=('stability', 'writing', 'all', 'fitts'))
        ap.add_argument('--quick', action='store_true', help='a few runs only (smoke test)')
        ap.add_argument('--path', help='writing path: a name in config/paths (default: the scene\'s, lemniscate)')
        ap.add_argument('--reading', choices=tuple(READINGS), default=DEFAULT_READING,
                        help='DCI and eq. (14) readings (docs/COMANIP.md)')
        ap.add_argument('--operators', default=OPERATORS,
                        help='the writing study\'s subjects: a file of config/operators (default subjects_motor)')
        ap.add_argument('--paper-lambda', action='store_true',
                        help='stability: at the configuration whose largest tool inertia is the paper\'s Λ̄')
        ap.add_argument('--limits', action='store_true',
                        help='stability: at the paper\'s Λ̄ = 4.2456 kg with elasticity, torque lag and F/T noise on')
        sweep_options(ap)
    a, out = experiment_cli('comanip', __doc__, argv, add)
    sweep = {'workers': a.workers, 'scheduler': a.scheduler}
    t0, load0 = time.monotonic(), os.getloadavg()
    set_reading(a.reading)
    results = {'reading': {'name': a.reading, **READINGS[a.reading]}}
    low = None
    if a.study == 'fitts':
        from robot_impedance.sim.operator import fitts_study
        subs = SUBJECTS[:2] if a.quick else SUBJECTS
        results['fitts'] = {s: fitts_study(s, subjects=a.operators, trials=8 if a.quick else 16) for s in subs}
    if a.study in ('stability', 'all'):
        results['stability'] = stability_study(out, a.quick, sweep=sweep, limits=a.limits,
                                               paper_lambda=a.paper_lambda)
        st = results['stability']
        a20 = st['smallest_stable_alpha'].get('20.0')
        if a20 is not None:
            low = a20 * st['worst_case']['Lambda_bar_kg']
    if a.study in ('writing', 'all'):
        results['writing'] = writing_study(out, a.quick, ros=not a.no_ros, domain_id=a.domain_id, low_mass=low,
                                           path=a.path, sweep=sweep, subjects_file=a.operators)
    results['meta'] = {'study': a.study, 'quick': a.quick, 'ros': not a.no_ros, 'workers': a.workers or os.cpu_count(),
                       'scheduler': a.scheduler, 'cpus': os.cpu_count(), 'wall_s': round(time.monotonic() - t0, 1),
                       'loadavg_start': [round(x, 2) for x in load0],
                       'loadavg_end': [round(x, 2) for x in os.getloadavg()]}
    results = jsonable(results)
    (out / 'results.json').write_text(json.dumps(results, indent=2))
    md = markdown(results)
    (out / 'report.md').write_text(md)
    print(md)
    print(f'written to {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
