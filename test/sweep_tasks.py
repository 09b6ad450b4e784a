"""Run functions for test_sweep.py (a module of their own, so worker processes can
import them by name)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def seeded_walk(task: dict) -> dict:
    """A seeded random walk with order-sensitive float sums: any change of seed,
    order or arithmetic shows in the last bits. ``log``: a folder where each
    execution leaves a file (to see which tasks ran)."""
    rng = np.random.default_rng(task['seed'])
    x = np.cumsum(rng.normal(size=(task['n'], 3)), axis=0)
    s = 0.0
    for v in x[:, 0]:
        s = s * 0.999 + float(v) / 3.0
    if task.get('log'):
        Path(task['log'], f'{task["key"]}-{rng.integers(1 << 62)}').touch()
    return {'seed': task['seed'], 'sum': s, 'last': x[-1], 'ok': bool(s > 0), 'none': None,
            'nested': {'mean': np.float64(x.mean()), 'i': np.int64(len(x))}, 'arrays': {'x': x, 'k': np.arange(4)}}
