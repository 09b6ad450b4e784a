"""The package's layers (README, Architecture): each sub-package imports only its own
layer and the ones below it, and only the node layer and the layers above it (which
start nodes) import rclpy or a ROS message package."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / 'robot_impedance'
# Lowest first. A module may import its own layer and the layers to its left.
LAYERS = ['kernels', 'model', 'io', 'sim', 'control', 'safety', 'nodes', 'experiments', 'bench']
# Top-level modules of the package and the layer they belong to.
TOP = {'benchmark': 'bench'}
# The layers that may talk ROS: the nodes, and what starts and reads them.
ROS_LAYERS = {'nodes', 'experiments', 'bench'}
ROS_ROOTS = ('rclpy', 'rosidl_runtime_py', 'rosgraph_msgs', 'builtin_interfaces', 'rcl_interfaces')


def _is_ros(name: str) -> bool:
    root = name.split('.')[0]
    return root in ROS_ROOTS or root.endswith('_msgs') or root.endswith('_srvs')


def _layer_of(path: Path) -> str | None:
    rel = path.relative_to(PKG)
    if len(rel.parts) == 1:
        return TOP.get(rel.stem)     # None: the package's __init__
    return rel.parts[0] if rel.parts[0] in LAYERS else None


def _imports(path: Path, *, module_level: bool = False):
    """(line, imported module) of every import in the file, at any depth (only those
    run when the module is imported, with ``module_level``), except those under
    ``if TYPE_CHECKING:``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and 'TYPE_CHECKING' in ast.unparse(node.test):
            skip.update(id(n) for b in node.body for n in ast.walk(b))
        if module_level and isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            skip.update(id(n) for n in ast.walk(node) if n is not node)
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = path.relative_to(ROOT).with_suffix('').parts
                base = base[:len(base) - node.level] if path.name != '__init__.py' else base[:len(base) - node.level]
                mod = '.'.join(base + ((node.module,) if node.module else ()))
            else:
                mod = node.module or ''
            yield node.lineno, mod
            if mod == 'robot_impedance' or (mod.startswith('robot_impedance.') and mod.count('.') == 1):
                for a in node.names:   # `from robot_impedance import control` forms
                    yield node.lineno, f'{mod}.{a.name}'


def _modules():
    return sorted(p for p in PKG.rglob('*.py') if '__pycache__' not in p.parts)


def test_every_module_sits_in_a_layer():
    stray = [str(p.relative_to(ROOT)) for p in _modules()
             if _layer_of(p) is None and p != PKG / '__init__.py']
    assert not stray, f'modules outside the layers {LAYERS}: {stray}'


def test_imports_go_only_downwards():
    up = []
    for path in _modules():
        layer = _layer_of(path)
        if layer is None:
            continue
        rank = LAYERS.index(layer)
        for line, mod in _imports(path):
            parts = mod.split('.')
            if parts[0] != 'robot_impedance' or len(parts) < 2:
                continue
            target = TOP.get(parts[1], parts[1])
            if target in LAYERS and LAYERS.index(target) > rank:
                up.append(f'{path.relative_to(ROOT)}:{line} ({layer}) imports {mod} ({target})')
    assert not up, 'imports against the layer order:\n' + '\n'.join(up)


def test_only_the_ros_layers_import_ros():
    """At import. A function that builds or decodes a message for a node (a
    parameter descriptor, a JointState template) imports the class where it runs."""
    leaks = []
    for path in _modules():
        layer = _layer_of(path)
        if layer in ROS_LAYERS:
            continue
        for line, mod in _imports(path, module_level=True):
            if _is_ros(mod):
                leaks.append(f'{path.relative_to(ROOT)}:{line} ({layer}) imports {mod}')
    assert not leaks, 'ROS outside the node layers:\n' + '\n'.join(leaks)


@pytest.mark.parametrize('layer', [x for x in LAYERS if x not in ROS_LAYERS])
def test_importing_a_pure_layer_loads_no_ros(layer):
    """Behaviourally: import every module of the layer in a fresh interpreter; no
    rclpy and no message package is loaded."""
    mods = ['robot_impedance.' + '.'.join(p.relative_to(PKG).with_suffix('').parts).removesuffix('.__init__')
            for p in _modules() if _layer_of(p) == layer]
    code = ('import importlib, json, sys\n'
            f'for m in {mods!r}: importlib.import_module(m)\n'
            'print(json.dumps(sorted(sys.modules)))')
    done = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    loaded = [m for m in json.loads(done.stdout.strip().splitlines()[-1]) if _is_ros(m)]
    assert not loaded, f'importing {layer} loads {loaded[:10]}'
