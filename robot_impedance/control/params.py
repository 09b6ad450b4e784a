"""Declarative parameters: declared once with a description and a range, validated,
and swapped into the control loop whole at a tick boundary.

A node lists its parameters as :class:`P` specs and builds a :class:`ParamSet`. The
on-set callback refuses, with a reason, any change to an owned parameter that is
non-finite, out of range, of the wrong length or not one of its choices; the old
value is kept. Accepted changes are staged and :meth:`ParamSet.take` hands the
control loop a complete new snapshot (a frozen mapping) between ticks, never
mid-tick. The hot loop reads the snapshot, never ``get_parameter``.

A double parameter (or double array) takes an integer as users type it
(``ros2 param set /impedance_controller K_p 100``, ``K_p: 100`` in a params file): a
pre-set callback (and, at declaration, the override) turns it into a double before
the type check, so the parameter stays a double.

The validation is pure (:func:`validate`): the specs and their checks import no ROS
package (rcl_interfaces and rclpy are imported only to build descriptors and the
node's :class:`ParamSet`), so the node cores hold their specs as data. An array's
content check beyond the element range (a multiple of 8, unit quaternions, increasing
times) is the spec's ``check``, called in the same path as the range checks: a
refused SetParameters with a reason, never an exception at a later tick.
"""
from __future__ import annotations

import math
import numbers
import threading
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ['P', 'ParamSet', 'as_double', 'validate', 'check_snapshot', 'check_pose_waypoints']


@dataclass(frozen=True)
class P:
    """One parameter. ``lo``/``hi`` bound a number or every element of an array;
    ``length`` fixes an array's length; ``choices`` lists allowed strings;
    ``check(value)`` (arrays) returns the reason a value whose elements are in range
    is still refused, or None."""

    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    length: int | None = None
    choices: Sequence[str] | None = None
    read_only: bool = False
    unit: str = ''
    check: Callable[[Sequence], str | None] | None = None

    def descriptor(self):
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
        text = self.description + (f' [{self.unit}]' if self.unit else '')
        if self.choices:
            text += f' One of {list(self.choices)}.'
        if self.length is not None:
            text += f' {self.length} values.'
        d = ParameterDescriptor(name=self.name, description=text, read_only=self.read_only)
        if isinstance(self.default, bool) or self.lo is None or self.hi is None:
            return d
        if isinstance(self.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(self.lo), to_value=float(self.hi), step=0.0)]
        elif isinstance(self.default, int):
            d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi), step=0)]
        else:
            d.additional_constraints = f'each element in [{self.lo}, {self.hi}]'
        return d


def _wants_double(spec: P) -> bool:
    """Whether ``spec`` is a double or a double array."""
    d = spec.default
    if isinstance(d, bool):
        return False
    if isinstance(d, float):
        return True
    return isinstance(d, (list, tuple)) and len(d) > 0 and all(isinstance(x, float) for x in d)


def as_double(spec: P, value):
    """``value`` with an integer (or an array of integers) given for a double (double
    array) ``spec`` turned into a float (floats); anything else unchanged."""
    if not _wants_double(spec) or isinstance(value, bool):
        return value
    if isinstance(value, int):
        return float(value)
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        items = list(value.tolist() if hasattr(value, 'tolist') else value)
        if items and all(isinstance(x, int) and not isinstance(x, bool) for x in items):
            return [float(x) for x in items]
    return value


def _kind(spec: P) -> str:
    """What ``spec`` holds, decided by its default: 'bool', 'str', 'int', 'float',
    or an array of one of them ('bool[]', 'str[]', 'int[]', 'float[]'). An empty
    array default is a string array if the spec has choices, else a float array."""
    d = spec.default
    if isinstance(d, (bool, str)):
        return type(d).__name__
    if isinstance(d, int):
        return 'int'
    if isinstance(d, float):
        return 'float'
    items = list(d)
    if not items:
        return 'str[]' if spec.choices else 'float[]'
    if all(isinstance(x, bool) for x in items):
        return 'bool[]'
    if all(isinstance(x, str) for x in items):
        return 'str[]'
    if all(isinstance(x, int) and not isinstance(x, bool) for x in items):
        return 'int[]'
    return 'float[]'


def _is_bool(v) -> bool:
    return isinstance(v, (bool, np.bool_))


