"""Independent seeded runs in parallel: local processes (all cores) by default, or a
Dask distributed cluster given its scheduler's address. The studies (``comanip``'s
stability grid and writing study) use it.

    results = run_sweep('robot_impedance.experiments.comanip:shake_task', tasks, folder=out / 'runs' / 'stability',
                        workers=None, scheduler=None, label='stability')

* A **task** is a dict of JSON values (numbers, strings, lists, dicts) that fixes one
  run completely, its seed included; the **run function** (named ``'module:function'``
  so that any worker process can import it) maps a task to a dict of JSON values,
  optionally with an ``'arrays'`` entry ``{name: numpy array}`` for time series.
* **Identical to the serial run**: a run is a function of its task only, so where and
  in which order it runs does not change it; every result passes through the same
  JSON round trip (floats are written with ``repr`` and read back exactly, arrays
  through ``.npz``), so a serial, a parallel, a Dask and a resumed sweep return the
  same objects, bit for bit (test/integration/test_sweep.py). Results come back in task order.
* **Resumable**: each finished run is written at once to ``folder/<key>.json`` (task,
  run function, result) and ``folder/<key>.npz`` (its arrays); a later sweep over the
  same folder loads every run whose file holds the same task and function instead
  of running it again. ``key`` is ``task['key']`` when given (a readable name),
  else a hash of the task; tasks with equal contents run once.
* **Where**: ``workers=1`` runs in this process (the serial reference); otherwise
  ``workers`` (default ``os.cpu_count()``) spawned local processes; ``scheduler``
  (``tcp://host:port``, or a ``distributed.Client``) sends the runs to a Dask
  cluster, whose workers must be able to import this package (same checkout on
  ``PYTHONPATH``, or installed) and see the same ``config/``.
* **Progress**: one line per finished run on stderr (``label: 12/104 done, 3
  resumed, 41 s, ~5 min left``), rewritten in place on a terminal.

Pure module: standard library, numpy, and dask.distributed only when asked.
"""
from __future__ import annotations

import hashlib
import importlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ['run_sweep', 'task_key', 'jsonable', 'resolve']

FORMAT = 1   # version of the per-run files


def jsonable(o: Any) -> Any:
    """``o`` with numpy scalars and arrays as Python numbers and lists, tuples as lists,
    dict keys as strings."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return o


def _canonical(o: Any) -> str:
    return json.dumps(jsonable(o), sort_keys=True, allow_nan=True)


def task_key(task: dict) -> str:
    """The file name of a task's run: ``task['key']`` if given, else a hash of the task."""
    if 'key' in task:
        key = str(task['key'])
        if not key or any(c in key for c in '/\\\0') or key.startswith('.'):
            raise ValueError(f'task key {key!r} is not a file name')
        return key
    return hashlib.sha256(_canonical(task).encode()).hexdigest()[:20]


def resolve(name: str) -> Callable[[dict], dict]:
    """The function named ``'module:function'``."""
    mod, _, fn = name.partition(':')
    if not mod or not fn:
        raise ValueError(f'run function {name!r}: expected "module:function"')
    return getattr(importlib.import_module(mod), fn)


def _normalise(result: dict) -> tuple[dict, dict]:
    """(JSON part after a JSON round trip, arrays as float64/int64/bool numpy arrays)."""
    if not isinstance(result, dict):
        raise TypeError(f'a run function returns a dict, got {type(result).__name__}')
    result = dict(result)
    arrays = {k: np.asarray(v) for k, v in (result.pop('arrays', None) or {}).items()}
    return json.loads(json.dumps(jsonable(result), allow_nan=True)), arrays


def _execute(fn_name: str, task: dict) -> tuple[dict, dict]:
    """What a worker runs: the task's result, normalised (so a worker and this process
    hand back the same objects)."""
    return _normalise(resolve(fn_name)(task))


def _pack(result: dict, arrays: dict) -> dict:
    return dict(result, arrays=arrays) if arrays else result


# ---------------------------------------------------------------- the results folder
def _paths(folder: Path, key: str) -> tuple[Path, Path]:
    return folder / f'{key}.json', folder / f'{key}.npz'


def _load(folder: Path, key: str, fn_name: str, task: dict):
    """The stored run of ``task`` (result, arrays), or None when there is none or it
    is of another task or function."""
    js, npz = _paths(folder, key)
    try:
        d = json.loads(js.read_text())
    except (OSError, ValueError):
        return None
    if (d.get('format') != FORMAT or d.get('function') != fn_name
            or _canonical(d.get('task')) != _canonical(task) or 'result' not in d):
        return None
    arrays = {}
    if d.get('arrays'):
        try:
            with np.load(npz, allow_pickle=False) as z:
                arrays = {k: z[k] for k in d['arrays']}
        except (OSError, ValueError, KeyError):
            return None
    return d['result'], arrays


