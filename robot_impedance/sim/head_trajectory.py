"""Scripted head trajectories for seed 2: timed waypoints of the operator's head,
interpolated. Pure (numpy, yaml, csv); no ROS.

A trajectory is a list of waypoints (t [s], position xyz [m] in ``frame``, optional
orientation quaternion xyzw). Between two waypoints i, i+1 with T = t_{i+1} − t_i and
τ = (t − t_i)/T ∈ [0, 1] the position is p_i + s(τ) (p_{i+1} − p_i) with

- ``linear``: s(τ) = τ (constant velocity per segment, a velocity step at each
  waypoint; the velocity *at* a waypoint is that of the segment starting there);
- ``smooth``: the minimum-jerk rest-to-rest profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵
  (Flash & Hogan 1985): zero velocity and zero acceleration at every waypoint, so
  the head stops at each one; its peak speed in a segment is 15/8 ‖Δp‖/T, at τ = ½.

The orientation follows the same s(τ) by spherical linear interpolation along the
shorter arc; without orientations it is the identity (0, 0, 0, 1).

Before the first waypoint the trajectory holds the first, after the last it holds
the last (velocity zero). With ``loop`` it repeats with period t_last − t_first from
the first waypoint's time on; a looped trajectory must end where it starts
(position to 1e-9 m, orientation to 1e-9), since the head would otherwise jump once
per period.

Files:

- YAML (:func:`load_yaml`; a path or a name in ``config/heads``)::

      frame: world              # optional, default world
      interpolation: smooth     # linear | smooth, default linear
      loop: false               # optional
      description: free text    # optional
      waypoints:
        - {t: 0.0, position: [0.9, 0.6, 0.6]}
        - {t: 2.0, position: [0.5, 0.3, 0.55], orientation: [0, 0, 0, 1]}

  Unknown keys are refused (a typo must not be silently ignored). Orientations
  are given at every waypoint or at none.
- CSV (:func:`load_csv`, :meth:`HeadTrajectory.to_csv`): a header ``t,x,y,z`` or
  ``t,x,y,z,qx,qy,qz,qw`` (columns in any order), one waypoint a row; blank lines
  and lines starting with ``#`` are skipped.
"""
from __future__ import annotations

import bisect
import csv
import math
from pathlib import Path
from typing import Iterable

import numpy as np
import yaml

from robot_impedance.model.resources import config_dir, find_config

__all__ = ['INTERPOLATIONS', 'TrajectoryError', 'HeadTrajectory', 'load_yaml', 'load_csv', 'resolve_csv',
           'from_dict', 'HEAD_PATH_KINDS', 'random_head_path', 'random_head_paths']

INTERPOLATIONS = ('linear', 'smooth')
LOOP_TOL = 1e-9
SMOOTH_PEAK = 15.0 / 8.0   # max of ds/dτ for the minimum-jerk profile, at τ = 1/2
_YAML_KEYS = ('description', 'frame', 'interpolation', 'loop', 'waypoints')
_WAYPOINT_KEYS = ('t', 'position', 'orientation')
_CSV_POS = ('t', 'x', 'y', 'z')
_CSV_QUAT = ('qx', 'qy', 'qz', 'qw')


class TrajectoryError(ValueError):
    """A trajectory that cannot be used; the text says why (and where)."""


def _profile(tau: np.ndarray, interpolation: str):
    """(s(τ), ds/dτ) of the interpolation."""
    if interpolation == 'linear':
        return tau, np.ones_like(tau)
    t2 = tau * tau
    return t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2), 30.0 * t2 * (1.0 - 2.0 * tau + t2)


