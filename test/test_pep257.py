"""pydocstyle through ament_pep257 with ament's default convention (its list of ignored D codes)."""
from pathlib import Path

from ament_pep257.main import main
import pytest

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)

ROOT = Path(__file__).resolve().parents[1]
# The same files as test_flake8.py: not build/, install/, log/ or a venv in the work tree.
PATHS = ['dsmfnnc_ros', 'sim_plant_node', 'test', 'bench', 'scripts', 'launch', 'setup.py']


def _lint_paths():
    docs = sorted(str(p.relative_to(ROOT)) for p in ROOT.glob('docs/*.py'))
    return [p for p in PATHS if (ROOT / p).exists()] + docs


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257(monkeypatch):
    monkeypatch.chdir(ROOT)
    rc = main(argv=_lint_paths())
    assert rc == 0, 'Found code style errors / warnings'
