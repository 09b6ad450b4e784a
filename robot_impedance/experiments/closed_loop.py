"""The closed loop in one process (no ROS): the simulator and the cores of the
observer and controller nodes (ObserverCore, ControllerCore: the per-tick logic the
nodes run), driven with exactly the inputs, in exactly the order, the nodes get them,
so the in-process run and the run through ROS in lockstep give the same numbers.

Per control tick k (the ROS graph does the same, message by message):
  1. the simulator's state k: t_k, q_k, q̇_k, the torque applied over [t_{k−1}, t_k]
     (joint_states) and the true external torque (sim/external_torque);
  2. the torque observer's core (ObserverCore, as torque_observer) answers state k: r_k;
  3. the controller's core (ControllerCore, as impedance_controller) gets state k, then
     r_k when its law uses it and the F/T wrench of state k (ee_wrench) when its law uses
     it, and answers τ_k: its model updated with (q_k, q̇_k), its watchdog (off unless
     asked: then a trip holds the arm for the rest of the run), the law, the blend with
     the old law's torque after a switch (command_limits.LawHost), the command limits;
  4. the simulator refuses/clamps τ_k as sim_bridge does and steps one period.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot_impedance.sim.scene import SceneConfig
from robot_impedance.sim.command import sanitize_command
from robot_impedance.sim.simulator import Simulator

from robot_impedance.control.command_limits import Watchdog
from robot_impedance.control.controller_core import PARAMS as CTL_PARAMS, ControllerCore, NullSink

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
                    duration: float | None = None, probe=None, on_tick=None, watchdog: bool = False) -> Trace:
    """Run ``law`` on ``scene`` for ``duration`` s (default: the scene's).
    ``probe(state, law, sim)``, if given, is called after each tick's answer and
    returns a dict of numbers or arrays; they come back stacked in ``Trace.extra``.
    ``on_tick(t, host)``, if given, is called before each state reaches the controller
    with its core's LawHost (what a user does between states: ``host.law.set_target``,
    ``host.switch``). ``params``: the controller's parameters over its node's defaults.
    ``watchdog``: run the controller's joint-speed and power watchdog too (off by
    default: the seed and co-manipulation studies drive the arm into instability on
    purpose); ``Trace.extra['watchdog']`` holds its reason when it tripped."""
    sim = Simulator(scene)
    # The impedance_controller node's core, from the node's defaults with ``params`` over
    # them and ``law`` in force; its watchdog only if asked (_FirstTrip).
    cp = {s.name: s.default for s in CTL_PARAMS}
    cp.update(params)
    cp['law'] = law
    sink = NullSink()
    clock = _Clock()
    core = ControllerCore(sim.desc, cp, sink, clock=clock)
    core.watchdog = trip = _FirstTrip(Watchdog.from_params(sim.desc.dq_max, cp) if watchdog else None)
    host, dyn = core.host, core.dyn
    ctl = core.law
    obs = None
    if observer_gain is not None:
        # The torque_observer node's core (ObserverCore), built from its default
        # parameters with this gain. Its model is the controller's own object here (the
        # node has its own, of the same robot): both update it with the same state each
        # tick, and its terms are a function of that state only.
        from robot_impedance.control.observer_core import ANSWER, PARAMS as OBS_PARAMS, ObserverCore
        obs_p = {s.name: s.default for s in OBS_PARAMS}
        obs_p.update(robot=sim.desc.name, K_I=observer_gain)
        obs = ObserverCore(sim.desc, obs_p, dyn=dyn)
    if ctl.needs_external_torque and obs is None:
        raise ValueError(f'law {law} needs the momentum observer')
    if getattr(ctl, 'needs_supervisor', False):
        raise ValueError(f'law {law} needs the supervisor (robot_impedance.experiments.seed2.run_inprocess)')
    t_end = int(round((duration if duration is not None else scene.duration) * 1e9))
    n = sim.n
    fid = dyn.frame_id(sim.desc.tool_frame)
    tau_max = sim.tau_max
    # The trace's rows, preallocated (one per tick: the states t_0, t_0 + T, ... up to
    # the first at or after t_end: the loop ends there, so ``cap`` rows are exactly
    # enough) and written in place; each tick's q, q̇ and applied
    # torque are read by the observer and the law straight from their rows (a row is
    # written once, so anything that keeps one keeps that tick's values, as it kept
    # the SimState's arrays before).
    cap = 1 + max(0, -(-(t_end - sim.t_ns) // sim.control_dt_ns))
    T = np.empty(cap)
    Q, DQ, TA, TC, TE = (np.empty((cap, n)) for _ in range(5))
    X = np.empty((cap, 3))
    R = np.empty((cap, n)) if obs is not None else None
    H = None                     # the law's estimate, if it has one (allocated at the first tick)
    x_tool = None                # the tool position: a view on the model's buffer (frame_origin), taken once
    extra = {}
    st = None
    i = 0
    while True:
        q, dq, tau_applied = Q[i], DQ[i], TA[i]
        t_ns = sim.read_state(q, dq, tau_applied, TE[i])
        if probe is not None:
            st = sim.state()     # the probe takes the state as the nodes see it
        t = t_ns * 1e-9
        T[i] = t
        r = None
        if obs is not None and obs.on_state(t_ns, lambda: (q, dq, tau_applied)) == ANSWER:
            r = obs.r            # (its update updated dyn with q, q̇)
        elif on_tick is not None:
            dyn.update(q, dq)    # the hook sees state k's model (a switch takes its targets from it)
        if on_tick is not None:
            on_tick(t, host)     # (the core's law is the host's: a switch holds at once)
        ctl = core.law
        core.state_arrived()
        core.on_state(t_ns, lambda: (q, dq))
        if r is not None and ctl.needs_external_torque:
            core.on_residual(t_ns, lambda: r)
        if getattr(ctl, 'needs_wrench', False):
            core.on_wrench(t_ns, lambda: ('world', sim.wrench()))
        if sink.stamp != t_ns:
            # an input the law waits for did not come (the observer refused the state):
            # the controller's wait runs out and it answers with what it has, as the node does
            clock.now += cp['observer_timeout'] + 1e-6
            core.idle()
        tau = sink.tau
        tripped = trip.reason
        TC[i] = tau
        if x_tool is None:
            x_tool = dyn.frame_origin(fid)   # (it follows the buffer, which every update rewrites)
        X[i] = x_tool
        if r is not None:
            R[i] = r
        if i == 0 or H is not None:
            # the estimate's rows, if the law has one at the first tick (as before)
            est = getattr(ctl, 'estimate', None)
            if est is not None:
                if H is None:
                    H = np.full((cap, n), np.nan)
                H[i] = est
        if probe is not None:
            for k, v in probe(st, ctl, sim).items():
                extra.setdefault(k, []).append(v)
        i += 1
        if t_ns >= t_end:
            break
        tau_c, _ = sanitize_command(tau, tau_max)
        sim.advance(tau_c)
    return Trace(t=T[:i], q=Q[:i], dq=DQ[:i], tau_applied=TA[:i], tau_cmd=TC[:i], tau_ext=TE[:i], x=X[:i],
                 r=None if R is None else R[:i], tau_hat=None if H is None else H[:i], joint_names=sim.joint_names,
                 extra=({k: np.array(v) for k, v in extra.items()} | ({'watchdog': tripped} if tripped else {}))
                 or None)


class _Clock:
    """The controller core's steady clock [s] in process: it moves only when the loop
    lets a wait run out."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class _FirstTrip:
    """The controller core's watchdog in process: ``Watchdog``'s check (or none: never
    trips), keeping the first reason it gave (``Trace.extra['watchdog']``)."""

    def __init__(self, watchdog):
        self._wd = watchdog
        self.trips = 0
        self.reason = ''

    def check(self, dq, tau_prev) -> str:
        why = self._wd.check(dq, tau_prev) if self._wd is not None else ''
        if why and not self.reason:
            self.reason = why
        return why