def _store(folder: Path, key: str, fn_name: str, task: dict, result: dict, arrays: dict, seconds: float) -> None:
    """Atomic writes (temporary file, then rename): an interrupted sweep leaves no half file."""
    js, npz = _paths(folder, key)
    if arrays:
        tmp = npz.with_name(npz.name + '.tmp.npz')
        np.savez(tmp, **arrays)
        os.replace(tmp, npz)
    doc = {'format': FORMAT, 'function': fn_name, 'task': jsonable(task), 'result': result,
           'arrays': sorted(arrays), 'seconds': round(seconds, 3)}
    tmp = js.with_name(js.name + '.tmp')
    tmp.write_text(json.dumps(doc, indent=1, allow_nan=True))
    os.replace(tmp, js)


# ---------------------------------------------------------------- progress
class _Progress:
    def __init__(self, label: str, total: int, resumed: int, stream=None):
        self.label, self.total, self.resumed = label, total, resumed
        self.done = resumed
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.t0 = time.monotonic()
        self.ran = 0
        if total:
            self._say()

    def tick(self) -> None:
        self.done += 1
        self.ran += 1
        self._say()

    def _say(self) -> None:
        el = time.monotonic() - self.t0
        left = ''
        if self.ran and self.done < self.total:
            rest = el / self.ran * (self.total - self.done)
            left = f', ~{rest / 60:.1f} min left' if rest >= 60 else f', ~{rest:.0f} s left'
        line = f'{self.label}: {self.done}/{self.total} done, {self.resumed} resumed, {el:.0f} s{left}'
        end = '\n' if (not self.tty or self.done >= self.total) else ''
        self.stream.write(('\r' + line + '\x1b[K' if self.tty else line) + end)
        self.stream.flush()


# ---------------------------------------------------------------- the sweep
def run_sweep(fn: str, tasks: Sequence[dict], *, folder: Path | str | None = None, workers: int | None = None,
              scheduler: Any = None, label: str = 'sweep', progress: bool = True) -> list[dict]:
    """Run ``fn`` (``'module:function'``) on every task; the results in task order,
    each a dict (its arrays, if any, under ``'arrays'``).

    ``folder``: the results folder (resume from it and write each run to it; None:
    nothing stored). ``workers``: local processes (default all cores; 1: this
    process). ``scheduler``: a Dask scheduler address or ``distributed.Client`` (then
    ``workers`` is ignored)."""
    resolve(fn)  # fails here, not in a worker, when the name is wrong
    tasks = [dict(t) for t in tasks]
    keys = [task_key(t) for t in tasks]
    seen: dict[str, str] = {}
    for k, t in zip(keys, tasks):
        if seen.setdefault(k, _canonical(t)) != _canonical(t):
            raise ValueError(f'two different tasks share the key {k!r}')
    folder = Path(folder) if folder is not None else None
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    done: dict[str, tuple[dict, dict]] = {}
    todo: dict[str, dict] = {}
    for k, t in zip(keys, tasks):
        if k in done or k in todo:
            continue
        got = _load(folder, k, fn, t) if folder is not None else None
        if got is not None:
            done[k] = got
        else:
            todo[k] = t
    prog = _Progress(label, len(done) + len(todo), len(done)) if progress else None

    def finished(k: str, res: tuple[dict, dict], seconds: float) -> None:
        done[k] = res
        if folder is not None:
            _store(folder, k, fn, todo[k], res[0], res[1], seconds)
        if prog is not None:
            prog.tick()

    if todo:
        if scheduler is not None:
            _on_dask(fn, todo, scheduler, finished)
        elif (workers or os.cpu_count() or 1) <= 1 or len(todo) == 1:
            for k, t in todo.items():
                t0 = time.monotonic()
                finished(k, _execute(fn, t), time.monotonic() - t0)
        else:
            _on_processes(fn, todo, min(workers or os.cpu_count() or 1, len(todo)), finished)
    return [_pack(*done[k]) for k in keys]


def _on_processes(fn: str, todo: dict, workers: int, finished) -> None:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    # spawn, not fork: the caller may hold threads (rclpy, numba's) that a fork would copy half-way
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context('spawn')) as ex:
        start = {}
        pending = set()
        for k, t in todo.items():
            f = ex.submit(_execute, fn, t)
            start[f] = (k, time.monotonic())
            pending.add(f)
        try:
            while pending:
                fin, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in fin:
                    k, t0 = start[f]
                    finished(k, f.result(), time.monotonic() - t0)
        except BaseException:
            for f in pending:
                f.cancel()
            raise


def _on_dask(fn: str, todo: dict, scheduler: Any, finished) -> None:
    from distributed import Client, as_completed
    own = not isinstance(scheduler, Client)
    client = Client(scheduler) if own else scheduler
    try:
        keys = list(todo)
        futures = client.map(_execute, [fn] * len(keys), [todo[k] for k in keys], pure=False)
        index = {f.key: k for f, k in zip(futures, keys)}
        t0 = time.monotonic()
        for f in as_completed(futures):
            finished(index[f.key], f.result(), time.monotonic() - t0)
    finally:
        if own:
            client.close()


def cli_options(ap) -> None:
    """The sweep options a study command offers (``--workers``, ``--scheduler``)."""
    ap.add_argument('--workers', type=int, help='local worker processes for the sweeps (default: all cores; '
                    '1: serial in this process)')
    ap.add_argument('--scheduler', help='a Dask distributed scheduler address (tcp://host:port): the sweeps run '
                    'on its workers instead')
