"""The benchmark: how fast the project runs on the machine at hand, in one command.

    python -m robot_impedance.benchmark [--quick] [--skip-ros] [--rt-seconds S]
                                        [--lockstep-seconds S] [--out FILE.json]

It measures, in one run, and prints a table with the goals beside the figures:

1. per-tick compute of each control law on the LWR4 (``dyn.update`` + ``law.compute``
   exactly as ``impedance_controller`` calls them), of the momentum observer update
   (and of the observer node's whole tick), and of the SCBF supervisor's step when
   ``robot_impedance.scbf`` provides one, over states of an in-process run of the
   seed-1 ball scenario (Case III, so contact states are included); beside each, the
   raw Pinocchio floor for the same dynamics terms (``computeAllTerms`` + frame
   placements + the Jacobian calls, called directly), interleaved tick by tick;
2. the lockstep real-time factor of every scenario, every node a separate process,
   at a 1 kHz and a 500 Hz control rate (scenario copies with the sim_bridge's
   ``control_period`` overridden are written into the output folder);
3. real-time mode at 1 kHz and 500 Hz for ``--rt-seconds`` with every node of the
   richest scenario: state→command latency (median, p99, max; sim_bridge's own
   counters) and the fraction of control periods whose command came late;
4. the in-process closed loop (no ROS): steps per second and real-time factor at 1 kHz;
5. peak resident memory (VmHWM) of every node process while the graph runs, and
   whether a node grew (VmRSS early in the real-time run against its end);

and, to explain the figures, what one ``publish()`` of a JointState costs (0, 1, 2
subscriber processes; the project's QoS and best effort) and the lockstep tick
budget (wall time per tick = state→command latency + the simulator's side).

Results go to ``out/benchmark/<time>.json`` (``--out``); scenario runs (logs, bags,
parameter files, the scenario copies) to the folder of the same name. ``--profile``
instead runs one lockstep scenario with every node under cProfile (see
docs/BENCHMARK.md). No node code is touched: nodes are started as the scenario
runner starts them; the profiler is put in front of their command line.
"""
from __future__ import annotations

import argparse
import copy
import gc
import json
import math
import os
import platform
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import yaml

from .procs import EXECUTABLES, REPO_ROOT, claim_domain_id

__all__ = ['GOALS', 'realistic_states', 'compute_benchmark', 'supervisor_benchmark', 'inprocess_benchmark',
           'lockstep_benchmark', 'realtime_benchmark', 'publish_benchmark', 'richest_scenario', 'scenario_names',
           'seed2_loop', 'seed2_supervisor_benchmark', 'evaluate_goals', 'format_report', 'profile_lockstep',
           'format_profile', 'scenario_rate', 'floor_benchmark', 'qp_benchmark', 'PAPER_RATE_HZ', 'main']

# The goals (issue 18). Units: µs, real-time factor, fraction, s, bytes. These keys,
# and those of the JSON report, are documented in docs/BENCHMARK.md.
GOALS = {
    'law_p99_us': 50.0,                          # every law, per tick
    'supervisor_p99_us': 100.0,                  # SafetySupervisor.step
    'lockstep_rtf': 2.0,                         # every scenario at its robot's rate, recording on
    'lockstep_floor_ratio_two_hop': 2.0,         # lockstep tick / the measured round trip, two-hop graphs
    'realtime_latency_p99_period_fraction': 0.5,  # p99 state->command latency < half a period
    'realtime_late_fraction': 0.001,             # < 0.1 % late periods
    'realtime_goal_seconds': 60.0,
    'inprocess_rtf': 20.0,                       # gravity, seed 1, co-manipulation, at the robot's rate
    'inprocess_rtf_seed2': 10.0,                 # seed 2 (supervisor in the loop)
    'comanip_all_seconds': 300.0,                # `python -m robot_impedance.comanip all` (not run here)
    'graph_memory_bytes': 1.5 * 2 ** 30,
}
# The papers' control rates: seed 1 runs the LWR4 at 2 ms (KUKA FRI's torque mode
# allows <= 2 ms), seed 2 the Panda at 1 kHz (Franka's FCI). The scenes set them
# (control_period); test_benchmark checks every scenario runs at its robot's.
PAPER_RATE_HZ = {'lwr4': 500, 'panda': 1000}
# The scenarios the real-time goal names (gravity, seed 1 Cases I-III, seed 2 NS+QP).
REALTIME_GOAL_SCENARIOS = ('gravity_panda', 'gravity_lwr4', 'seed1_case1', 'seed1_case2', 'seed1_case3',
                           'seed2_ns_qp')
# A node "grew" when its RSS at the end of the real-time run exceeds its RSS early in
# the run (after the warm-up) by more than this, and so does the peak RSS of the last
# quarter of the run against the peak of the first quarter (a level sawtooth of a
# bounded buffer is not growth).
GROWTH_TOLERANCE_BYTES = 1 * 2 ** 20

LAW_NAMES = ('gravity_compensation', 'nullspace_impedance', 'task_observer', 'momentum_observer', 'admittance')
# The F/T wrench the admittance law is timed with (the seed-1 states have none at
# the tool): a constant 5 N push, so the force path is the one timed.
BENCH_WRENCH = np.array([3.0, -4.0, 0.0, 0.0, 0.0, 0.0])
STATES_SCENARIO = 'seed1_case3'
RATES_HZ = tuple(sorted(set(PAPER_RATE_HZ.values()), reverse=True))   # (1000, 500)
# A head position for the supervisor benchmark: beside the LWR4's elbow at the seed's
# q_d, about 0.35 m from the nearest link surface, so every barrier row is built and
# the QP is solved on every tick (never the latched shutdown, which skips the QP).
SUPERVISOR_HEAD = (0.35, -0.2, 0.8)


# ============================================================ 1. per-tick compute

class States:
    """Realistic states: one in-process run of the seed-1 ball scenario (Case III)."""

    def __init__(self, trace, scene, scene_name: str, params: dict, k_i):
        self.scene_name = scene_name
        self.t, self.q, self.dq = trace.t, trace.q, trace.dq
        self.tau_applied, self.tau_cmd, self.r = trace.tau_applied, trace.tau_cmd, trace.r
        self.tau_ext = trace.tau_ext
        self.scene, self.params, self.k_i = scene, params, k_i
        self.contact = np.linalg.norm(trace.tau_ext, axis=1) > 0.0

    def __len__(self) -> int:
        return len(self.t)

    def describe(self) -> dict:
        return {'scenario': STATES_SCENARIO, 'robot': self.scene.robot, 'states': len(self),
                'seconds': float(self.t[-1] - self.t[0]), 'control_period_s': self.scene.control_period,
                'contact_fraction': float(self.contact.mean())}


def realistic_states(seconds: float | None = None) -> States:
    """States of an in-process run of seed1_case3 (the scene's own 2 ms rate) for
    ``seconds`` (default: the scene's 18 s; the ball touches the arm at 1.67 s)."""
    from . import seed1
    from .closed_loop import run_closed_loop
    sc = seed1._scenario(STATES_SCENARIO)
    p = seed1.controller_params(sc)
    k_i = np.asarray(sc['nodes'].get('torque_observer', {}).get('K_I', 8.0), dtype=float)
    scene = seed1._scene(sc)
    tr = run_closed_loop(scene, p['law'], p, observer_gain=k_i, duration=seconds)
    return States(tr, scene, sc['nodes']['sim_bridge']['scene'], p, k_i)


