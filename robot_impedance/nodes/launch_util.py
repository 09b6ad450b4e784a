"""What the launch files (launch/*.launch.py) take from the package: the installed
parameter files and a scenario's node parameters (one source of truth: the scenario
the runner runs), without ``launch`` itself, so it is importable and tested anywhere."""
from __future__ import annotations

import os
from pathlib import Path

import yaml

__all__ = ['share_dir', 'node_params_files', 'scenario_node_params']

PACKAGE = 'robot_impedance'
# Per-run settings of a scenario that a session by hand does not take: it runs until
# stopped and writes no summary.
_SCENARIO_ONLY = {'sim_bridge': ('duration', 'summary_file', 'on_timeout', 'require_subscribers',
                                 'require_publishers')}


def share_dir() -> Path:
    """The package's share directory (the install space after colcon build), else the checkout."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            return Path(get_package_share_directory(PACKAGE))
        except (PackageNotFoundError, OSError):   # not installed; or no AMENT_PREFIX_PATH
            pass
    except ImportError:
        pass
    return Path(__file__).resolve().parents[2]


def node_params_files(exe: str) -> list[str]:
    """[config/nodes/<exe>.yaml] of the package (its defaults for a session by hand), or
    [] for a node without one (its declared defaults)."""
    path = share_dir() / 'config' / 'nodes' / f'{exe}.yaml'
    return [os.fspath(path)] if path.exists() else []


def scenario_node_params(scenario: str, exe: str) -> dict:
    """The parameters scenario ``scenario`` (config/scenarios/<name>.yaml) gives node
    ``exe``, without its per-run settings."""
    data = yaml.safe_load((share_dir() / 'config' / 'scenarios' / f'{scenario}.yaml').read_text())
    nodes = {k: dict(v or {}) for k, v in (data.get('nodes') or {}).items()}
    # Seed 2: both nodes in the same supervisor mode (the nodes' default, synchronous, unless
    # the scenario says), the supervisor with the controller's command limits
    # (robot_impedance.nodes.procs.seed2_prediction).
    from robot_impedance.nodes.procs import seed2_prediction
    seed2_prediction(nodes, 'lockstep')
    params = dict(nodes.get(exe) or {})
    for k in _SCENARIO_ONLY.get(exe, ()):
        params.pop(k, None)
    return params
