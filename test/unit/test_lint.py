"""The lint tests a ROS 2 Python package ships (ament_python's package template:
flake8 and pep257 through ament_lint), configured for this code base.

- flake8: tools/flake8.ini (ament's configuration, lines up to 120 columns, and the
  two choices written there);
- pep257: ament's convention, and this code base's docstring habits: a docstring
  opens with a phrase that may run over several lines and need not end with a
  period or be in the imperative (D205, D209, D213, D400, D401, D415), may open
  with a symbol or a code name (D403), and uses Google-style sections without
  underlines (D406, D407, D413).

ament_copyright is not on the package registries this project installs from, so
there is no copyright test; the licence is declared in package.xml and setup.py,
and :func:`test_the_licence_is_declared_alike` checks that they agree."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PATHS = ['robot_impedance', 'test', 'tools', 'launch', 'setup.py']
PEP257_IGNORE = ['D205', 'D209', 'D213', 'D400', 'D401', 'D415', 'D403', 'D406', 'D407', 'D413']


@pytest.fixture
def at_root():
    here = os.getcwd()
    os.chdir(ROOT)
    try:
        yield
    finally:
        os.chdir(here)


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8(at_root):
    from ament_flake8.main import main_with_errors
    rc, errors = main_with_errors(argv=['--config', 'tools/flake8.ini', *PATHS])
    assert rc == 0, f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors)


@pytest.mark.pep257
@pytest.mark.linter
def test_pep257(at_root):
    from ament_pep257.main import main
    rc = main(argv=['--add-ignore', *PEP257_IGNORE, '--', *PATHS])
    assert rc == 0, 'Found code style errors / warnings (printed above)'


def test_the_licence_is_declared_alike():
    import re
    xml = re.findall(r'<license>([^<]+)</license>', (ROOT / 'package.xml').read_text())
    setup = re.findall(r"license='([^']+)'", (ROOT / 'setup.py').read_text())
    assert xml and xml == setup, (xml, setup)