def _indices(n_states: int, ticks: int) -> np.ndarray:
    """``ticks`` state indices in time order spread over the whole run (cycled when
    more ticks than states are asked for)."""
    if ticks <= n_states:
        return np.linspace(0, n_states - 1, ticks).round().astype(int)
    reps = -(-ticks // n_states)
    return np.tile(np.arange(n_states), reps)[:ticks]


def _stats_us(ns) -> dict:
    a = np.asarray(ns, dtype=np.float64) * 1e-3
    if a.size == 0:
        return {'n': 0, 'p50_us': math.nan, 'p99_us': math.nan, 'max_us': math.nan, 'mean_us': math.nan}
    return {'n': int(a.size), 'p50_us': round(float(np.percentile(a, 50)), 2),
            'p99_us': round(float(np.percentile(a, 99)), 2), 'max_us': round(float(a.max()), 2),
            'mean_us': round(float(a.mean()), 2)}


def _pin_floor(model, kind: str, frame_id: int):
    """The raw Pinocchio calls behind one Dynamics tick, called directly on their own
    data: 'terms' = computeAllTerms + updateFramePlacements (what dyn.update runs);
    'task' adds the tool's LOCAL_WORLD_ALIGNED Jacobian and classical acceleration
    (what the task laws read); 'observer' adds computeCoriolisMatrix."""
    import pinocchio as pin
    data = model.createData()
    cdata = model.createData()
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    cat, ufp, gfj = pin.computeAllTerms, pin.updateFramePlacements, pin.getFrameJacobian
    gfa, ccm = pin.getFrameClassicalAcceleration, pin.computeCoriolisMatrix
    if kind == 'terms':
        def f(q, dq):
            cat(model, data, q, dq)
            ufp(model, data)
    elif kind == 'task':
        def f(q, dq):
            cat(model, data, q, dq)
            ufp(model, data)
            gfj(model, data, frame_id, lwa)
            gfa(model, data, frame_id, lwa)
    elif kind == 'observer':
        def f(q, dq):
            cat(model, data, q, dq)
            ufp(model, data)
            ccm(model, cdata, q, dq)
    else:
        raise ValueError(kind)
    return f


FLOOR_LABELS = {
    'terms': 'computeAllTerms + updateFramePlacements',
    'task': 'computeAllTerms + updateFramePlacements + getFrameJacobian + getFrameClassicalAcceleration',
    'observer': 'computeAllTerms + updateFramePlacements + computeCoriolisMatrix',
}


def _clock_overhead_ns(n: int = 2000) -> int:
    """Median cost of the CPU-time reading pattern of `_time_pair` around nothing."""
    pc, tt = time.perf_counter_ns, time.thread_time_ns
    a = []
    for _ in range(n):
        c0 = tt()
        pc()
        pc()
        a.append(tt() - c0)
    return int(np.median(a))


def _time_pair(item, floor, states: States, idx: np.ndarray, warmup: int = 50) -> tuple[list, list, list]:
    """Time ``item(k)`` and ``floor(q, dq)`` on the same states, interleaved tick by
    tick (same machine conditions for both). Returns the item's wall times, its
    thread CPU times (calibrated: the clock reading itself subtracted; a preempted
    tick has wall >> CPU) and the floor's wall times, all ns."""
    pc, tt = time.perf_counter_ns, time.thread_time_ns
    q, dq = states.q, states.dq
    for k in idx[:warmup]:
        floor(q[k], dq[k])
    over = _clock_overhead_ns()
    a, c, b = [], [], []
    for k in idx:
        qk, dqk = q[k], dq[k]
        t0 = pc()
        floor(qk, dqk)
        t1 = pc()
        c0 = tt()
        t2 = pc()
        item(k)
        t3 = pc()
        c1 = tt()
        b.append(t1 - t0)
        a.append(t3 - t2)
        c.append(max(0, c1 - c0 - over))
    return a, c, b


def compute_benchmark(states: States, ticks: int = 9000) -> dict:
    """Per-tick compute of each law, of the observer, and their Pinocchio floors."""
    from .dynamics import Dynamics
    from .laws import LawInput, make_law
    from .observer_node import NOMINAL_DT, PARAMS as OBS_PARAMS
    from .observers import MomentumObserver, contact_detected, wrench_from_torque
    from .robots import load_robot

    desc = load_robot(states.scene.robot)
    idx = _indices(len(states), ticks)
    ref = Dynamics(desc)
    fid = ref.frame_id(states.params['tool_frame'])
    t, q, dq, r, tau = states.t, states.q, states.dq, states.r, states.tau_applied
    rows = {}

    def record(name, kind, timed, what):
        samples, cpu, floor_samples = timed
        row = _stats_us(samples)
        fl = _stats_us(floor_samples)
        cs = _stats_us(cpu)
        row.update(cpu_p50_us=cs['p50_us'], cpu_p99_us=cs['p99_us'], what=what,
                   floor=dict(fl, calls=FLOOR_LABELS[kind]),
                   ratio_p50=round(row['p50_us'] / fl['p50_us'], 2) if fl['p50_us'] > 0 else math.nan,
                   ratio_p99=round(row['p99_us'] / fl['p99_us'], 2) if fl['p99_us'] > 0 else math.nan)
        rows[name] = row

    def law_tick(law_name):
        dyn = Dynamics(desc)
        law = make_law(law_name, dyn, dict(states.params, law=law_name))
        use_r = law.needs_external_torque
        w = BENCH_WRENCH if getattr(law, 'needs_wrench', False) else None

        def item(k):
            dyn.update(q[k], dq[k])
            return law.compute(LawInput(float(t[k]), q[k], dq[k], r[k] if use_r else None, None, w))
        return item

    for law_name in LAW_NAMES:
        warm = law_tick(law_name)  # warm-up on its own instance; the timed one starts from rest
        for k in idx[:50]:
            warm(k)
        kind = 'terms' if law_name == 'gravity_compensation' else 'task'
        record(law_name, kind, _time_pair(law_tick(law_name), _pin_floor(ref.model, kind, fid), states, idx),
               'dyn.update + law.compute (impedance_controller tick)')

    d = {s.name: s.default for s in OBS_PARAMS}
    frame = desc.tool_frame

    def make_obs():
        return MomentumObserver(Dynamics(desc), states.k_i, NOMINAL_DT, max_dt=d['max_dt'],
                                max_residual=d['max_residual'])
    obs = make_obs()
    for k in idx[:50]:
        obs.update(float(t[k]), q[k], dq[k], tau[k])
    obs = make_obs()
    record('momentum_observer_update', 'observer',
           _time_pair(lambda k: obs.update(float(t[k]), q[k], dq[k], tau[k]), _pin_floor(ref.model, 'observer', fid),
                      states, idx), 'MomentumObserver.update (torque_observer)')

    obs = make_obs()

    def obs_tick(k):
        rk = obs.update(float(t[k]), q[k], dq[k], tau[k])
        if rk.any():
            wrench_from_torque(obs.dyn, rk, frame)
        contact_detected(rk, d['contact_threshold'])
    record('torque_observer_tick', 'observer',
           _time_pair(obs_tick, _pin_floor(ref.model, 'observer', fid), states, idx),
           'update + wrench_from_torque + contact_detected (the node\'s whole compute)')
    return {'ticks': int(len(idx)), 'states': states.describe(), 'gc_enabled': gc.isenabled(), 'rows': rows,
            'extras': _extras(states, idx)}


def _extras(states: States, idx: np.ndarray) -> dict:
    """Other per-tick costs of the graph, for the tick budget: one physics step, the
    message conversion each node does, rclpy's serialisation of one JointState."""
    from sim_bridge.simulator import Simulator, sanitize_command

    from .msgconv import JointIndex, fill_joint_state, make_joint_state
    from sim_bridge.scene import load_scene
    out = {}
    n = min(len(idx), 2000)
    scene = states.scene
    sim = Simulator(load_scene(states.scene_name, control_period=scene.physics_dt))
    pc = time.perf_counter_ns
    ts = []
    for k in idx[:n]:
        tau_c, _ = sanitize_command(states.tau_cmd[k], sim.tau_max)
        t0 = pc()
        sim.step(tau_c)
        ts.append(pc() - t0)
    out['simulator_step_1ms'] = dict(_stats_us(ts), what='Simulator.step, one 1 ms physics step (sim_bridge)')
    names = sim.joint_names
    msg = make_joint_state(names)
    index = JointIndex(names)
    ts_fill, ts_read = [], []
    for k in idx[:n]:
        t0 = pc()
        fill_joint_state(msg, int(states.t[k] * 1e9), states.q[k], states.dq[k], states.tau_applied[k])
        t1 = pc()
        index.read(msg, position=True, velocity=True, effort=True)
        ts_read.append(pc() - t1)
        ts_fill.append(t1 - t0)
    out['fill_joint_state'] = dict(_stats_us(ts_fill), what='msgconv.fill_joint_state (q, dq, effort)')
    out['joint_index_read'] = dict(_stats_us(ts_read), what='JointIndex.read (q, dq, effort)')
    try:
        from rclpy.serialization import deserialize_message, serialize_message
        from sensor_msgs.msg import JointState
        ts_s, ts_d = [], []
        for _ in range(n):
            t0 = pc()
            raw = serialize_message(msg)
            t1 = pc()
            deserialize_message(raw, JointState)
            ts_d.append(pc() - t1)
            ts_s.append(t1 - t0)
        out['jointstate_serialize'] = dict(_stats_us(ts_s), what='rclpy serialize_message(JointState), '
                                           'the conversion publish() does')
        out['jointstate_deserialize'] = dict(_stats_us(ts_d), what='rclpy deserialize_message(JointState), '
                                             'what a take does')
    except Exception as e:  # noqa: BLE001 - rclpy missing: the pure figures stand
        out['jointstate_serialize'] = {'available': False, 'reason': f'{type(e).__name__}: {e}'}
    return out


def supervisor_benchmark(states: States, ticks: int = 9000, head=SUPERVISOR_HEAD) -> dict:
    """Per-tick cost of the SCBF supervisor (seed 2) on the same LWR4 states, when
    robot_impedance.scbf provides SafetySupervisor; else {'available': False}.

    Per tick, as a supervisor node would: the null-space terms (basis tracker and
    Park's projector for the tool's 6-D pose task), then SafetySupervisor.step
    (barrier rows of every capsule, tank row, the ProxSuite QP and its checks). The
    floor of the QP is ProxSuite's own solve time."""
    try:
        from . import scbf
        from .capsules import default_capsules
        from .nullspace import NullBasisTracker, null_projector_terms
        if not hasattr(scbf, 'SafetySupervisor'):
            return {'available': False, 'reason': 'robot_impedance.scbf has no SafetySupervisor'}
    except Exception as e:  # noqa: BLE001 - module missing or broken mid-edit: say so
        return {'available': False, 'reason': f'robot_impedance.scbf not importable: {type(e).__name__}: {e}'}
    from .dynamics import Dynamics
    from .robots import load_robot
    try:
        desc = load_robot(states.scene.robot)
        dyn = Dynamics(desc)
        caps = default_capsules(desc)
        frame = states.params['tool_frame']
        params = scbf.SupervisorParams(dt=float(states.scene.control_period))
        q_d = np.asarray(states.params['q_d'], dtype=float)
        head = np.asarray(head, dtype=float)
        idx = _indices(len(states), ticks)
        pc, tt = time.perf_counter_ns, time.thread_time_ns
        over = _clock_overhead_ns()

        def run(indices):
            sup = scbf.SafetySupervisor(dyn, caps, params)
            tracker = NullBasisTracker()
            t_ns, t_step, t_cpu, t_qp, t_solve, statuses, dmin = [], [], [], [], [], {}, math.inf
            for k in indices:
                q, dq = states.q[k], states.dq[k]
                t0 = pc()
                dyn.update(q, dq)
                J = dyn.frame_jacobian(frame, 'pose')
                ns = null_projector_terms(dyn.mass(), J, tracker.update(J), dq)
                u_nom = states.tau_cmd[k] + states.r[k] - dyn.gravity()
                c0 = tt()
                t1 = pc()
                res = sup.step(ns, q_d - q, u_nom, head)
                t2 = pc()
                t_cpu.append(max(0, tt() - c0 - over))
                t_ns.append(t1 - t0)
                t_step.append(t2 - t1)
                t_qp.append(res.qp_time_us * 1e3)
                t_solve.append(res.solve_time_us * 1e3)
                statuses[res.status.value] = statuses.get(res.status.value, 0) + 1
                dmin = min(dmin, float(res.distance_min))
            return t_ns, t_step, t_cpu, t_qp, t_solve, statuses, dmin, len(sup.row_names)
        run(idx[:50])
        t_ns, t_step, t_cpu, t_qp, t_solve, statuses, dmin, rows = run(idx)
    except Exception as e:  # noqa: BLE001 - an in-progress module may not run yet
        return {'available': False, 'reason': f'SafetySupervisor did not run: {type(e).__name__}: {e}'}
    fin = lambda xs: [x for x in xs if math.isfinite(x)]  # noqa: E731
    step = _stats_us(t_step)
    step['cpu_p50_us'], step['cpu_p99_us'] = _stats_us(t_cpu)['p50_us'], _stats_us(t_cpu)['p99_us']
    qp = _stats_us(fin(t_qp))
    solve = _stats_us(fin(t_solve))
    return {
        'available': True, 'robot': desc.name, 'task': f'{frame} pose (6-D)', 'capsules': len(caps),
        'qp_rows': rows, 'head_position': head.tolist(), 'closest_distance_m': round(dmin, 4),
        'statuses': statuses, 'ticks': int(len(idx)),
        'rows': {
            'supervisor_step': dict(step, what='SafetySupervisor.step: barrier rows + tank + QP + checks'),
            'supervisor_qp': dict(qp, what='SCBFQP.solve: row scaling, solve (exact kernel or ProxSuite), '
                                  'residual check'),
            'proxsuite_solve': dict(solve, what="the QP solver's own solve time (qp_solver exact: the kernel; "
                                   "proxsuite: ProxSuite's)"),
            'nullspace_terms': dict(_stats_us(t_ns), what='dyn.update + pose Jacobian + null basis + projector terms'),
        },
        'ratio_qp_to_solve_p50': round(qp['p50_us'] / solve['p50_us'], 2) if solve['p50_us'] > 0 else math.nan,
    }


def seed2_loop(name: str = 'seed2_ns_qp', seconds: float | None = None, *, timed: bool = True,
               control_period: float | None = None) -> dict:
    """The seed-2 closed loop in one process, as robot_impedance.seed2.run_inprocess
    runs it (the ROS graph's order: head at the state's time, the scbf_supervisor's
    tick, the controller's law with the supervisor's delta, the simulator's step),
    for ``seconds`` of scenario ``name``. With ``timed`` each stage is timed per
    tick; the loop's wall time (setup excluded) gives the in-process real-time factor."""
    from sim_bridge.scene import load_scene
    from sim_bridge.simulator import sanitize_command

    from . import seed2
    from .laws import LawInput
    sc = seed2._scenario(name)
    simp = sc['nodes']['sim_bridge']
    over = {'duration': seconds if seconds is not None else simp.get('duration')}
    if control_period is not None:
        over['control_period'] = control_period
    scene = load_scene(simp['scene'], **{k: v for k, v in over.items() if v is not None})
    t_setup = time.perf_counter()
    sim, head, dyn, law, sdyn, slaw, sup = seed2.build_graph(sc, scene)
    setup = time.perf_counter() - t_setup
    pc, tt = time.perf_counter_ns, time.thread_time_ns
    over_ns = _clock_overhead_ns() if timed else 0
    T = {k: [] for k in ('supervisor_tick', 'supervisor_step', 'supervisor_step_cpu', 'supervisor_qp',
                         'proxsuite_solve', 'controller_tick', 'simulator_step')}
    statuses = {}
    st = sim.state()
    t_end = int(round(scene.duration * 1e9))
    steps = 0
    w0 = time.perf_counter()
    while True:
        t = st.t_ns * 1e-9
        h = np.asarray(head.position(t), dtype=float)
        sim.set_head(h)
        h_vel = np.asarray(head.velocity(t), dtype=float)   # the node differences poses: not its cost
        t0 = pc()
        sdyn.update(st.q, st.dq)
        tau_d, terms, dq_err = slaw.nominal(LawInput(t, st.q, st.dq))
        k_d = tau_d - sdyn.gravity()
        c0 = tt() if timed else 0
        t1 = pc()
        res = sup.step(terms, dq_err, k_d, h, head_vel=h_vel)
        t2 = pc()
        c1 = tt() if timed else 0
        dyn.update(st.q, st.dq)
        delta = tuple(res.z) if law.needs_supervisor else None
        tau = law.compute(LawInput(t, st.q, st.dq, None, delta))
        t3 = pc()
        if timed:
            T['supervisor_tick'].append(t2 - t0)
            T['supervisor_step'].append(t2 - t1)
            T['supervisor_step_cpu'].append(max(0, c1 - c0 - over_ns))
            T['supervisor_qp'].append(res.qp_time_us * 1e3)
            T['proxsuite_solve'].append(res.solve_time_us * 1e3)
            T['controller_tick'].append(t3 - t2)
        statuses[res.status.value] = statuses.get(res.status.value, 0) + 1
        if st.t_ns >= t_end:
            break
        t4 = pc()
        st = sim.step(sanitize_command(tau, sim.tau_max)[0])
        if timed:
            T['simulator_step'].append(pc() - t4)
        steps += 1
    wall = time.perf_counter() - w0
    return {'scenario': name, 'robot': sim.desc.name, 'control_period_s': scene.control_period,
            'capsules': len(sup.capsules), 'qp_rows': len(sup.row_names), 'statuses': statuses, 'steps': steps,
            'wall_s': wall, 'setup_s': setup, 'timings_ns': T}


def seed2_supervisor_benchmark(ticks: int = 9000, name: str = 'seed2_ns_qp') -> dict:
    """The scbf_supervisor's per-tick compute as the node does it (Panda, seed-2
    scene and head trajectory, SafetySupervisor on every state), and the controller's
    tick with the supervisor's delta; {'available': False} when seed 2 is missing."""
    try:
        from .scenario import load_scenario
        load_scenario(name)
        first = seed2_loop(name, 0.05)  # warm-up (imports, first solves)
        period = first['control_period_s']
        r = seed2_loop(name, ticks * period)
    except Exception as e:  # noqa: BLE001 - seed 2 missing or mid-edit
        return {'available': False, 'reason': f'{type(e).__name__}: {e}'}
    T = r['timings_ns']
    fin = lambda xs: [x for x in xs if math.isfinite(x)]  # noqa: E731
    step = _stats_us(T['supervisor_step'])
    cpu = _stats_us(T['supervisor_step_cpu'])
    step['cpu_p50_us'], step['cpu_p99_us'] = cpu['p50_us'], cpu['p99_us']
    qp, solve = _stats_us(fin(T['supervisor_qp'])), _stats_us(fin(T['proxsuite_solve']))
    return {
        'available': True, 'scenario': name, 'robot': r['robot'], 'capsules': r['capsules'], 'qp_rows': r['qp_rows'],
        'statuses': r['statuses'], 'ticks': len(T['supervisor_step']),
        'rows': {
            'supervisor_step': dict(step, what='SafetySupervisor.step: barrier rows + tank + QP + checks'),
            'supervisor_qp': dict(qp, what='SCBFQP.solve: row scaling, solve (exact kernel or ProxSuite), '
                                  'residual check'),
            'proxsuite_solve': dict(solve, what="the QP solver's own solve time (qp_solver exact: the kernel; "
                                   "proxsuite: ProxSuite's)"),
            'supervisor_tick': dict(_stats_us(T['supervisor_tick']),
                                    what='dyn.update + law.nominal (null-space terms) + SafetySupervisor.step: '
                                    'the scbf_supervisor node\'s compute'),
            'controller_tick': dict(_stats_us(T['controller_tick']),
                                    what='dyn.update + law.compute with the delta (impedance_controller, '
                                    'cartesian_nullspace_compliance)'),
            'simulator_step_1ms': dict(_stats_us(T['simulator_step']), what='Simulator.step (panda_seed2 scene)'),
        },
        'ratio_qp_to_solve_p50': round(qp['p50_us'] / solve['p50_us'], 2) if solve['p50_us'] > 0 else math.nan,
    }


# ============================================================ 4. in-process loop

def scenario_names() -> list[str]:
    """The scenarios of config/scenarios whose nodes all have an executable."""
    from .resources import config_dir
    from .scenario import load_scenario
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
    from sim_bridge.scene import load_scene

    from .scenario import load_scenario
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
    from .scenario import load_scenario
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
    """robot_impedance.closed_loop for each scenario at ``rate_hz`` (default: the
    scenario's own rate, its robot's): steps per second (setup excluded: the wall
    time of a one-tick run is subtracted)."""
    from sim_bridge.scene import load_scene

    from .closed_loop import run_closed_loop
    from .controller_node import PARAMS
    from .scenario import load_scenario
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


# ============================================================ ROS graph runs

_MODULE_TO_EXE = {m: e for e, m in EXECUTABLES.items()}


def _read_proc_status(pid: int) -> dict | None:
    try:
        text = Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return None
    out = {}
    for line in text.splitlines():
        k, _, v = line.partition(':')
        if k in ('VmRSS', 'VmHWM'):
            out[k] = int(v.split()[0]) * 1024
    return out


def _read_pss(pid: int) -> int | None:
    try:
        for line in Path(f'/proc/{pid}/smaps_rollup').read_text().splitlines():
            if line.startswith('Pss:'):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _node_children() -> dict[int, str]:
    """pid -> executable of this process's child node processes."""
    me = os.getpid()
    out = {}
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / 'stat').read_text()
            ppid = int(stat[stat.rindex(')') + 2:].split()[1])
            if ppid != me:
                continue
            argv = (d / 'cmdline').read_bytes().split(b'\0')
        except (OSError, ValueError):
            continue
        for i, a in enumerate(argv[:-1]):
            if a == b'-m' and argv[i + 1].decode(errors='replace') in _MODULE_TO_EXE:
                out[int(d.name)] = _MODULE_TO_EXE[argv[i + 1].decode()]
                break
    return out


