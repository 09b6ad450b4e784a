"""Compiled per-tick kernels (numba), shared by the in-process loops and the nodes.

Why: on these machines one numpy call on a 7-vector or a 3×7 matrix costs 0.8–2.5 µs
of interpreter and dispatch overhead, whatever its flops; a control tick written as
~40 numpy calls costs ~80 µs where the arithmetic is well under 1 µs. A kernel here
does one tick's algebra in one compiled call (~1 µs dispatch), on plain float64 arrays.

Rules for kernel modules (``robot_impedance/kernels/<area>.py``):
  * pure: numpy arrays and floats in, arrays out; no rclpy, no Pinocchio objects;
  * compiled eagerly with explicit signatures through `kernel` below, so the cost is
    paid at import (or, usually, a cache load of a few ms), never at the first control
    tick, where a compile of seconds would trip a watchdog;
  * array arguments typed with layout 'A' (``float64[:, :]``) so that Fortran-ordered
    arrays from Pinocchio and transposed views are accepted;
  * IEEE semantics: no fastmath; ``error_model='numpy'`` (x/0 gives inf/nan as numpy
    does, never raises); callers keep checking finiteness where they did;
  * the numpy/Python reference of each kernel stays in the tests, which compare them.

The cache lives in each module's ``__pycache__`` (numba's default; a user-wide cache
directory when that is not writable, or ``NUMBA_CACHE_DIR``). ``python -m
robot_impedance.kernels`` compiles (or loads) every kernel module once and prints the
times; tools/venv.sh runs it so that test and experiment processes start warm.
"""
from __future__ import annotations

import functools
import importlib
import numbers
import pkgutil
import time

import numba
import numpy as np

__all__ = ['kernel', 'main', 'warm']


def kernel(signature: str):
    """Decorator: an eagerly compiled, cached, GIL-free numba function of `signature`.

    With ``NUMBA_DISABLE_JIT=1`` (the kernel-free debugging mode) the function runs as
    plain Python, behind a check that refuses, with the TypeError numba's dispatcher
    raises, the arguments the compiled kernel would refuse (a list, another dtype or
    rank, a read-only array where the kernel writes): callers fall back to their numpy
    path exactly as they do with the compiled kernels."""
    if numba.config.DISABLE_JIT:
        return functools.partial(_typed_python, signature)
    return numba.njit(signature, cache=True, nogil=True, fastmath=False, error_model='numpy',
                      boundscheck=False)


def _typed_python(signature: str, fn):
    from numba.core import sigutils, types
    arg_types, _ = sigutils.normalize_signature(signature)

    def accepts(t, v) -> bool:
        if isinstance(t, types.Array):
            return (isinstance(v, np.ndarray) and v.ndim == t.ndim and v.dtype == np.dtype(str(t.dtype))
                    and (v.flags.writeable or not t.mutable))
        if isinstance(t, types.Boolean):
            return isinstance(v, (bool, np.bool_))
        if isinstance(t, types.Integer):
            return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))
        if isinstance(t, types.Float):
            return isinstance(v, numbers.Real) and not isinstance(v, np.ndarray)
        return True

    @functools.wraps(fn)
    def run(*args):
        if len(args) != len(arg_types) or not all(accepts(t, v) for t, v in zip(arg_types, args)):
            raise TypeError(f'No matching definition for argument type(s) of {fn.__name__} (NUMBA_DISABLE_JIT)')
        return fn(*args)
    return run


def warm(verbose: bool = False) -> dict[str, float]:
    """Import every kernel module of this package (compiling or loading each kernel);
    returns the seconds per module."""
    out = {}
    for mod in pkgutil.iter_modules(__path__):
        if mod.name.startswith('_'):
            continue
        t0 = time.perf_counter()
        importlib.import_module(f'{__name__}.{mod.name}')
        out[mod.name] = time.perf_counter() - t0
        if verbose:
            print(f'[kernels] {mod.name}: {out[mod.name]:.2f} s')
    return out


def main(argv=None) -> int:
    """``compile_kernels [-q]`` (``ros2 run robot_impedance compile_kernels``): compile or
    load every kernel once, e.g. right after ``colcon build``, so that the nodes'
    first start does not spend a minute compiling. ``--help`` prints the usage only."""
    import argparse
    import sys
    ap = argparse.ArgumentParser(
        prog='compile_kernels',
        description='Compile (or load from the cache) every numba kernel of robot_impedance, so that the '
                    "nodes' first start does not compile (1-3 min after an install; milliseconds once cached). "
                    'The cache is next to the modules (__pycache__) or in NUMBA_CACHE_DIR.')
    ap.add_argument('-q', '--quiet', action='store_true', help='print nothing (no per-module times)')
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    t0 = time.perf_counter()
    warm(verbose=not a.quiet)
    if not a.quiet:
        print(f'[kernels] all in {time.perf_counter() - t0:.2f} s')
    return 0