def _number_reason(kind: str, v) -> str | None:
    """Why ``v`` is not a finite number of ``kind`` ('int' or 'float'), or None.

    A float takes any real number (int, float, numpy's); an int takes an integer or a
    float with an integral value. Neither takes a bool, a string or anything else."""
    if _is_bool(v) or not isinstance(v, numbers.Real):
        return f'must be {"an integer" if kind == "int" else "a number"}, got {type(v).__name__} {v!r}'
    try:
        f = float(v)
    except (TypeError, ValueError, OverflowError):
        return f'{v!r} is not a finite number'
    if not math.isfinite(f):
        return f'{v} is not finite'
    if kind == 'int' and not isinstance(v, numbers.Integral) and not f.is_integer():
        return f'must be an integer, got {v!r}'
    return None


def validate(spec: P, value) -> str | None:
    """The reason ``value`` is refused for ``spec``, or None if it is acceptable.

    The type is the default's (:func:`_kind`): a bool spec takes a bool only; a string
    spec a string (one of the choices, if any); a float spec any finite real number
    (Python's or numpy's, never a bool or a string); an int spec an integer (or an
    integral float); an array spec a sequence (not a string) whose every element is of
    the element type, so a numeric array refuses a string, a bool or a non-finite
    number anywhere in it. Then the length, the range of every number, the choices and
    the spec's ``check``."""
    kind = _kind(spec)
    if kind == 'bool':
        return None if _is_bool(value) else f'{spec.name} must be a bool, got {type(value).__name__}'
    if kind == 'str':
        if not isinstance(value, str):
            return f'{spec.name} must be a string, got {type(value).__name__}'
        if spec.choices and value not in spec.choices:
            return f'{spec.name}={value!r} is not one of {list(spec.choices)}'
        return None
    if kind in ('int', 'float'):
        values, what, elem = [value], spec.name, kind
        reason = _number_reason(kind, value)
        if reason is not None:
            return f'{spec.name} {reason}'
    else:
        if isinstance(value, (str, bytes, dict)) or not hasattr(value, '__len__') or not hasattr(value, '__iter__'):
            return f'{spec.name} must be an array, got {type(value).__name__}'
        values = list(value.tolist() if isinstance(value, np.ndarray) else value)
        what, elem = f'{spec.name} element', kind[:-2]
        if spec.length is not None and len(values) != spec.length:
            return f'{spec.name} needs {spec.length} values, got {len(values)}'
        for i, v in enumerate(values):
            if elem == 'str':
                ok = isinstance(v, str)
            elif elem == 'bool':
                ok = _is_bool(v)
            else:
                reason = _number_reason(elem, v)
                if reason is not None:
                    return f'{what} {i} {reason}'
                continue
            if not ok:
                return f'{what} {i} must be a {elem}, got {type(v).__name__} {v!r}'
        if spec.choices:
            bad = [v for v in values if v not in spec.choices]
            return f'{spec.name} values {bad} are not in {list(spec.choices)}' if bad else None
        if elem in ('str', 'bool'):
            return None
    for v in values:
        if spec.lo is not None and v < spec.lo:
            return f'{what} {v} is below the minimum {spec.lo}'
        if spec.hi is not None and v > spec.hi:
            return f'{what} {v} is above the maximum {spec.hi}'
    if spec.check is not None:
        reason = spec.check(values)
        if reason is not None:
            return f'{spec.name}: {reason}'
    return None


def check_snapshot(specs: Sequence[P], values, *, check=None, where: str = 'parameters') -> None:
    """Raise ValueError for what a node refuses when it starts with ``values`` (a
    mapping of name -> value): a name no spec of ``specs`` declares, a value
    :func:`validate` refuses, or the reason of the snapshot's ``check`` (the node's
    cross-parameter rule). The in-process loops build their parameter snapshots
    without a node; this is their side of the nodes' validation."""
    known = {s.name: s for s in specs}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f'{where}: unknown parameters {unknown}')
    for name, v in values.items():
        reason = validate(known[name], v)
        if reason is not None:
            raise ValueError(f'{where}: parameter {reason}')
    if check is not None:
        reason = check(values)
        if reason is not None:
            raise ValueError(f'{where}: {reason}')


QUAT_NORM_TOL = 1e-3


def check_pose_waypoints(values) -> str | None:
    """[0.0] (hold the first pose), or 8 numbers per waypoint (t, x, y, z, qx, qy,
    qz, qw) with unit quaternions (|‖q‖ − 1| ≤ 1e-3), |x|, |y|, |z| ≤ 5 m and strictly
    increasing times."""
    if len(values) == 1 and values[0] == 0.0:
        return None
    if len(values) == 0 or len(values) % 8:
        return f'needs 8 numbers per waypoint (t, x, y, z, qx, qy, qz, qw) or [0.0], got {len(values)}'
    rows = [values[i:i + 8] for i in range(0, len(values), 8)]
    for i, (t, x, y, z, qx, qy, qz, qw) in enumerate(rows):
        if max(abs(x), abs(y), abs(z)) > 5.0:
            return f'waypoint {i}: position {[x, y, z]} beyond ±5 m'
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if abs(n - 1.0) > QUAT_NORM_TOL:
            return f'waypoint {i}: quaternion norm {n:.6g} is not 1'
        if i and not t > rows[i - 1][0]:
            return f'waypoint {i}: time {t} is not after {rows[i - 1][0]}'
    return None


