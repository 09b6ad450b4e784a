"""Benchmark part 1: per-tick compute of the laws, the observer and the supervisor
(in process, no ROS), beside their Pinocchio floors; the QP's solve time."""
from __future__ import annotations

import gc
import math
import time

import numpy as np

from robot_impedance.bench.common import BENCH_WRENCH, LAW_NAMES, STATES_SCENARIO, SUPERVISOR_HEAD, _indices, _stats_us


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
    from robot_impedance.experiments import seed1
    from robot_impedance.experiments.closed_loop import run_closed_loop
    sc = seed1._scenario(STATES_SCENARIO)
    p = seed1.controller_params(sc)
    k_i = np.asarray(sc['nodes'].get('torque_observer', {}).get('K_I', 8.0), dtype=float)
    scene = seed1._scene(sc)
    tr = run_closed_loop(scene, p['law'], p, observer_gain=k_i, duration=seconds)
    return States(tr, scene, sc['nodes']['sim_bridge']['scene'], p, k_i)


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
    from robot_impedance.model.dynamics import Dynamics
    from robot_impedance.control.law_input import LawInput
    from robot_impedance.control.laws import make_law
    from robot_impedance.nodes.observer_node import NOMINAL_DT, PARAMS as OBS_PARAMS
    from robot_impedance.control.observers import MomentumObserver, contact_detected, wrench_from_torque
    from robot_impedance.model.robots import load_robot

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

    def law_tick(law_name, params=None):
        dyn = Dynamics(desc)
        law = make_law(law_name, dyn, dict(params or states.params, law=law_name))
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

    bounds = {}
    for law_name in ('nullspace_impedance', 'task_observer', 'momentum_observer'):
        bounds[law_name] = _bounds_cost(law_tick, law_name, states, idx)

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
            'bounds': bounds, 'extras': _extras(states, idx)}


def _bounds_cost(law_tick, law_name: str, states: States, idx: np.ndarray) -> dict:
    """The per-tick cost of a seed-1 law with its bounds (law_bounds true, the default)
    against the same law with law_bounds false, interleaved tick by tick on the same
    states (issue 14: within 10 %)."""
    pc = time.perf_counter_ns
    on = law_tick(law_name)
    p_off = dict(states.params, law_bounds=False)
    off = law_tick(law_name, p_off)
    for k in idx[:50]:
        on(k)
        off(k)
    a, b = [], []
    for k in idx:
        t0 = pc()
        on(k)
        t1 = pc()
        off(k)
        t2 = pc()
        a.append(t1 - t0)
        b.append(t2 - t1)
    sa, sb = _stats_us(a), _stats_us(b)
    return {'bounded_p50_us': sa['p50_us'], 'bounded_p99_us': sa['p99_us'], 'unbounded_p50_us': sb['p50_us'],
            'unbounded_p99_us': sb['p99_us'],
            'ratio_p50': round(sa['p50_us'] / sb['p50_us'], 3) if sb['p50_us'] > 0 else math.nan}


def _extras(states: States, idx: np.ndarray) -> dict:
    """Other per-tick costs of the graph, for the tick budget: one physics step, the
    message conversion each node does, rclpy's serialisation of one JointState."""
    from robot_impedance.sim.command import sanitize_command
    from robot_impedance.sim.simulator import Simulator

    from robot_impedance.io.msgconv import JointIndex, fill_joint_state, make_joint_state
    from robot_impedance.sim.scene import load_scene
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
    robot_impedance.safety.supervisor provides SafetySupervisor; else {'available': False}.

    Per tick, as a supervisor node would: the null-space terms (basis tracker and
    Park's projector for the tool's 6-D pose task), then SafetySupervisor.step
    (barrier rows of every capsule, tank row, the ProxSuite QP and its checks). The
    floor of the QP is ProxSuite's own solve time."""
    try:
        from robot_impedance.safety import supervisor as scbf
        from robot_impedance.safety.capsules import default_capsules
        from robot_impedance.control.nullspace import NullBasisTracker, null_projector_terms
        if not hasattr(scbf, 'SafetySupervisor'):
            return {'available': False, 'reason': 'robot_impedance.safety.supervisor has no SafetySupervisor'}
    except Exception as e:  # noqa: BLE001 - module missing or broken mid-edit: say so
        return {'available': False,
                'reason': f'robot_impedance.safety.supervisor not importable: {type(e).__name__}: {e}'}
    from robot_impedance.model.dynamics import Dynamics
    from robot_impedance.model.robots import load_robot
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
               control_period: float | None = None, shared_model: bool | None = None) -> dict:
    """The seed-2 closed loop in one process, as robot_impedance.experiments.seed2.run_inprocess
    runs it (the ROS graph's order: head at the state's time, the scbf_supervisor's
    tick, the controller's law with the supervisor's delta, the simulator's step),
    for ``seconds`` of scenario ``name``. With ``timed`` each stage is timed per
    tick, the controller on its own model (its tick as the node's: its own
    ``dyn.update``); without, the controller's law reads the supervisor's model, as in
    run_inprocess (one ``Dynamics.update`` per state; the same state, so the same
    numbers), and the loop's wall time (setup excluded) gives the in-process real-time
    factor. ``shared_model`` (default: not ``timed``) chooses the model apart."""
    from robot_impedance.sim.scene import load_scene
    from robot_impedance.sim.command import sanitize_command

    from robot_impedance.experiments import seed2
    from robot_impedance.control.law_input import LawInput
    sc = seed2._scenario(name)
    simp = sc['nodes']['sim_bridge']
    over = {'duration': seconds if seconds is not None else simp.get('duration')}
    if control_period is not None:
        over['control_period'] = control_period
    scene = load_scene(simp['scene'], **{k: v for k, v in over.items() if v is not None})
    t_setup = time.perf_counter()
    sim, head, dyn, law, sdyn, slaw, sup = seed2.build_graph(sc, scene)
    if (not timed) if shared_model is None else shared_model:
        from robot_impedance.control.laws import make_law
        cp = seed2.node_params(sc)[0]
        dyn, law = sdyn, make_law(cp['law'], sdyn, cp)   # as run_inprocess: one model, updated by the supervisor first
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
        from robot_impedance.experiments.scenario import load_scenario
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


def qp_benchmark(n: int = 2000, seed: int = 20240614 + 8) -> dict:
    """SCBFQP.solve with ProxSuite on supervisor-sized problems (8 links + tank + 2
    positivity rows, rows varying slowly), wall time per solve and ProxSuite's own
    solve time: the figure test_scbf.py used to assert (median < 5 ms)."""
    from robot_impedance.safety.qp import SCBFQP, QPStatus, positivity_rows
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