class GraphMonitor:
    """Watches a graph run from the side: sim/status (wall arrival time, counters)
    through its own small node, and every child node process's VmRSS / VmHWM / Pss
    from /proc, both in a background thread. Starts before the runner, stops after."""

    def __init__(self, sample_period: float = 0.5):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from .node_util import LATCHED_QOS
        self.context = Context()
        rclpy.init(context=self.context, args=[])
        self.node = rclpy.create_node('benchmark_monitor', context=self.context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.status: list[tuple[float, dict]] = []
        self.mem: dict[int, dict] = {}
        self.sample_period = sample_period
        self.node.create_subscription(DiagnosticStatus, 'sim/status', self._on_status, LATCHED_QOS)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='benchmark_monitor', daemon=True)
        self._thread.start()

    def _on_status(self, msg) -> None:
        d = {kv.key: kv.value for kv in msg.values}
        d['_message'] = msg.message
        self.status.append((time.monotonic(), d))

    def _run(self) -> None:
        next_sample = 0.0
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                break
            now = time.monotonic()
            if now >= next_sample:
                self._sample(now)
                next_sample = now + self.sample_period

    def _sample(self, now: float) -> None:
        periods = None
        if self.status:
            try:
                periods = int(self.status[-1][1].get('periods', 0))
            except ValueError:
                periods = None
        for pid, exe in _node_children().items():
            st = _read_proc_status(pid)
            if not st:
                continue
            m = self.mem.setdefault(pid, {'exe': exe, 'samples': []})
            m['samples'].append((now, st.get('VmRSS', 0), st.get('VmHWM', 0), _read_pss(pid), periods))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        import rclpy
        rclpy.shutdown(context=self.context)

    # ------------------------------------------------------------ results
    def stepping(self) -> list[tuple[float, float, int]]:
        """(wall, sim_time, periods) of every status while the simulator stepped."""
        out = []
        for wall, d in self.status:
            try:
                out.append((wall, float(d['sim_time']), int(d['periods'])))
            except (KeyError, ValueError):
                continue
        return [x for x in out if x[2] > 0]

    def rtf(self) -> dict:
        s = self.stepping()
        if len(s) < 2 or s[-1][0] <= s[0][0]:
            return {'rtf': math.nan, 'status_samples': len(s)}
        (w0, t0, p0), (w1, t1, p1) = s[0], s[-1]
        return {'rtf': round((t1 - t0) / (w1 - w0), 3), 'stepping_wall_s': round(w1 - w0, 3),
                'stepping_sim_s': round(t1 - t0, 6), 'periods_per_s': round((p1 - p0) / (w1 - w0), 1),
                'status_samples': len(s)}

    def memory(self, warmup_s: float = 5.0) -> dict:
        """Per node: peak VmHWM, VmRSS after the warm-up and at the end of stepping."""
        s = self.stepping()
        nodes = {}
        if s:
            t_start, t_end = s[0][0] + warmup_s, s[-1][0]
        else:
            t_start, t_end = -math.inf, math.inf
        for pid, m in sorted(self.mem.items(), key=lambda kv: kv[1]['exe']):
            smp = m['samples']
            if not smp:
                continue
            during = [x for x in smp if t_start <= x[0] <= t_end] or smp
            first, last = during[0], during[-1]
            span = max(last[0] - first[0], 1e-9)
            growth = last[1] - first[1]
            # Trend: peak RSS of the last quarter of the window against that of the
            # first quarter. A bounded buffer (the recorder's chunk, queues) gives a
            # sawtooth whose peaks stay level; a leak raises them.
            qn = max(1, len(during) // 4)
            trend = max(x[1] for x in during[-qn:]) - max(x[1] for x in during[:qn])
            pss = [x[3] for x in during if x[3] is not None]
            nodes[m['exe']] = {
                'pid': pid, 'vmhwm_bytes': max(x[2] for x in smp), 'rss_start_bytes': first[1],
                'rss_end_bytes': last[1], 'rss_growth_bytes': growth,
                'rss_growth_mib_per_min': round(growth / 2 ** 20 / span * 60.0, 3),
                'rss_trend_bytes': trend, 'pss_end_bytes': pss[-1] if pss else None, 'window_s': round(span, 1),
                'samples': len(during),
                'grew': bool(growth > GROWTH_TOLERANCE_BYTES and trend > GROWTH_TOLERANCE_BYTES),
            }
        total_hwm = sum(n['vmhwm_bytes'] for n in nodes.values())
        total_pss = sum(n['pss_end_bytes'] or 0 for n in nodes.values())
        return {'nodes': nodes, 'total_vmhwm_bytes': total_hwm, 'total_pss_end_bytes': total_pss,
                'any_grew': any(n['grew'] for n in nodes.values()), 'warmup_s': warmup_s,
                'growth_tolerance_bytes': GROWTH_TOLERANCE_BYTES}


def _variant(name: str, rate_hz: int, folder: Path, mode: str) -> Path:
    """A copy of scenario ``name`` with sim_bridge's control_period 1/rate_hz (and a
    finer status period, for the real-time factor), written into ``folder``."""
    from .scenario import scenario_path
    data = yaml.safe_load(scenario_path(name).read_text()) or {}
    data = copy.deepcopy(data)
    data['name'] = name
    sim = data['nodes']['sim_bridge'] = dict(data['nodes'].get('sim_bridge') or {})
    sim['control_period'] = 1.0 / rate_hz
    sim['status_period'] = 0.1
    path = folder / f'{name}_{mode}_{rate_hz}hz.yaml'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _graph_run(name: str, rate_hz: int, mode: str, seconds: float, folder: Path, domain_id: int | None,
               warmup_s: float = 5.0, compose: bool = False) -> dict:
    from .scenario import run
    path = _variant(name, rate_hz, folder / 'scenarios', mode)
    out = folder / (f'{name}_{mode}_{rate_hz}hz' + ('_composed' if compose else ''))
    if domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    load0 = os.getloadavg()[0]
    mon = GraphMonitor()
    try:
        summary = run(str(path), out=out, mode=mode, duration=seconds, domain_id=domain_id, report=False,
                      quiet=True, timeout=max(600.0, 20 * seconds), compose=compose)
        err = None
    except Exception as e:  # noqa: BLE001 - one failed run must not end the benchmark
        summary, err = {}, f'{type(e).__name__}: {e}'
    finally:
        mon.stop()
    st = summary.get('sim_status', {})

    def num(key, cast=float):
        try:
            return cast(st[key])
        except (KeyError, ValueError):
            return math.nan
    periods, late = num('periods', int), num('late', int)
    res = {
        'scenario': name, 'mode': mode, 'rate_hz': rate_hz, 'composed': compose, 'sim_seconds': seconds,
        'out': str(out),
        'ok': bool(summary.get('ok')) and err is None, 'error': err,
        'exit_codes': summary.get('exit_codes'), 'wall_time_s': summary.get('wall_time_s'),
        'periods': periods, 'late': late, 'safe_periods': num('safe_periods', int),
        'late_fraction': (late / periods) if isinstance(periods, int) and periods > 0 else math.nan,
        'latency_p50_us': num('latency_p50_us'), 'latency_p99_us': num('latency_p99_us'),
        'latency_max_us': num('latency_max_us'), 'fault': st.get('fault', ''),
        'loadavg_1min_before': round(load0, 2), 'loadavg_1min_after': round(os.getloadavg()[0], 2),
    }
    res.update(mon.rtf())
    res['memory'] = mon.memory(warmup_s=warmup_s)
    return res


def _rates_for(name: str, rates, other: bool) -> list[int]:
    if rates:
        return list(rates)
    own = scenario_rate(name)['rate_hz']
    return [own] + ([r for r in sorted(set(PAPER_RATE_HZ.values()), reverse=True) if r != own] if other else [])


def lockstep_benchmark(names, seconds: float = 5.0, rates=None, folder: Path | None = None,
                       domain_id: int | None = None, say=print, compose: bool = False, other_rate: bool = True,
                       floor: dict | None = None) -> list[dict]:
    """Lockstep real-time factor of each scenario at its robot's rate (and, with
    ``other_rate``, at the other paper rate, as information; ``rates`` overrides
    both), every node a process (``compose``: the nodes but the recorder in one
    process). With ``floor`` (floor_benchmark's result) each row has its tick as a
    multiple of the floor for its hops."""
    folder = Path(folder) if folder is not None else _default_folder()
    rows = []
    how = ', composed' if compose else ''
    for name in names:
        sr = scenario_rate(name)
        for rate in _rates_for(name, rates, other_rate):
            say(f'  lockstep {name} at {rate} Hz{how}, {seconds:g} s simulated ...')
            r = _graph_run(name, rate, 'lockstep', seconds, folder / 'lockstep', domain_id, warmup_s=0.0,
                           compose=compose)
            r.update(robot=sr['robot'], robot_rate_hz=sr['rate_hz'], at_robot_rate=rate == sr['rate_hz'],
                     hops=sr['hops'])
            _floor_ratio(r, floor)
            rows.append(r)
            say(f'    real-time factor {r.get("rtf", math.nan):.2f}' + ('' if r['ok'] else f'  FAILED: {r["error"]}'))
    return rows


def _floor_ratio(r: dict, floor: dict | None) -> None:
    """A lockstep row's wall time per tick and its multiple of the floor (hops/2 round trips)."""
    rtf = r.get('rtf', math.nan)
    r['tick_us'] = round(1e6 / (rtf * r['rate_hz']), 1) if math.isfinite(rtf) and rtf > 0 else math.nan
    p50 = (floor or {}).get('p50_us', math.nan) if (floor or {}).get('ok') else math.nan
    r['floor_tick_us'] = round(p50 * r['hops'] / 2, 1) if math.isfinite(p50) else math.nan
    r['x_floor'] = round(r['tick_us'] / r['floor_tick_us'], 2) \
        if math.isfinite(r['tick_us']) and math.isfinite(r['floor_tick_us']) and r['floor_tick_us'] > 0 else math.nan


def realtime_benchmark(name: str, seconds: float = 60.0, rates=None, folder: Path | None = None,
                       domain_id: int | None = None, say=print, compose: bool = False) -> list[dict]:
    """Real-time mode of scenario ``name`` at each rate (default its robot's):
    latency, late periods, memory (``compose``: as lockstep_benchmark)."""
    folder = Path(folder) if folder is not None else _default_folder()
    rows = []
    sr = scenario_rate(name)
    for rate in _rates_for(name, rates, False):
        say(f'  realtime {name} at {rate} Hz{", composed" if compose else ""}, {seconds:g} s ...')
        r = _graph_run(name, rate, 'realtime', seconds, folder / 'realtime', domain_id,
                       warmup_s=min(5.0, 0.2 * seconds), compose=compose)
        r.update(robot=sr['robot'], robot_rate_hz=sr['rate_hz'], at_robot_rate=rate == sr['rate_hz'],
                 period_us=1e6 / rate)
        rows.append(r)
        say(f'    latency p99 {r["latency_p99_us"]:.0f} µs, late {r["late"]}/{r["periods"]}'
            + ('' if r['ok'] else f'  FAILED: {r["error"]}'))
    return rows


def floor_benchmark(ticks: int = 2000, domain_id: int | None = None, robot: str = 'lwr4') -> dict:
    """The floor of a lockstep tick, measured now: robot_impedance.roundtrip (a bare
    two-process rclpy round trip, raw CDR, CONTROL_QOS, the nodes' wait sets)."""
    from .roundtrip import measure_roundtrip
    return measure_roundtrip(ticks, robot, domain_id)


def qp_benchmark(n: int = 2000, seed: int = 20240614 + 8) -> dict:
    """SCBFQP.solve with ProxSuite on supervisor-sized problems (8 links + tank + 2
    positivity rows, rows varying slowly), wall time per solve and ProxSuite's own
    solve time: the figure test_scbf.py used to assert (median < 5 ms)."""
    from .scbf import SCBFQP, QPStatus, positivity_rows
    rng = np.random.default_rng(seed)
    qp = SCBFQP(11, 1.0)
    C = rng.normal(size=(9, 2))
    u = C @ np.array((1.0, -0.5)) + rng.uniform(0.0, 0.5, 9)
    A_kd, b_kd = positivity_rows(10.0, 2.0, 0.01, 0.01)
    C, u = np.vstack((C, A_kd)), np.concatenate((u, b_kd))
    wall, prox, solved = [], [], 0
    pc = time.perf_counter_ns
    for k in range(n):
        Ck = C * (1 + 0.01 * math.sin(0.01 * k))
        uk = u + 0.01 * math.cos(0.013 * k)
        t0 = pc()
        sol = qp.solve(Ck, uk)
        wall.append(pc() - t0)
        solved += sol.status is QPStatus.SOLVED
        if sol.solve_time_us is not None:
            prox.append(sol.solve_time_us * 1e3)
    return {'solve': dict(_stats_us(wall), what='SCBFQP.solve (ProxSuite), 13 rows, 2 variables'),
            'proxsuite_solve': dict(_stats_us(prox), what="ProxSuite's own solve time"),
            'solved': solved, 'n': n, 'solver': sol.solver}


def _default_folder() -> Path:
    return REPO_ROOT / 'out' / 'benchmark' / datetime.now().strftime('%Y%m%d-%H%M%S')


_SUBSCRIBER = """
import sys, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy, DurabilityPolicy
from sensor_msgs.msg import JointState
from robot_impedance.node_util import CONTROL_QOS
kind, topic = sys.argv[1], sys.argv[2]
qos = CONTROL_QOS if kind == 'control_qos' else QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
rclpy.init(args=[])
node = rclpy.create_node('benchmark_subscriber')
node.create_subscription(JointState, topic, lambda m: None, qos)
try:
    rclpy.spin(node)
except Exception:
    pass
"""


def publish_benchmark(n: int = 1000, subscribers=(0, 1, 2), domain_id: int | None = None) -> dict:
    """What one ``publish()`` of a 7-joint JointState costs the publishing thread,
    with 0, 1 or 2 subscriber processes (plain rclpy nodes), with the project's
    CONTROL_QOS (reliable, keep-last 100) and with best effort keep-last 1; one
    publish per millisecond, as at 1 kHz."""
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from .msgconv import fill_joint_state, make_joint_state
    from .node_util import CONTROL_QOS
    from .procs import ros_isolation_env
    import subprocess
    if domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    env = ros_isolation_env(domain_id)
    qos = {'control_qos': CONTROL_QOS,
           'best_effort_1': QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                       reliability=ReliabilityPolicy.BEST_EFFORT,
                                       durability=DurabilityPolicy.VOLATILE)}
    ctx = Context()
    rclpy.init(context=ctx, args=[])
    node = rclpy.create_node('benchmark_publisher', context=ctx, start_parameter_services=False)
    msg = make_joint_state([f'j{i}' for i in range(7)])
    fill_joint_state(msg, 1, np.ones(7), np.ones(7), np.ones(7))
    out = {}
    try:
        for kind, profile in qos.items():
            for nsub in subscribers:
                topic = f'benchmark_pub_{kind}_{nsub}'
                pub = node.create_publisher(JointState, topic, profile)
                subs = [subprocess.Popen([sys.executable, '-c', _SUBSCRIBER, kind, topic], env=env,
                                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                        for _ in range(nsub)]
                try:
                    deadline = time.monotonic() + 30.0
                    while pub.get_subscription_count() < nsub and time.monotonic() < deadline:
                        time.sleep(0.05)
                    matched = pub.get_subscription_count()
                    time.sleep(0.3)
                    a = []
                    pc = time.perf_counter_ns
                    for _ in range(n):
                        t0 = pc()
                        pub.publish(msg)
                        a.append(pc() - t0)
                        time.sleep(0.001)
                    out[f'{kind}/{nsub}_subscribers'] = dict(_stats_us(a), qos=kind, subscribers=matched)
                finally:
                    for p in subs:
                        p.terminate()
                    for p in subs:
                        try:
                            p.wait(timeout=5)
                        except subprocess.TimeoutExpired:
                            p.kill()
                    node.destroy_publisher(pub)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    return out


# ============================================================ goals and the table

def _fmt(x, nd=1) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return 'n/a'
    return f'{x:.{nd}f}'


def _judged(ok: bool, short: bool):
    """A goal stated over a duration: missed is missed, met over a shorter run is not judged."""
    return False if not ok else (None if short else True)


def evaluate_goals(res: dict) -> list[dict]:
    """One row per goal: the figure, the goal and MET / NOT MET (or NOT MEASURED)."""
    G = GOALS
    out = []

    def add(goal, figure, met, detail=''):
        out.append({'goal': goal, 'figure': figure, 'met': met, 'detail': detail,
                    'verdict': 'MET' if met is True else ('NOT MET' if met is False else 'NOT MEASURED')})
    rows = (res.get('compute') or {}).get('rows', {})
    for law in LAW_NAMES:
        if law in rows:
            p99 = rows[law]['p99_us']
            add(f'{law}: per-tick compute p99 <= {G["law_p99_us"]:g} us',
                f'{_fmt(p99)} us (p50 {_fmt(rows[law]["p50_us"])} us, CPU-time p99 {_fmt(rows[law]["cpu_p99_us"])} us)',
                p99 <= G['law_p99_us'])
        else:
            add(f'{law}: per-tick compute p99 <= {G["law_p99_us"]:g} us', 'n/a', None)
    s2 = res.get('supervisor_seed2') or {}
    if s2.get('available'):
        ct = s2['rows']['controller_tick']
        add(f'cartesian_nullspace_compliance (seed 2, {s2["robot"]}, with the delta): per-tick compute p99 <= '
            f'{G["law_p99_us"]:g} us', f'{_fmt(ct["p99_us"])} us (p50 {_fmt(ct["p50_us"])} us)',
            ct['p99_us'] <= G['law_p99_us'])
        st = s2['rows']['supervisor_step']
        add(f'supervisor step p99 <= {G["supervisor_p99_us"]:g} us (as the node: {s2["robot"]}, {s2["scenario"]})',
            f'{_fmt(st["p99_us"])} us (p50 {_fmt(st["p50_us"])} us, CPU-time p99 {_fmt(st.get("cpu_p99_us"))} us; '
            f'QP alone p50 {_fmt(s2["rows"]["supervisor_qp"]["p50_us"])} us, '
            f'p99 {_fmt(s2["rows"]["supervisor_qp"]["p99_us"])} us)', st['p99_us'] <= G['supervisor_p99_us'])
    elif 'supervisor_seed2' in res:
        add(f'supervisor step p99 <= {G["supervisor_p99_us"]:g} us (as the node, seed 2)', 'not available', None,
            s2.get('reason', ''))
    sup = res.get('supervisor') or {}
    if sup.get('available'):
        p99 = sup['rows']['supervisor_step']['p99_us']
        qp = sup['rows']['supervisor_qp']['p99_us']
        st = sup['rows']['supervisor_step']
        add(f'supervisor step p99 <= {G["supervisor_p99_us"]:g} us (lwr4, seed-1 states)',
            f'{_fmt(p99)} us (p50 {_fmt(st["p50_us"])} us, CPU-time p99 {_fmt(st.get("cpu_p99_us"))} us; '
            f'QP alone p50 {_fmt(sup["rows"]["supervisor_qp"]["p50_us"])} us, p99 {_fmt(qp)} us)',
            p99 <= G['supervisor_p99_us'])
    else:
        add(f'supervisor step p99 <= {G["supervisor_p99_us"]:g} us', 'not available', None, sup.get('reason', ''))
    for key, layout in (('lockstep', ''), ('lockstep_composed', ' (composed, beside the goal)')):
        ls = [r for r in res.get(key) or [] if r.get('at_robot_rate', True)]
        if ls:
            ok = [r['ok'] and math.isfinite(r.get('rtf', math.nan)) and r['rtf'] >= G['lockstep_rtf'] for r in ls]
            worst = min(ls, key=lambda r: r['rtf'] if math.isfinite(r.get('rtf', math.nan)) else -1)
            add(f'lockstep >= {G["lockstep_rtf"]:g}x real time at each robot\'s rate, recording on (every '
                f'scenario){layout}', f'worst {_fmt(worst.get("rtf"), 2)}x ({worst["scenario"]} at '
                f'{worst["rate_hz"]} Hz); {sum(ok)} of {len(ok)} scenarios at >= {G["lockstep_rtf"]:g}x', all(ok))
            if key == 'lockstep':
                two = [r for r in ls if r.get('hops') == 2]
                fin = [r for r in two if math.isfinite(r.get('x_floor', math.nan))]
                if two and len(fin) == len(two):
                    w = max(fin, key=lambda r: r['x_floor'])
                    add(f'lockstep tick <= {G["lockstep_floor_ratio_two_hop"]:g}x the measured floor (two-hop '
                        f'graphs)', f'worst {_fmt(w["x_floor"], 2)}x ({w["scenario"]}: {_fmt(w["tick_us"], 0)} us '
                        f'per tick, floor {_fmt(w["floor_tick_us"], 0)} us)',
                        all(r['ok'] and r['x_floor'] <= G['lockstep_floor_ratio_two_hop'] for r in two))
                else:
                    add(f'lockstep tick <= {G["lockstep_floor_ratio_two_hop"]:g}x the measured floor (two-hop '
                        f'graphs)', 'floor not measured' if two else 'no two-hop scenario run', None)
        elif key == 'lockstep':
            add(f'lockstep >= {G["lockstep_rtf"]:g}x real time at each robot\'s rate', 'not measured', None)
    for key, layout in (('realtime', ''), ('realtime_composed', ' (composed)')):
        rt = [r for r in res.get(key) or [] if r.get('at_robot_rate', True)]
        for r in rt:
            short = r['sim_seconds'] < G['realtime_goal_seconds']
            note = f' over {r["sim_seconds"]:g} s (the goal is over {G["realtime_goal_seconds"]:g} s)' if short else ''
            bound = G['realtime_latency_p99_period_fraction'] * 1e6 / r['rate_hz']
            lat_ok = r['ok'] and math.isfinite(r['latency_p99_us']) and r['latency_p99_us'] < bound
            late_ok = r['ok'] and math.isfinite(r['late_fraction']) and r['late_fraction'] < G['realtime_late_fraction']
            add(f'real time {r["scenario"]} at {r["rate_hz"]} Hz{layout}: latency p99 < {bound:g} us (half a period)',
                f'{_fmt(r["latency_p99_us"])} us{note}', _judged(lat_ok, short),
                'too short to judge' if short and lat_ok else '')
            add(f'real time {r["scenario"]} at {r["rate_hz"]} Hz{layout}: late periods < '
                f'{100 * G["realtime_late_fraction"]:g} %',
                f'{_fmt(100 * r["late_fraction"], 3)} % ({r["late"]}/{r["periods"]}){note}',
                _judged(late_ok, short), 'too short to judge' if short and late_ok else '')
        if not rt and key == 'realtime':
            add('real time at each robot\'s rate: latency and late periods', 'not measured', None)
    ip = res.get('inprocess') or {}
    if ip:
        for group, goal, pick in (('gravity, seed 1, co-manipulation', G['inprocess_rtf'],
                                   lambda v: not v.get('supervisor')),
                                  ('seed 2', G['inprocess_rtf_seed2'], lambda v: v.get('supervisor'))):
            rows = {k: v for k, v in ip.items() if pick(v) or (v.get('available') is False and
                                                             (('seed2' in k) == (group == 'seed 2')))}
            if not rows:
                continue
            fin = {k: v for k, v in rows.items() if math.isfinite(v.get('rtf', math.nan) or math.nan)}
            missing = sorted(set(rows) - set(fin))
            if not fin:
                add(f'in-process >= {goal:g}x real time ({group})', f'not run: {missing}', None)
                continue
            worst = min(fin, key=lambda k: fin[k]['rtf'])
            add(f'in-process >= {goal:g}x real time at the robot\'s rate ({group})',
                f'worst {_fmt(fin[worst]["rtf"], 2)}x ({worst} at {fin[worst]["rate_hz"]} Hz)'
                + (f'; not run: {missing}' if missing else ''),
                all(v['rtf'] >= goal for v in fin.values()) and not missing)
    else:
        add('in-process real time factor', 'not measured', None)
    add(f'comanip all <= {G["comanip_all_seconds"]:g} s', 'not run by the benchmark (its wall time is in '
        'out/comanip/<time>/results.json, meta.wall_s)', None)
    mem = res.get('memory') or {}
    if mem.get('nodes'):
        tot = mem['total_vmhwm_bytes']
        add(f'whole graph peak memory < {G["graph_memory_bytes"] / 2 ** 30:g} GiB',
            f'{tot / 2 ** 20:.0f} MiB (sum of VmHWM of {len(mem["nodes"])} nodes)', tot < G['graph_memory_bytes'])
        grew = [k for k, v in mem['nodes'].items() if v['grew']]
        big = max(mem['nodes'], key=lambda k: mem['nodes'][k]['rss_growth_bytes'])
        nb = mem['nodes'][big]
        add(f'no node growing (RSS after warm-up vs end of the real-time run, tolerance '
            f'{GROWTH_TOLERANCE_BYTES / 2 ** 20:g} MiB)',
            ', '.join(f'{k} +{mem["nodes"][k]["rss_growth_bytes"] / 2 ** 20:.2f} MiB (peak trend '
                      f'+{mem["nodes"][k]["rss_trend_bytes"] / 2 ** 20:.2f} MiB)' for k in grew) or
            f'largest: {big} +{nb["rss_growth_bytes"] / 2 ** 20:.2f} MiB end vs start, peak trend '
            f'+{nb["rss_trend_bytes"] / 2 ** 20:.2f} MiB, over {nb["window_s"]:g} s', not grew)
    else:
        add('whole graph < 1.5 GiB and no node growing', 'not measured', None)
    return out


def format_report(res: dict) -> str:
    L = []
    m = res.get('meta', {})
    L.append(f'robot_impedance benchmark  {m.get("time", "")}  host {m.get("host", "")} '
             f'({m.get("cpus", "?")} CPUs; load {m.get("loadavg_start", "?")} -> {m.get("loadavg_end", "?")})')
    c = res.get('compute')
    if c:
        s = c['states']
        L.append('')
        L.append(f'1. Per-tick compute, {c["ticks"]} ticks on {s["states"]} states of {s["scenario"]} in process '
                 f'({s["robot"]}, {100 * s["contact_fraction"]:.0f} % in contact) [us]')
        L.append(f'   {"":28s} {"p50":>8s} {"p99":>8s} {"max":>8s} {"cpu p99":>8s}   {"floor p50":>9s} '
                 f'{"floor p99":>9s}  {"x floor":>7s}  goal p99')
        for name, r in c['rows'].items():
            goal = f'<= {GOALS["law_p99_us"]:g}' if name in LAW_NAMES else '-'
            verdict = ('' if name not in LAW_NAMES else
                       ('  MET' if r['p99_us'] <= GOALS['law_p99_us'] else '  NOT MET'))
            L.append(f'   {name:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s} {_fmt(r["max_us"]):>8s} '
                     f'{_fmt(r["cpu_p99_us"]):>8s}   {_fmt(r["floor"]["p50_us"]):>9s} {_fmt(r["floor"]["p99_us"]):>9s}  '
                     f'{_fmt(r["ratio_p50"], 1):>7s}  {goal}{verdict}')
        sup = res.get('supervisor') or {}
        if sup.get('available'):
            for name, r in sup['rows'].items():
                goal = f'<= {GOALS["supervisor_p99_us"]:g}' if name == 'supervisor_step' else '-'
                verdict = ('' if name != 'supervisor_step' else
                           ('  MET' if r['p99_us'] <= GOALS['supervisor_p99_us'] else '  NOT MET'))
                L.append(f'   {name:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s} {_fmt(r["max_us"]):>8s} '
                         f'{_fmt(r.get("cpu_p99_us")):>8s}   {"":>9s} {"":>9s}  {"":>7s}  {goal}{verdict}')
            L.append(f'   (supervisor: {sup["robot"]} {sup["task"]}, {sup["capsules"]} capsules, {sup["qp_rows"]} QP rows, '
                     f'head {sup["closest_distance_m"]} m from the arm; statuses {sup["statuses"]}; '
                     f'QP / ProxSuite solve {sup["ratio_qp_to_solve_p50"]}x)')
        else:
            L.append(f'   supervisor step: not available ({sup.get("reason", "")})')
        s2 = res.get('supervisor_seed2') or {}
        if s2.get('available'):
            L.append(f'   as the scbf_supervisor node does it: {s2["robot"]}, {s2["scenario"]} in process, {s2["ticks"]} '
                     f'ticks, {s2["capsules"]} capsules, {s2["qp_rows"]} QP rows; statuses {s2["statuses"]}; '
                     f'QP / ProxSuite solve {s2["ratio_qp_to_solve_p50"]}x')
            for name, r in s2['rows'].items():
                goal = f'<= {GOALS["supervisor_p99_us"]:g}' if name == 'supervisor_step' else '-'
                verdict = ('' if name != 'supervisor_step' else
                           ('  MET' if r['p99_us'] <= GOALS['supervisor_p99_us'] else '  NOT MET'))
                L.append(f'   {"seed2 " + name:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s} '
                         f'{_fmt(r["max_us"]):>8s} {_fmt(r.get("cpu_p99_us")):>8s}   {"":>9s} {"":>9s}  {"":>7s}  '
                         f'{goal}{verdict}')
        elif 'supervisor_seed2' in res:
            L.append(f'   seed-2 supervisor (as the node): not available ({s2.get("reason", "")})')
        qpb = res.get('qp')
        if qpb:
            for name, r in (('scbf_qp_proxsuite', qpb['solve']), ('proxsuite_own_solve', qpb['proxsuite_solve'])):
                L.append(f'   {name:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s} {_fmt(r["max_us"]):>8s}   '
                         f'{r["what"]} ({qpb["solved"]}/{qpb["n"]} solved)')
        L.append('   other per-tick costs:')
        for name, r in c.get('extras', {}).items():
            if r.get('available', True) is False:
                L.append(f'   {name:28s} not available ({r.get("reason")})')
            else:
                L.append(f'   {name:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s} {_fmt(r["max_us"]):>8s}   {r["what"]}')
    fl = res.get('floor')
    if fl:
        L.append('')
        if fl.get('ok'):
            L.append(f'0. The floor: a bare two-process rclpy round trip (raw CDR {fl["state_bytes"]} B state, '
                     f'{fl["command_bytes"]} B command, {fl["qos"]}, wait sets), {fl["n"]} ticks: p50 '
                     f'{_fmt(fl["p50_us"])} us, p99 {_fmt(fl["p99_us"])} us, max {_fmt(fl["max_us"])} us '
                     f'(load {fl["loadavg_1min_before"]} -> {fl["loadavg_1min_after"]}); lockstep at the floor: '
                     f'{fl["floor_rtf"]["500"]}x at 500 Hz, {fl["floor_rtf"]["1000"]}x at 1 kHz (two hops)')
        else:
            L.append(f'0. The floor: not measured ({fl.get("error")})')
    for key, title in (('lockstep', '2. Lockstep, every node a process'),
                       ('lockstep_composed', '2b. Lockstep, composed: the nodes in one process, the recorder in its '
                        'own (not the goal\'s layout)')):
        ls = res.get(key)
        if not ls:
            continue
        L.append('')
        L.append(f'{title} (real-time factor = simulated s / wall s while stepping; * = the robot\'s rate, '
                 f'the others for information)')
        L.append(f'   {"scenario":20s} {"rate":>7s} {"RTF":>6s} {"tick":>7s} {"hops":>4s} {"x floor":>7s} '
                 f'{"lat p50":>8s} {"lat p99":>8s}  goal (robot rate)')
        for r in ls:
            goal = ''
            star = r.get('at_robot_rate', True)
            if star:
                ok = r['ok'] and math.isfinite(r.get('rtf', math.nan)) and r['rtf'] >= GOALS['lockstep_rtf']
                goal = f'>= {GOALS["lockstep_rtf"]:g}x  ' + ('MET' if ok else 'NOT MET')
            err = '' if r['ok'] else f'  FAILED: {r["error"] or r.get("exit_codes")}'
            L.append(f'   {r["scenario"]:20s} {r["rate_hz"]:>5d}Hz{"*" if star else " "} {_fmt(r.get("rtf"), 2):>6s} '
                     f'{_fmt(r.get("tick_us"), 0):>5s}us {r.get("hops", ""):>4} {_fmt(r.get("x_floor"), 2):>7s} '
                     f'{_fmt(r["latency_p50_us"], 0):>6s}us {_fmt(r["latency_p99_us"], 0):>6s}us  {goal}{err}')
    for key, how in (('realtime', 'every node a process'), ('realtime_composed', 'composed: the nodes in one process')):
        rt = res.get(key)
        if not rt:
            continue
        L.append('')
        L.append(f'{"3." if key == "realtime" else "3b."} Real time ({how}), each scenario at its robot\'s rate')
        L.append(f'   {"scenario":20s} {"rate":>6s} {"seconds":>7s} {"held":>5s} {"lat p50":>8s} {"lat p99":>8s} '
                 f'{"lat max":>8s} {"late":>14s} {"safe":>5s}   (held = simulated s per wall s: < 1 when the bridge '
                 f'fell behind)')
        for r in rt:
            L.append(f'   {r["scenario"]:20s} {r["rate_hz"]:>4d}Hz {r["sim_seconds"]:>7g} {_fmt(r.get("rtf"), 2):>5s} '
                     f'{_fmt(r["latency_p50_us"], 0):>6s}us '
                     f'{_fmt(r["latency_p99_us"], 0):>6s}us {_fmt(r["latency_max_us"], 0):>6s}us '
                     f'{_fmt(100 * r["late_fraction"], 3):>7s}% {str(r["late"]) + "/" + str(r["periods"]):>6s} '
                     f'{r["safe_periods"]:>5}' + ('' if r['ok'] else f'  FAILED: {r["error"] or r.get("exit_codes")}'))
    msg = res.get('messaging')
    if msg:
        L.append('')
        L.append('Messaging: publish() of one 7-joint JointState, cost to the publishing thread [us] (p50, p99)')
        for k, r in msg.items():
            L.append(f'   {k:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s}  ({r["subscribers"]} matched)')
    bud = res.get('lockstep_budget')
    if bud:
        L.append('')
        L.append('   lockstep tick at the robot\'s rate [us]: wall per tick = state->command latency (p50) + sim side')
        for k, r in bud.items():
            extra = ', '.join(f'{kk} {vv}' for kk, vv in r.items() if 'compute' in kk)
            L.append(f'   {k:14s} {_fmt(r["wall_per_tick_us"], 0):>6s} = {_fmt(r["latency_p50_us"], 0):>6s} + '
                     f'{_fmt(r["sim_side_us"], 0):>6s}   ({extra})')
    ip = res.get('inprocess')
    if ip:
        L.append('')
        L.append('4. In-process closed loop (no ROS), each scenario at its robot\'s rate')
        for name, r in ip.items():
            if r.get('available') is False:
                L.append(f'   {name:14s} not run ({r.get("reason")})')
                continue
            goal = GOALS['inprocess_rtf_seed2'] if r.get('supervisor') else GOALS['inprocess_rtf']
            ok = r['rtf'] >= goal
            L.append(f'   {name:20s} {r["rate_hz"]:>5d}Hz {r["steps_per_s"]:>9.0f} steps/s  {r["rtf"]:>6.2f}x real time'
                     f'   goal >= {goal:g}x  {"MET" if ok else "NOT MET"}')
    mem = res.get('memory')
    if mem and mem.get('nodes'):
        L.append('')
        L.append(f'5. Memory of the graph, {mem.get("run", "")}')
        L.append(f'   {"node":22s} {"VmHWM":>9s} {"RSS start":>10s} {"RSS end":>9s} {"growth":>9s} {"trend":>9s} '
                 f'{"Pss end":>9s}')
        for name, n in mem['nodes'].items():
            L.append(f'   {name:22s} {n["vmhwm_bytes"] / 2 ** 20:>7.1f}Mi {n["rss_start_bytes"] / 2 ** 20:>8.1f}Mi '
                     f'{n["rss_end_bytes"] / 2 ** 20:>7.1f}Mi {n["rss_growth_bytes"] / 2 ** 20:>+7.2f}Mi '
                     f'{n["rss_trend_bytes"] / 2 ** 20:>+7.2f}Mi '
                     f'{(n["pss_end_bytes"] or 0) / 2 ** 20:>7.1f}Mi' + ('  GROWING' if n['grew'] else ''))
        L.append(f'   total VmHWM {mem["total_vmhwm_bytes"] / 2 ** 20:.0f} MiB (Pss {mem["total_pss_end_bytes"] / 2 ** 20:.0f}'
                 f' MiB: shared libraries counted once)')
    L.append('')
    L.append('Goals')
    for g in res.get('goals', []):
        L.append(f'   {g["verdict"]:12s} {g["goal"]}: {g["figure"]}' + (f'  ({g["detail"]})' if g['detail'] else ''))
    return '\n'.join(L)


# ============================================================ profiling

def _profiled_node_process(prof_dir: Path):
    """A NodeProcess whose command line runs the node's module under cProfile."""
    from .procs import NodeProcess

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
    ('laws / observers (own Python)', ('laws.py', 'observers.py', 'scbf.py', 'nullspace.py', 'capsules.py')),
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

    from . import scenario as scenario_mod
    from .closed_loop import run_closed_loop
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
    from sim_bridge.scene import load_scene

    from .controller_node import PARAMS
    from .scenario import load_scenario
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


# ============================================================ command

def _parse(argv):
    ap = argparse.ArgumentParser(prog='benchmark', description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='short durations and few ticks, the robot\'s rate only, '
                    'no composed runs (a smoke run, < 3 min)')
    ap.add_argument('--skip-ros', action='store_true', help='only the in-process parts (1 and 4)')
    ap.add_argument('--rt-seconds', type=float, help='real-time run length [s] (default 60; quick 5)')
    ap.add_argument('--lockstep-seconds', type=float, help='simulated seconds per lockstep run (default 5; quick 1)')
    ap.add_argument('--inprocess-seconds', type=float, help='simulated seconds of the in-process loop (default '
                    'the lockstep seconds)')
    ap.add_argument('--ticks', type=int, help='ticks per compute figure (default 9000; quick 1000)')
    ap.add_argument('--states-seconds', type=float, help='seconds of the seed-1 run the states come from '
                    '(default the scene\'s 18 s; quick 2.5)')
    ap.add_argument('--scenarios', nargs='+', help='scenarios for the lockstep and in-process parts (default all; '
                    'quick: gravity_panda and the richest)')
    ap.add_argument('--rates', nargs='+', type=int, help='control rates [Hz] for every scenario (default: each '
                    'scenario at its robot\'s rate, and in lockstep the other paper rate for information)')
    ap.add_argument('--no-other-rate', action='store_true', help='lockstep at the robot\'s rate only')
    ap.add_argument('--realtime-scenarios', nargs='+', help='scenarios of the real-time part (default: those the '
                    'goal names; quick: gravity_panda and the richest)')
    ap.add_argument('--floor-ticks', type=int, help='round trips of the floor (default 5000; quick 1000)')
    ap.add_argument('--no-compose', action='store_true', help='skip the composed runs (2b, 3b: the nodes in one '
                    'process, robot_impedance.compose)')
    ap.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a free one in 1..100)')
    ap.add_argument('--out', type=Path, help='JSON file (default out/benchmark/<time>.json); the runs go to the '
                    'folder of the same name')
    ap.add_argument('--profile', metavar='SCENARIO', nargs='?', const='', default=None,
                    help='instead: profile one lockstep run (default the richest scenario) at the first rate')
    return ap.parse_args(argv)


