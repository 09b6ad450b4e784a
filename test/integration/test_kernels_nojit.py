"""The kernels' results do not depend on the compiler beyond round-off.

The same short closed loops (seed 1's Cases I–III with the ball and the momentum
observer; the co-manipulation admittance with the DCI gradient; the seed-2
null-space compliance law) run once with the compiled kernels, here, and once with
``NUMBA_DISABLE_JIT=1`` in a subprocess, where every kernel runs as plain Python
(and numpy) code. The trajectories must agree to round-off: the kernels are the
production path, and a CPU with other vector units (AVX-512 or not), or a kernel-free
debugging run, must not change a number beyond that."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from numeric import assert_close

ROOT = Path(__file__).resolve().parents[2]

_RUNS = r'''
import sys
import numpy as np
from robot_impedance.experiments import comanip
from robot_impedance.experiments import seed1
from robot_impedance.experiments.closed_loop import run_closed_loop
from robot_impedance.sim.scene import load_scene
from robot_impedance.sim.simulator import Simulator

out = {}
for case in ('I', 'II', 'III'):
    tr, _ = seed1.run_inprocess(case, duration=2.0)      # contact starts within it
    out[f'seed1_{case}_q'], out[f'seed1_{case}_tau'] = tr.q, tr.tau_cmd
    if tr.r is not None:
        out[f'seed1_{case}_r'] = tr.r
tr, _ = comanip.run_writing(comanip.COMBOS['DCI, variable'], 's1', duration=1.0)
out['comanip_q'], out['comanip_tau'] = tr.q, tr.tau_cmd
scene = load_scene('panda_seed2', duration=0.5)
from robot_impedance.nodes.controller_node import PARAMS
p = {s.name: s.default for s in PARAMS}
p.update(robot='panda', law='cartesian_nullspace_compliance', nullspace='compliance', ramp_time=0.0,
         q_d=list(Simulator(scene).state().q + 0.2))
tr = run_closed_loop(scene, p['law'], p, observer_gain=None)
out['seed2_q'], out['seed2_tau'] = tr.q, tr.tau_cmd
np.savez(sys.argv[1], **out)
'''


def _run(tmp_path: Path, jit: bool) -> dict:
    env = dict(os.environ)
    env.pop('NUMBA_DISABLE_JIT', None)
    if not jit:
        env['NUMBA_DISABLE_JIT'] = '1'
    f = tmp_path / f'{"jit" if jit else "nojit"}.npz'
    subprocess.run([sys.executable, '-c', _RUNS, str(f)], cwd=ROOT, env=env, check=True, timeout=600)
    with np.load(f) as z:
        return dict(z)


def test_compiled_and_kernel_free_runs_agree_to_round_off(tmp_path):
    jit, nojit = _run(tmp_path, True), _run(tmp_path, False)
    assert sorted(jit) == sorted(nojit)
    for k in sorted(jit):
        assert jit[k].shape == nojit[k].shape and np.isfinite(jit[k]).all(), k
        # a stable closed loop of 500–1000 ticks: round-off, not a different result
        assert_close(nojit[k], jit[k], rtol=1e-9, err_msg=k)