class HeadTrajectory:
    """A head trajectory through timed waypoints (see the module docstring).

    ``times`` (n,) [s] strictly increasing and finite, ``positions`` (n, 3) [m],
    ``orientations`` (n, 4) xyzw or None. The arrays are copied and read-only.

    One class over 200 lines, on purpose: the checks, the interpolation (with its
    Python-float fast path) and the file forms all read the same read-only waypoint arrays.
    """

    def __init__(self, times, positions, orientations=None, *, interpolation: str = 'linear',
                 loop: bool = False, frame: str = 'world'):
        t = np.array(times, dtype=float).reshape(-1)
        p = np.array(positions, dtype=float)
        if t.size == 0:
            raise TrajectoryError('a trajectory needs at least one waypoint')
        if p.shape != (t.size, 3):
            raise TrajectoryError(f'positions must be {t.size} xyz triples (shape ({t.size}, 3)), got shape {p.shape}')
        if not np.all(np.isfinite(t)):
            raise TrajectoryError(f'waypoint times must be finite: {t.tolist()}')
        if not np.all(np.isfinite(p)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(p), axis=1))[0])
            raise TrajectoryError(f'waypoint {bad} (t={t[bad]}) has a non-finite position {p[bad].tolist()}')
        dt = np.diff(t)
        if np.any(dt <= 0.0):
            k = int(np.flatnonzero(dt <= 0.0)[0])
            raise TrajectoryError(f'waypoint times must be strictly increasing: waypoint {k + 1} has t={t[k + 1]} '
                                  f'after t={t[k]}')
        if interpolation not in INTERPOLATIONS:
            raise TrajectoryError(f'interpolation {interpolation!r} is not one of {list(INTERPOLATIONS)}')
        if not isinstance(frame, str) or not frame:
            raise TrajectoryError(f'frame must be a non-empty string, got {frame!r}')
        q = None
        if orientations is not None:
            q = np.array(orientations, dtype=float)
            if q.shape != (t.size, 4):
                raise TrajectoryError(f'orientations must be {t.size} xyzw quaternions (shape ({t.size}, 4)), '
                                      f'got shape {q.shape}')
            norm = np.linalg.norm(q, axis=1)
            bad = ~np.isfinite(norm) | (norm < 1e-9)
            if np.any(bad):
                k = int(np.flatnonzero(bad)[0])
                raise TrajectoryError(f'waypoint {k} (t={t[k]}) has an invalid quaternion {q[k].tolist()}')
            q = q / norm[:, None]
            # One hemisphere along the path, so each segment turns the short way.
            for k in range(1, t.size):
                if q[k] @ q[k - 1] < 0.0:
                    q[k] = -q[k]
        self._t, self._p, self._q, self._dt = t, p, q, dt
        for a in (t, p, dt) + ((q,) if q is not None else ()):
            a.setflags(write=False)
        # The same numbers as Python floats, for the evaluation at one time (`_at`).
        self._tl, self._pl, self._dtl = t.tolist(), p.tolist(), dt.tolist()
        self.interpolation = interpolation
        self.frame = frame
        self.loop = bool(loop)
        if self.loop:
            self._check_closed()

    # ------------------------------------------------------------ facts
    @property
    def times(self) -> np.ndarray:
        return self._t

    @property
    def positions(self) -> np.ndarray:
        return self._p

    @property
    def orientations(self) -> np.ndarray | None:
        """(n, 4) unit quaternions xyzw (sign-aligned along the path), or None."""
        return self._q

    @property
    def t_start(self) -> float:
        return float(self._t[0])

    @property
    def t_end(self) -> float:
        return float(self._t[-1])

    @property
    def duration(self) -> float:
        """t_last − t_first [s]; the loop period when looping."""
        return float(self._t[-1] - self._t[0])

    def __len__(self) -> int:
        return int(self._t.size)

    def __repr__(self) -> str:
        return (f'HeadTrajectory({len(self)} waypoints, t {self.t_start}..{self.t_end} s, {self.interpolation}, '
                f'loop={self.loop}, frame={self.frame!r})')

    def max_speed(self) -> float:
        """Largest speed ‖ṗ‖ [m/s] anywhere on the trajectory (exact: ‖Δp‖/T per
        segment for linear, 15/8 of it for smooth; a closed loop adds no jump)."""
        if len(self) < 2:
            return 0.0
        v = np.linalg.norm(np.diff(self._p, axis=0), axis=1) / self._dt
        return float(v.max() * (SMOOTH_PEAK if self.interpolation == 'smooth' else 1.0))

    def with_loop(self, loop: bool = True) -> 'HeadTrajectory':
        """The same waypoints, looping or not (a loop is checked to be closed)."""
        return HeadTrajectory(self._t, self._p, self._q, interpolation=self.interpolation, loop=loop,
                              frame=self.frame)

    def _check_closed(self) -> None:
        if len(self) < 2:
            return
        gap = float(np.linalg.norm(self._p[-1] - self._p[0]))
        if gap > LOOP_TOL:
            raise TrajectoryError(f'loop: the last waypoint {self._p[-1].tolist()} (t={self.t_end}) must equal the '
                                  f'first {self._p[0].tolist()}, else the head jumps {gap:.6g} m once per period; '
                                  'add a closing waypoint')
        if self._q is not None and 1.0 - abs(float(self._q[-1] @ self._q[0])) > LOOP_TOL:
            raise TrajectoryError(f'loop: the last orientation {self._q[-1].tolist()} must equal the first '
                                  f'{self._q[0].tolist()}')

    # ------------------------------------------------------------ evaluation
    def _locate(self, t):
        """(scalar input?, segment index (m,), τ (m,), inside (m,)) for times t."""
        ta = np.asarray(t, dtype=float)
        scalar = ta.ndim == 0
        ta = np.atleast_1d(ta).reshape(-1)
        if not np.all(np.isfinite(ta)):
            raise ValueError(f't must be finite, got {ta[~np.isfinite(ta)][0]}')
        t0 = self._t[0]
        if self.loop and self.duration > 0.0:
            ta = np.where(ta > t0, t0 + np.mod(ta - t0, self.duration), ta)
        if len(self) < 2:
            zeros = np.zeros(ta.size, dtype=np.intp)
            return scalar, zeros, np.zeros(ta.size), np.zeros(ta.size, dtype=bool)
        i = np.clip(np.searchsorted(self._t, ta, side='right') - 1, 0, len(self) - 2)
        tau = np.clip((ta - self._t[i]) / self._dt[i], 0.0, 1.0)
        inside = (ta >= t0) & (ta < self._t[-1])
        return scalar, i, tau, inside

    def _at(self, t: float):
        """`_locate` and `_profile` for one time t (a Python float) and ≥ 2 waypoints, in
        Python floats: (i, s(τ), ds/dτ, inside), the same operations in the same order on
        the same numbers as the array path (bit for bit), without numpy's per-call cost
        (a control loop samples the head once a tick: ~10 µs here against ~100 µs)."""
        if not math.isfinite(t):
            raise ValueError(f't must be finite, got {t}')
        T = self._tl
        t0 = T[0]
        if self.loop and t > t0:
            d = T[-1] - t0
            if d > 0.0:
                t = t0 + (t - t0) % d          # np.mod's floor remainder, as Python's %
        last = len(T) - 2
        i = bisect.bisect_right(T, t) - 1      # np.searchsorted(.., side='right') - 1
        i = 0 if i < 0 else (last if i > last else i)
        tau = (t - T[i]) / self._dtl[i]
        tau = 0.0 if tau < 0.0 else (1.0 if tau > 1.0 else tau)     # np.clip(.., 0, 1)
        if self.interpolation == 'linear':
            s, ds = tau, 1.0
        else:
            t2 = tau * tau
            s, ds = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2), 30.0 * t2 * (1.0 - 2.0 * tau + t2)
        return i, s, ds, t0 <= t < T[-1]

    def position(self, t):
        """Position [m] at time t [s]: (3,) for a scalar t, (m, 3) for m times."""
        if type(t) is float and len(self._tl) >= 2:
            i, s, _, _ = self._at(t)
            a, b = self._pl[i], self._pl[i + 1]
            return np.array((a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), a[2] + s * (b[2] - a[2])))
        scalar, i, tau, _ = self._locate(t)
        if len(self) < 2:
            out = np.repeat(self._p[:1], tau.size, axis=0)
        else:
            s, _ = _profile(tau, self.interpolation)
            out = self._p[i] + s[:, None] * (self._p[i + 1] - self._p[i])
        return out[0] if scalar else out

    def velocity(self, t):
        """Velocity [m/s] at time t [s] (zero while holding before the start and
        after the end; at a waypoint, that of the segment starting there)."""
        if type(t) is float and len(self._tl) >= 2:
            i, _, ds, inside = self._at(t)
            a, b = self._pl[i], self._pl[i + 1]
            f = ds * (1.0 if inside else 0.0) / self._dtl[i]
            return np.array((f * (b[0] - a[0]), f * (b[1] - a[1]), f * (b[2] - a[2])))
        scalar, i, tau, inside = self._locate(t)
        if len(self) < 2:
            out = np.zeros((tau.size, 3))
        else:
            _, ds = _profile(tau, self.interpolation)
            out = (ds * inside / self._dt[i])[:, None] * (self._p[i + 1] - self._p[i])
        return out[0] if scalar else out

    def orientation(self, t):
        """Unit quaternion xyzw at time t [s] ((4,) or (m, 4)); identity without
        orientations."""
        scalar, i, tau, _ = self._locate(t)
        if self._q is None:
            out = np.tile([0.0, 0.0, 0.0, 1.0], (tau.size, 1))
        elif len(self) < 2:
            out = np.repeat(self._q[:1], tau.size, axis=0)
        else:
            s, _ = _profile(tau, self.interpolation)
            out = _slerp(self._q[i], self._q[i + 1], s)
        return out[0] if scalar else out

    def pose(self, t):
        """(position [m], quaternion xyzw) at time t [s]."""
        return self.position(t), self.orientation(t)

    # ------------------------------------------------------------ output
    def to_dict(self) -> dict:
        """The YAML form (:func:`from_dict` reads it back)."""
        wps = []
        for k in range(len(self)):
            w = {'t': float(self._t[k]), 'position': [float(x) for x in self._p[k]]}
            if self._q is not None:
                w['orientation'] = [float(x) for x in self._q[k]]
            wps.append(w)
        return {'frame': self.frame, 'interpolation': self.interpolation, 'loop': self.loop, 'waypoints': wps}

    def to_csv(self, path) -> Path:
        """Write the waypoints as CSV (floats in repr form: they read back exactly)."""
        path = Path(path)
        cols = _CSV_POS + (_CSV_QUAT if self._q is not None else ())
        with open(path, 'w', newline='') as f:
            w = csv.writer(f)
            w.writerow(cols)
            for k in range(len(self)):
                row = [self._t[k], *self._p[k]] + (list(self._q[k]) if self._q is not None else [])
                w.writerow([repr(float(x)) for x in row])
        return path


