"""Where the package's data files are: the checkout's config/ when run from source,
share/robot_impedance/config after ``colcon build`` (found through the ament index)."""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

__all__ = ['config_dir', 'find_config', 'robot_defaults']

_SOURCE_CONFIG = Path(__file__).resolve().parents[2] / 'config'


@lru_cache(maxsize=None)
def config_dir() -> Path:
    if _SOURCE_CONFIG.is_dir():
        return _SOURCE_CONFIG
    try:
        from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415
        return Path(get_package_share_directory('robot_impedance')) / 'config'
    except Exception as e:  # noqa: BLE001
        raise FileNotFoundError('robot_impedance config/ not found: run from the checkout, or source an '
                                f'install that has it ({e})') from None


def find_config(kind: str, name_or_path: str) -> Path:
    """A YAML file: an existing path, or ``config/<kind>/<name>.yaml``."""
    p = Path(name_or_path)
    if p.suffix in ('.yaml', '.yml') and p.exists():
        return p
    folder = config_dir() / kind
    cand = folder / f'{name_or_path}.yaml'
    if cand.exists():
        return cand
    raise FileNotFoundError(f'no {kind[:-1] if kind.endswith("s") else kind} {name_or_path!r}: not a YAML path, '
                            f'nor one of {sorted(x.stem for x in folder.glob("*.yaml"))} in {folder}')


@lru_cache(maxsize=None)
def _robot_file(robot: str) -> dict:
    import yaml  # noqa: PLC0415
    path = config_dir() / 'robots' / f'{robot}.yaml'
    if not path.exists():
        return {}
    return yaml.safe_load(path.read_text()) or {}


def robot_defaults(robot: str, node: str) -> dict:
    """The per-robot defaults of ``node`` (config/robots/<robot>.yaml, its section):
    they replace the node's declared defaults, under anything given explicitly."""
    sec = _robot_file(str(robot)).get(node) or {}
    return {k: (tuple(v) if isinstance(v, list) else v) for k, v in sec.items()}