def main(argv=None) -> int:
    a = _parse(argv)
    q = a.quick
    ticks = a.ticks or (1000 if q else 9000)
    states_s = a.states_seconds if a.states_seconds is not None else (2.5 if q else None)
    lock_s = a.lockstep_seconds if a.lockstep_seconds is not None else (1.0 if q else 5.0)
    rt_s = a.rt_seconds if a.rt_seconds is not None else (5.0 if q else 60.0)
    ip_s = a.inprocess_seconds if a.inprocess_seconds is not None else lock_s
    stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
    if a.out is None:
        json_path = REPO_ROOT / 'out' / 'benchmark' / f'{stamp}.json'
    elif a.out.suffix == '.json':
        json_path = a.out
    else:
        json_path = a.out / 'benchmark.json'
    folder = json_path.with_suffix('')
    folder.mkdir(parents=True, exist_ok=True)
    say = lambda *x: print(*x, flush=True)  # noqa: E731
    all_names = scenario_names()
    if a.scenarios:
        names = a.scenarios
    elif q:
        names = list(dict.fromkeys(n for n in ('gravity_panda', richest_scenario(all_names)) if n in all_names))
    else:
        names = all_names
    rich = richest_scenario(all_names)
    if a.realtime_scenarios:
        rt_names = a.realtime_scenarios
    elif q:
        rt_names = list(dict.fromkeys(n for n in ('gravity_panda', rich) if n in all_names))
    else:
        rt_names = [n for n in REALTIME_GOAL_SCENARIOS if n in all_names]
    other = not (q or a.no_other_rate)
    compose = not (q or a.no_compose)
    floor_n = a.floor_ticks or (1000 if q else 5000)
    domain = None
    if not a.skip_ros or a.profile is not None:
        domain = a.domain_id if a.domain_id is not None else claim_domain_id()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

    if a.profile is not None:
        name = a.profile or richest_scenario(all_names)
        prof = profile_lockstep(name, lock_s, (a.rates or [scenario_rate(name)['rate_hz']])[0], folder, domain,
                                say=say)
        text = format_profile(prof)
        say(text)
        json_path.write_text(json.dumps(_clean({'profile': prof}), indent=1, default=_json_default))
        (folder / 'profile.txt').write_text(text + '\n')
        say(f'profile: {json_path}; pstats text per node in {prof["prof_dir"]}')
        return 0

    res = {'meta': {
        'time': stamp, 'host': platform.node(), 'cpus': os.cpu_count(), 'python': platform.python_version(),
        'command': ' '.join(['python -m robot_impedance.benchmark', *(argv if argv is not None else sys.argv[1:])]),
        'options': {'ticks': ticks, 'states_seconds': states_s, 'lockstep_seconds': lock_s, 'rt_seconds': rt_s,
                    'inprocess_seconds': ip_s, 'scenarios': names, 'rates_hz': a.rates, 'skip_ros': a.skip_ros,
                    'realtime_scenarios': rt_names, 'other_rate': other, 'floor_ticks': floor_n,
                    'compose': compose, 'quick': q, 'domain_id': domain},
        'loadavg_start': [round(x, 2) for x in os.getloadavg()], 'versions': _versions(), 'goals': GOALS,
    }}
    say(f'benchmark -> {json_path}')
    say('1. per-tick compute: states from an in-process seed-1 run ...')
    states = realistic_states(states_s)
    res['compute'] = compute_benchmark(states, ticks)
    res['supervisor'] = supervisor_benchmark(states, ticks)
    if any('scbf_supervisor' in _nodes_of(n) for n in all_names):
        say('   the seed-2 supervisor as its node runs it ...')
        res['supervisor_seed2'] = seed2_supervisor_benchmark(ticks)
    res['qp'] = qp_benchmark(500 if q else 2000)
    say('4. in-process closed loop ...')
    res['inprocess'] = inprocess_benchmark(names, ip_s)
    if not a.skip_ros:
        say('0. the floor: a bare two-process round trip ...')
        res['floor'] = floor_benchmark(floor_n, domain)
        say(f'   p50 {res["floor"].get("p50_us")} us, p99 {res["floor"].get("p99_us")} us')
        say('2. lockstep, every node a process ...')
        res['lockstep'] = lockstep_benchmark(names, lock_s, a.rates, folder, domain, say=say, other_rate=other,
                                             floor=res['floor'])
        say(f'3./5. real time, {", ".join(rt_names)} ...')
        res['realtime'] = [r for n in rt_names for r in realtime_benchmark(n, rt_s, a.rates, folder, domain, say=say)]
        r1 = next((r for r in res['realtime'] if r['scenario'] == rich), res['realtime'][0] if res['realtime'] else None)
        if r1 is not None:
            res['memory'] = dict(r1['memory'], run=f'{r1["scenario"]} real time at {r1["rate_hz"]} Hz, '
                                 f'{r1["sim_seconds"]:g} s')
        res['lockstep_budget'] = _budget(res)
        if compose:
            say('2b./3b. the same with the nodes composed in one process (the recorder in its own) ...')
            res['lockstep_composed'] = lockstep_benchmark(names, lock_s, a.rates, folder / 'composed', domain,
                                                          say=say, compose=True, other_rate=False)
            res['realtime_composed'] = realtime_benchmark(rich, rt_s, a.rates, folder / 'composed', domain, say=say,
                                                          compose=True)
        say('messaging: the cost of one publish() ...')
        res['messaging'] = publish_benchmark(200 if q else 1000, subscribers=(0, 1) if q else (0, 1, 2),
                                             domain_id=domain)
    res['meta']['loadavg_end'] = [round(x, 2) for x in os.getloadavg()]
    res['goals'] = evaluate_goals(res)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(_clean(res), indent=1, default=_json_default, allow_nan=False))
    text = format_report(res)
    (folder / 'table.txt').write_text(text + '\n')
    say('')
    say(text)
    say(f'\nJSON: {json_path}')
    return 0