class ParamSet:
    """The node's owned parameters, validated, with an atomic snapshot."""

    def __init__(self, node, specs: Sequence[P], *, robot_defaults: str | None = None, check=None):
        """``robot_defaults``: the node's section name in config/robots/<robot>.yaml;
        the specs after ``robot`` (declared first) take their defaults from it (a value
        given explicitly still wins). ``check(values) -> reason | None``: a test of the
        whole snapshot a change would make (e.g. one parameter allowed only with
        another), refused like a range."""
        self._node = node
        self._specs = {s.name: s for s in specs}
        self._check = check
        values = {}
        # Overrides (--params-file, -p) are read at declaration, without the pre-set
        # callback: an integer for a double becomes a double here. (rclpy keeps them
        # in Node._parameter_overrides; there is no public setter.)
        from rclpy.parameter import Parameter
        node_overrides = getattr(node, '_parameter_overrides', {})
        for s in specs:
            o = node_overrides.get(s.name)
            if o is not None:
                v = as_double(s, o.value)
                if v is not o.value:
                    node_overrides[s.name] = Parameter(s.name, value=v)
        overrides = {}      # the robot's defaults (config/robots/<robot>.yaml), once `robot` is known
        for s in specs:
            # Array defaults are declared with their type so an override of the
            # same type is accepted; the descriptor carries the range as text.
            default = as_double(s, overrides.get(s.name, s.default))
            default = list(default) if isinstance(default, (list, tuple)) else default
            p = node.declare_parameter(s.name, default, s.descriptor())
            v = p.value
            reason = validate(s, v)
            if reason is not None:
                raise ValueError(f'parameter {reason}')
            values[s.name] = tuple(v) if isinstance(v, (list, tuple)) or hasattr(v, 'tolist') else v
            if s.name == 'robot' and robot_defaults is not None:
                from robot_impedance.model.resources import robot_defaults as _rd  # noqa: PLC0415
                overrides = _rd(v, robot_defaults)
        if check is not None:
            reason = check(values)
            if reason is not None:
                raise ValueError(f'parameters: {reason}')
        self._lock = threading.Lock()
        self._current = MappingProxyType(dict(values))
        self._staged: dict | None = None
        self.version = 0
        node.add_pre_set_parameters_callback(self._pre_set)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    @property
    def values(self):
        """The snapshot in force (read-only mapping)."""
        return self._current

    def _pre_set(self, params):
        """Integers given for owned double parameters, as doubles (before the type check)."""
        from rclpy.parameter import Parameter
        out = []
        for p in params:
            spec = self._specs.get(p.name)
            v = as_double(spec, p.value) if spec is not None else p.value
            out.append(p if v is p.value else Parameter(p.name, value=v))
        return out

    def _on_set(self, params):
        from rcl_interfaces.msg import SetParametersResult
        for p in params:
            spec = self._specs.get(p.name)
            if spec is None:
                continue  # not ours (e.g. use_sim_time): leave it to its owner
            reason = validate(spec, p.value)
            if reason is not None:
                self._node.get_logger().warning(f'refused: {reason}; keeping {p.name}={self._current[p.name]!r}')
                return SetParametersResult(successful=False, reason=reason)
        if self._check is not None:
            with self._lock:
                after = dict(self._staged if self._staged is not None else self._current)
            after.update({p.name: p.value for p in params if p.name in self._specs})
            reason = self._check(after)
            if reason is not None:
                self._node.get_logger().warning(f'refused: {reason}')
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _post_set(self, params) -> None:
        with self._lock:
            staged = dict(self._staged if self._staged is not None else self._current)
            for p in params:
                if p.name in self._specs:
                    v = p.value
                    staged[p.name] = tuple(v) if not isinstance(v, (str, bool, int, float)) else v
            self._staged = staged

    def take(self):
        """Between ticks: the new snapshot if anything changed since the last take,
        else None. The caller rebuilds its core objects from it."""
        with self._lock:
            if self._staged is None:
                return None
            self._current = MappingProxyType(self._staged)
            self._staged = None
            self.version += 1
            return self._current
