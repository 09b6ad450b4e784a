"""Print the markdown parameter table of each node from its declared specs
(the README's tables are generated with this; test_docs checks they match)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

NODES = {
    'sim_bridge': 'robot_impedance.nodes.sim_bridge_node',
    'impedance_controller': 'robot_impedance.nodes.controller_node',
    'torque_observer': 'robot_impedance.nodes.observer_node',
    'scbf_supervisor': 'robot_impedance.nodes.supervisor_node',
    'head_pose_publisher': 'robot_impedance.nodes.head_pose_node',
}
START, END = '<!-- params:start -->', '<!-- params:end -->'


def table(module: str) -> str:
    import importlib
    specs = importlib.import_module(module).PARAMS
    rows = ['| parameter | default | range / choices | unit | description |', '|---|---|---|---|---|']
    for s in specs:
        if s.choices:
            rng = ', '.join(repr(c) for c in s.choices)
        elif s.lo is not None or s.hi is not None:
            rng = f'[{s.lo}, {s.hi}]' + (f' ×{s.length}' if s.length else '')
        else:
            rng = ''
        default = list(s.default) if isinstance(s.default, (list, tuple)) else s.default
        ro = ' (read-only)' if s.read_only else ''
        rows.append(f'| `{s.name}` | `{default}` | {rng} | {s.unit} | {s.description}{ro} |')
    return '\n'.join(rows)


def tables() -> str:
    return '\n'.join(f'### `{node}`\n\n{table(module)}\n' for node, module in NODES.items())


def readme_block(readme: str) -> str:
    """The generated part of the README (between the markers)."""
    return readme[readme.index(START) + len(START):readme.index(END)].strip()


if __name__ == '__main__':
    readme = Path(__file__).resolve().parent.parent / 'README.md'
    if sys.argv[1:] == ['--write']:
        text = readme.read_text()
        new = text[:text.index(START) + len(START)] + '\n' + tables() + '\n' + text[text.index(END):]
        readme.write_text(new)
    else:
        print(tables())