def _nodes_of(name: str) -> dict:
    from .scenario import load_scenario
    try:
        return load_scenario(name)['nodes']
    except Exception:  # noqa: BLE001
        return {}


def _budget(res: dict) -> dict:
    """Where a lockstep tick's wall time goes, from the measured figures: the wall
    time per tick, the state→command latency the bridge measured, and what is left
    on the simulator's side (its step, publishing three messages, bookkeeping)."""
    out = {}
    comp = (res.get('compute') or {}).get('rows', {})
    for r in res.get('lockstep') or []:
        if not r.get('at_robot_rate', True) or not math.isfinite(r.get('rtf', math.nan)) or not r['rtf'] > 0:
            continue
        from .scenario import load_scenario
        sc = load_scenario(r['scenario'])
        law = (sc['nodes'].get('impedance_controller') or {}).get('law', 'gravity_compensation')
        tick = 1e6 / (r['rtf'] * r['rate_hz'])
        lat = r['latency_p50_us']
        row = {'wall_per_tick_us': round(tick, 1), 'latency_p50_us': lat,
               'sim_side_us': round(tick - lat, 1) if math.isfinite(lat) else math.nan}
        if sc['nodes'].get('impedance_controller') and law in comp:
            row['controller_compute_p50_us (lwr4)'] = comp[law]['p50_us']
        if 'torque_observer' in sc['nodes'] and 'torque_observer_tick' in comp:
            row['observer_compute_p50_us (lwr4)'] = comp['torque_observer_tick']['p50_us']
        s2 = res.get('supervisor_seed2') or {}
        if 'scbf_supervisor' in sc['nodes'] and s2.get('available'):
            row['supervisor_compute_p50_us'] = s2['rows']['supervisor_tick']['p50_us']
            row['controller_compute_p50_us'] = s2['rows']['controller_tick']['p50_us']
        out[f'{r["scenario"]} {r["rate_hz"]} Hz'] = row
    return out


def _versions() -> dict:
    v = {}
    for mod in ('numpy', 'pinocchio', 'mujoco', 'proxsuite'):
        try:
            v[mod] = getattr(__import__(mod), '__version__', '?')
        except Exception:  # noqa: BLE001
            v[mod] = 'missing'
    v['rmw'] = os.environ.get('RMW_IMPLEMENTATION', 'default')
    return v


def _clean(o):
    """NaN and inf become null (strict JSON)."""
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    return o


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    return str(o)


if __name__ == '__main__':
    sys.exit(main())