def _slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Row-wise slerp of unit quaternions (q0·q1 ≥ 0 by construction)."""
    dot = np.clip(np.sum(q0 * q1, axis=1), -1.0, 1.0)
    theta = np.arccos(dot)
    small = theta < 1e-6
    sin_t = np.where(small, 1.0, np.sin(theta))
    a = np.where(small, 1.0 - s, np.sin((1.0 - s) * theta) / sin_t)
    b = np.where(small, s, np.sin(s * theta) / sin_t)
    q = a[:, None] * q0 + b[:, None] * q1
    return q / np.linalg.norm(q, axis=1)[:, None]


# ---------------------------------------------------------------- loaders
def _number(v, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TrajectoryError(f'{what} must be a number, got {v!r}')
    return float(v)


def _vector(v, n: int, what: str) -> list:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise TrajectoryError(f'{what} must be a list of {n} numbers, got {v!r}')
    return [_number(x, what) for x in v]


def from_dict(data, source: str = 'trajectory') -> HeadTrajectory:
    """A trajectory from the YAML form (see the module docstring); ``source``
    names it in error messages."""
    if not isinstance(data, dict):
        raise TrajectoryError(f'{source}: expected a mapping with keys {list(_YAML_KEYS)}, got {type(data).__name__}')
    unknown = sorted(set(data) - set(_YAML_KEYS))
    if unknown:
        raise TrajectoryError(f'{source}: unknown keys {unknown}; allowed: {list(_YAML_KEYS)}')
    wps = data.get('waypoints')
    if not isinstance(wps, list) or not wps:
        raise TrajectoryError(f'{source}: waypoints must be a non-empty list of {{t, position[, orientation]}}')
    times, positions, quats = [], [], []
    for k, w in enumerate(wps):
        where = f'{source}: waypoint {k}'
        if not isinstance(w, dict):
            raise TrajectoryError(f'{where} must be a mapping {{t, position[, orientation]}}, got {w!r}')
        unknown = sorted(set(w) - set(_WAYPOINT_KEYS))
        if unknown:
            raise TrajectoryError(f'{where}: unknown keys {unknown}; allowed: {list(_WAYPOINT_KEYS)}')
        for key in ('t', 'position'):
            if key not in w:
                raise TrajectoryError(f'{where} has no {key!r}')
        times.append(_number(w['t'], f'{where} t'))
        positions.append(_vector(w['position'], 3, f'{where} position'))
        quats.append(None if w.get('orientation') is None else _vector(w['orientation'], 4, f'{where} orientation'))
    given = [q is not None for q in quats]
    if any(given) and not all(given):
        raise TrajectoryError(f'{source}: orientation is given at waypoints {[k for k, g in enumerate(given) if g]} '
                              'only; give it at every waypoint or at none')
    loop = data.get('loop', False)
    if not isinstance(loop, bool):
        raise TrajectoryError(f'{source}: loop must be true or false, got {loop!r}')
    desc = data.get('description', '')
    if not isinstance(desc, str):
        raise TrajectoryError(f'{source}: description must be text')
    try:
        return HeadTrajectory(times, positions, quats if all(given) else None,
                              interpolation=data.get('interpolation', 'linear'), loop=loop,
                              frame=data.get('frame', 'world'))
    except TrajectoryError as e:
        raise TrajectoryError(f'{source}: {e}') from None


def load_yaml(path_or_name) -> HeadTrajectory:
    """A trajectory from a YAML file: an existing .yaml path, or a name in
    config/heads (``find_config('heads', name)``)."""
    path = find_config('heads', str(path_or_name))
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise TrajectoryError(f'{path}: not valid YAML: {e}') from None
    return from_dict(data, source=str(path))


def resolve_csv(path_or_name) -> Path:
    """An existing CSV path, or ``config/heads/<name>`` / ``<name>.csv``."""
    p = Path(path_or_name)
    if str(path_or_name) and p.is_file():
        return p
    folder = config_dir() / 'heads'
    for cand in (folder / str(path_or_name), folder / f'{path_or_name}.csv'):
        if str(path_or_name) and cand.is_file():
            return cand
    raise FileNotFoundError(f'no head CSV {str(path_or_name)!r}: not a file, nor one of '
                            f'{sorted(x.name for x in folder.glob("*.csv"))} in {folder}')


def _rows(lines: Iterable[str]):
    for n, line in enumerate(lines, start=1):
        if line.strip() and not line.lstrip().startswith('#'):
            yield n, line


def load_csv(path, *, interpolation: str = 'linear', loop: bool = False, frame: str = 'world') -> HeadTrajectory:
    """A trajectory from a CSV file with header ``t,x,y,z[,qx,qy,qz,qw]``."""
    path = Path(path)
    with open(path, newline='') as f:
        numbered = list(_rows(f))
    if not numbered:
        raise TrajectoryError(f'{path}: empty; expected a header {",".join(_CSV_POS)}[,{",".join(_CSV_QUAT)}]')
    header_line, header = numbered[0][0], [c.strip() for c in next(csv.reader([numbered[0][1]]))]
    allowed = [set(_CSV_POS), set(_CSV_POS + _CSV_QUAT)]
    if set(header) not in allowed or len(set(header)) != len(header):
        raise TrajectoryError(f'{path}:{header_line}: header {header} must be the columns '
                              f'{list(_CSV_POS)} or {list(_CSV_POS + _CSV_QUAT)} (any order)')
    col = {name: k for k, name in enumerate(header)}
    has_q = 'qw' in col
    times, positions, quats = [], [], []
    for (n, line) in numbered[1:]:
        cells = [c.strip() for c in next(csv.reader([line]))]
        if len(cells) != len(header):
            raise TrajectoryError(f'{path}:{n}: {len(cells)} values for the {len(header)} columns {header}')
        try:
            vals = {name: float(cells[k]) for name, k in col.items()}
        except ValueError:
            raise TrajectoryError(f'{path}:{n}: not a number in {cells}') from None
        times.append(vals['t'])
        positions.append([vals[c] for c in 'xyz'])
        if has_q:
            quats.append([vals[c] for c in _CSV_QUAT])
    try:
        return HeadTrajectory(times, positions, quats if has_q else None, interpolation=interpolation, loop=loop,
                              frame=frame)
    except TrajectoryError as e:
        raise TrajectoryError(f'{path}: {e}') from None


# ------------------------------------------------------------ random head paths

HEAD_PATH_KINDS = ('approach', 'stop_stay', 'cross_hand', 'descend')


def random_head_path(seed: int, index: int, targets, hand_a, hand_b, *, t_window=(0.5, 5.0),
                     speed=(0.1, 1.6), duration: float = 9.0) -> tuple[HeadTrajectory, dict]:
    """Path `index` of the seeded random head set (independent of every other index:
    its own generator, np.random.default_rng((seed, index))), for an arm whose link
    points are `targets` {name: (3,)} [m] and whose hand moves between hand_a and
    hand_b (3,) [m] (world = robot base, z up).

    Kinds (index % 4, HEAD_PATH_KINDS): 'approach' from a direction all around and
    above (azimuth uniform, elevation 0-70°) toward a random link point, stopping a
    random 0.05-0.4 m short of it, then going back; 'stop_stay' the same approach
    stopping 0.0-0.25 m short and staying to the end; 'cross_hand' a straight pass
    through a random point of the hand's path (±0.1 m) at a random height offset;
    'descend' from 0.6-1.0 m above a link point straight down to 0.05-0.3 m above it,
    staying. Speed uniform in `speed` [m/s] (constant along each move, linear
    interpolation); the move starts at a random time in t_window [s].

    Returns (trajectory, description dict: kind, speed, target, start, t_move).
    """
    rng = np.random.default_rng((int(seed), int(index)))
    kind = HEAD_PATH_KINDS[index % len(HEAD_PATH_KINDS)]
    names = sorted(targets)
    tname = names[int(rng.integers(len(names)))]
    target = np.asarray(targets[tname], dtype=float)
    v = float(rng.uniform(*speed))
    t0 = float(rng.uniform(*t_window))
    hand_a, hand_b = np.asarray(hand_a, dtype=float), np.asarray(hand_b, dtype=float)
    if kind in ('approach', 'stop_stay'):
        az, el = rng.uniform(0.0, 2 * np.pi), np.deg2rad(rng.uniform(0.0, 70.0))
        u = np.array((np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)))
        start = target + float(rng.uniform(0.8, 1.3)) * u
        short = float(rng.uniform(0.05, 0.4) if kind == 'approach' else rng.uniform(0.0, 0.25))
        end = target + short * u
    elif kind == 'cross_hand':
        tname = 'hand_path'
        target = hand_a + float(rng.uniform(0.0, 1.0)) * (hand_b - hand_a) + rng.uniform(-0.1, 0.1, size=3)
        az = rng.uniform(0.0, 2 * np.pi)
        u = np.array((np.cos(az), np.sin(az), float(rng.uniform(-0.3, 0.3))))
        u /= np.linalg.norm(u)
        half = float(rng.uniform(0.7, 1.0))
        start, end = target + half * u, target - half * u
    else:  # descend
        up = np.array((0.0, 0.0, 1.0))
        start = target + float(rng.uniform(0.6, 1.0)) * up
        end = target + float(rng.uniform(0.05, 0.3)) * up
    t1 = t0 + float(np.linalg.norm(end - start)) / v
    times, pos = [0.0, t0, t1], [start, start, end]
    if kind == 'approach':
        t2 = t1 + float(rng.uniform(0.3, 1.5))
        times += [t2, t2 + float(np.linalg.norm(end - start)) / v]
        pos += [end, start]
    if times[-1] < duration:
        times.append(duration + 1.0)
        pos.append(pos[-1])
    traj = HeadTrajectory(times, np.array(pos), interpolation='linear')
    return traj, dict(index=int(index), kind=kind, speed=v, target=tname, start=start.tolist(), end=end.tolist(),
                      t_move=t0)


def random_head_paths(seed: int, n: int, targets, hand_a, hand_b, **kw):
    """The first n paths of the seeded set (`random_head_path` for index 0..n-1)."""
    return [random_head_path(seed, i, targets, hand_a, hand_b, **kw) for i in range(n)]
