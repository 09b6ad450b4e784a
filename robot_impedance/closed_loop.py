"""The closed loop in one process (no ROS): simulator, observer and law called in
exactly the order and with exactly the inputs the nodes use, so the in-process run
and the run through ROS in lockstep give the same numbers.

Per control tick k (the ROS graph does the same, message by message):
  1. the simulator's state k: t_k, q_k, q̇_k, the torque applied over [t_{k−1}, t_k]
     (joint_states) and the true external torque (sim/external_torque);
  2. the momentum observer (torque_observer) updates with state k: r_k;
  3. the controller updates its own model with (q_k, q̇_k) and its law gives τ_k,
     with r_k when the law uses it, and the F/T wrench of state k (ee_wrench) when
     the law uses it;
  4. the simulator refuses/clamps τ_k as sim_bridge does and steps one period.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim_bridge.scene import SceneConfig
from sim_bridge.simulator import Simulator, sanitize_command

from .command_limits import CommandLimiter
from .dynamics import Dynamics
from .laws import LawInput, make_law
from .observers import MomentumObserver

__all__ = ['Trace', 'run_closed_loop']


@dataclass
class Trace:
    """Time series of one run, one row per control tick (state k and its answer).

    t [s]; q, dq [rad, rad/s]; tau_applied [Nm] (over the period that led to the
    state); tau_cmd [Nm] (the law's answer); tau_ext [Nm] true external torque;
    x [m] tool position; r [Nm] momentum residual (or None); tau_hat [Nm] Case II
    estimate (or None)."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau_applied: np.ndarray
    tau_cmd: np.ndarray
    tau_ext: np.ndarray
    x: np.ndarray
    r: np.ndarray | None
    tau_hat: np.ndarray | None
    joint_names: tuple
    extra: dict | None = None


def run_closed_loop(scene: SceneConfig, law: str, params: dict, *, observer_gain: float | None = 8.0,
                    duration: float | None = None, probe=None) -> Trace:
    """Run ``law`` on ``scene`` for ``duration`` s (default: the scene's).
    ``probe(state, law, sim)``, if given, is called after each tick's answer and
    returns a dict of numbers or arrays; they come back stacked in ``Trace.extra``."""
    sim = Simulator(scene)
    dyn = Dynamics(sim.desc)
    obs = None
    if observer_gain is not None:
        # Built exactly as torque_observer builds it from its default parameters.
        from .observer_node import NOMINAL_DT, PARAMS as OBS_PARAMS
        d = {s.name: s.default for s in OBS_PARAMS}
        obs = MomentumObserver(Dynamics(sim.desc), observer_gain, NOMINAL_DT, max_dt=d['max_dt'],
                               max_residual=d['max_residual'])
    ctl = make_law(law, dyn, params)
    limiter = CommandLimiter.from_params(sim.desc.tau_max, params)
    if ctl.needs_external_torque and obs is None:
        raise ValueError(f'law {law} needs the momentum observer')
    t_end = int(round((duration if duration is not None else scene.duration) * 1e9))
    keys = ('t', 'q', 'dq', 'tau_applied', 'tau_cmd', 'tau_ext', 'x', 'r', 'tau_hat')
    rows = {k: [] for k in keys}
    # the columns' appends, looked up once (not per tick)
    (t_rows, q_rows, dq_rows, applied_rows, cmd_rows, ext_rows, x_rows, r_rows,
     hat_rows) = (rows[k].append for k in keys)
    needs_r = ctl.needs_external_torque
    needs_w = getattr(ctl, 'needs_wrench', False)
    st = sim.state()
    frame = sim.desc.tool_frame
    tau_max = sim.tau_max
    extra = {}
    while True:
        t = st.t_ns * 1e-9
        r = obs.update(t, st.q, st.dq, st.tau) if obs is not None else None
        dyn.update(st.q, st.dq)
        w = np.concatenate([st.ee_force, st.ee_torque]) if needs_w else None
        tau = ctl.compute(LawInput(t, st.q, st.dq, r if needs_r else None, None, w))
        tau = limiter(st.t_ns, tau, dyn)   # the controller's command limits (robot_impedance.command_limits)
        t_rows(t)
        q_rows(st.q)
        dq_rows(st.dq)
        applied_rows(st.tau)
        cmd_rows(tau)
        ext_rows(st.tau_ext)
        x_rows(dyn.frame_pose(frame)[0])
        r_rows(r)
        est = getattr(ctl, 'estimate', None)
        hat_rows(None if est is None else np.array(est))
        if probe is not None:
            for k, v in probe(st, ctl, sim).items():
                extra.setdefault(k, []).append(v)
        if st.t_ns >= t_end:
            break
        tau_c, _ = sanitize_command(tau, tau_max)
        st = sim.step(tau_c)
    out = {k: (np.array(v) if v[0] is not None else None) for k, v in rows.items()}
    return Trace(joint_names=sim.joint_names, extra={k: np.array(v) for k, v in extra.items()} or None, **out)
