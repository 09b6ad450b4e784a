"""params.validate against its specs: seeded property tests with values of every
type (Python and numpy scalars, NaN and inf, strings, bools, arrays mixing them) for
every declared parameter of every node, checked against a plain statement of the rule
(the type is the default's; a number is finite and in range; an array has every
element of the element type, the length, the choices and the spec's check)."""
from __future__ import annotations

import importlib
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from robot_impedance.control.params import P, validate

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / 'tools'))
from param_table import NODES  # noqa: E402

SPECS = [s for m in NODES.values() for s in importlib.import_module(m).PARAMS]


def _is_int(v):
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v):
    return _is_int(v) or isinstance(v, (float, np.floating))


def _elem_ok(kind, v, spec):
    """Whether one scalar meets the element rule of ``kind`` (the rule, as stated)."""
    if kind == 'bool':
        return isinstance(v, (bool, np.bool_))
    if kind == 'str':
        return isinstance(v, str)
    if not _is_real(v):
        return False
    try:
        f = float(v)
    except OverflowError:
        return False
    if not math.isfinite(f):
        return False
    if kind == 'int' and not _is_int(v) and not f.is_integer():
        return False
    return (spec.lo is None or v >= spec.lo) and (spec.hi is None or v <= spec.hi)


def _kind(spec):
    d = spec.default
    for t in (bool, str, int, float):
        if isinstance(d, t):
            return t.__name__, False
    items = list(d)
    if items and all(isinstance(x, str) for x in items):
        return 'str', True
    if items and all(isinstance(x, bool) for x in items):
        return 'bool', True
    return ('str' if not items and spec.choices else 'float'), True


def expected_ok(spec, value) -> bool:
    kind, array = _kind(spec)
    if not array:
        if not _elem_ok(kind, value, spec):
            return False
        return not (kind == 'str' and spec.choices and value not in spec.choices)
    if isinstance(value, (str, bytes, dict)) or not isinstance(value, (list, tuple, np.ndarray)):
        return False
    items = list(value)
    if spec.length is not None and len(items) != spec.length:
        return False
    if not all(_elem_ok(kind, v, spec) for v in items):
        return False
    if spec.choices and any(v not in spec.choices for v in items):
        return False
    return spec.check is None or spec.check(items) is None


nonfinite = st.sampled_from([math.nan, -math.inf, math.inf, np.float64('nan'), np.float32('inf'),
                             np.float64('-inf'), np.float32('nan')])
scalars = st.one_of(
    st.none(), st.booleans(), st.just(np.bool_(True)),
    st.integers(-10 ** 6, 10 ** 6), st.integers().map(lambda i: i * 10 ** 30),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e4, 1e4).map(np.float64),
    st.floats(-1e4, 1e4, width=32).map(np.float32), st.integers(-100, 100).map(np.int64),
    nonfinite, st.text(max_size=6), st.sampled_from(['1.0', 'nan', '', 'compliance', 'lwr4', 'panda']),
    st.binary(max_size=4),
)


def values_for(spec):
    """Values a user (or a bug) could hand the spec: any scalar, arrays of any scalars,
    and near-valid ones (the default with one element replaced, resized, as numpy)."""
    arrays = st.lists(scalars, max_size=10)
    out = [scalars, arrays, arrays.map(tuple)]
    d = spec.default
    if isinstance(d, (list, tuple)) and len(d):
        base = list(d)

        @st.composite
        def one_changed(draw):
            v = list(base)
            v[draw(st.integers(0, len(v) - 1))] = draw(scalars)
            return v
        out += [one_changed(), st.just(np.asarray(base)) if not isinstance(base[0], str) else st.just(base),
                st.integers(0, 17).map(lambda n: (base * 17)[:n])]
    elif isinstance(d, (int, float)) and not isinstance(d, bool) and spec.lo is not None:
        lo, hi = float(spec.lo), float(spec.hi)
        out += [st.floats(lo - 1.0, hi + 1.0), st.floats(lo, hi).map(np.float64),
                st.integers(int(math.floor(lo)) - 1, int(math.ceil(min(hi, 1e9))) + 1)]
    return st.one_of(*out)


@pytest.mark.parametrize('spec', SPECS, ids=[f'{i}-{s.name}' for i, s in enumerate(SPECS)])
def test_every_default_is_accepted(spec):
    assert validate(spec, spec.default) is None, validate(spec, spec.default)


STRATEGIES = {}


def _values(i):
    if i not in STRATEGIES:
        STRATEGIES[i] = values_for(SPECS[i])
    return STRATEGIES[i]


@settings(max_examples=1000, derandomize=True, deadline=None, database=None)
@given(data=st.data(), i=st.integers(0, len(SPECS) - 1))
def test_validate_accepts_exactly_what_the_rule_says(data, i):
    """Any declared parameter of any node, any value: validate never raises, returns
    None or a reason naming the parameter, and accepts exactly what the rule accepts."""
    spec = SPECS[i]
    value = data.draw(_values(i))
    reason = validate(spec, value)
    assert reason is None or (isinstance(reason, str) and spec.name in reason), reason
    assert (reason is None) == expected_ok(spec, value), (spec.name, value, reason)


@pytest.mark.parametrize('value, refused', [
    (np.float64('nan'), True), (np.float32('inf'), True), (np.float64(3.0), False), (np.float32(3.0), False),
    (True, True), ('1.0', True), (3, False), (10 ** 400, True),
])
def test_a_float_spec(value, refused):
    spec = P('K', 1.0, 'a gain', lo=0.0, hi=1e5)
    assert (validate(spec, value) is not None) == refused, validate(spec, value)


@pytest.mark.parametrize('value, refused', [
    (3, False), (np.int64(3), False), (3.0, False), (3.5, True), (True, True), ('3', True), (math.nan, True),
])
def test_an_int_spec(value, refused):
    spec = P('n', 10, 'a count', lo=1, hi=100)
    assert (validate(spec, value) is not None) == refused, validate(spec, value)


@pytest.mark.parametrize('value', [['a', 0.0, 0.0], [0.0, 'a', 0.0], [0.0, 0.0, np.float64('nan')],
                                   [0.0, True, 0.0], 'abc', b'abc', 1.0, None, {'x': 1.0}])
def test_a_numeric_array_refuses_any_non_number_element_with_a_reason(value):
    spec = P('x_d', [0.0, 0.0, 0.5], 'a target', lo=-5.0, hi=5.0, length=3)
    reason = validate(spec, value)
    assert isinstance(reason, str) and 'x_d' in reason


def test_a_string_array_refuses_a_number_element():
    spec = P('links', ['a', 'b'], 'links')
    assert validate(spec, ['a', 'c']) is None
    assert validate(spec, ['a', 1.0]) is not None
    assert validate(spec, [1.0]) is not None
