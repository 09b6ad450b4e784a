"""The benchmark's goals, rates and constants, and the helpers every part uses."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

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
    'comanip_all_seconds': 300.0,                # `python -m robot_impedance.experiments.comanip all` (not run here)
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


def _fmt(x, nd=1) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return 'n/a'
    return f'{x:.{nd}f}'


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
