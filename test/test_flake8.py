"""flake8 with ament_flake8's checks and plugins; settings in setup.cfg [flake8] (max line length 120)."""
from pathlib import Path

from ament_flake8.main import main_with_errors
import pytest

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)

ROOT = Path(__file__).resolve().parents[1]
# The package's own Python: not build/, install/, log/ or a venv in the work tree.
PATHS = ['dsmfnnc_ros', 'sim_plant_node', 'test', 'bench', 'scripts', 'launch', 'setup.py']


def _lint_paths():
    docs = sorted(str(p.relative_to(ROOT)) for p in ROOT.glob('docs/*.py'))
    return [p for p in PATHS if (ROOT / p).exists()] + docs


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8(monkeypatch):
    monkeypatch.chdir(ROOT)
    rc, errors = main_with_errors(argv=['--config', str(ROOT / 'setup.cfg')] + _lint_paths())
    assert rc == 0, \
        'Found %d code style errors / warnings:\n' % len(errors) + \
        '\n'.join(errors)
