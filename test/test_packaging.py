"""
Install paths: colcon build and pip install.

Install paths: (a) colcon build into a temporary workspace and check the installed layout, and run
an installed executable; (b) pip install into a fresh venv (slow: only with DSMFNNC_TEST_PIP=1; .ci/run
itself is a pip install into a fresh venv).
"""
from __future__ import annotations

import os
from pathlib import Path
import shutil
import subprocess
import sys

from conftest import node_env, REPO
import pytest

pytestmark = pytest.mark.offline   # judges nothing by the wall clock (conftest.py)

EXECUTABLES = ('controller', 'sim_plant', 'can_bridge', 'rig_emulator', 'dsmfnnc-experiment')
CONFIGS = ('controller.yaml', 'sim_plant.yaml')


def _copy_sources(dst: Path) -> None:
    """Copy the tracked files (what a clone has), not build leftovers of the working tree."""
    try:
        files = subprocess.run(['git', 'ls-files'], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        files = []
    if not files:
        shutil.copytree(REPO, dst, ignore=shutil.ignore_patterns('.git', '.venv', 'build', 'install', 'log',
                                                                 '*.egg-info', '__pycache__'))
        return
    for f in files:
        src = REPO / f
        if src.is_file():
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)


def _colcon() -> list[str] | None:
    exe = shutil.which('colcon', path=str(Path(sys.executable).parent)) or shutil.which('colcon')
    return [exe] if exe else None


@pytest.mark.timeout(300)
def test_colcon_build_installs_ros_layout(tmp_path):
    colcon = _colcon()
    if colcon is None:
        pytest.skip('colcon not installed (pip install colcon-common-extensions)')
    src = tmp_path / 'src' / 'dsmfnnc_ros'
    _copy_sources(src)
    env = dict(os.environ, PATH=f'{Path(sys.executable).parent}{os.pathsep}{os.environ.get("PATH", "")}')
    r = subprocess.run(colcon + ['build', '--base-paths', 'src', '--build-base', 'build', '--install-base', 'install',
                                 '--event-handlers', 'console_direct-'],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=280)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    pkg = tmp_path / 'install' / 'dsmfnnc_ros'
    for exe in EXECUTABLES:
        p = pkg / 'lib' / 'dsmfnnc_ros' / exe
        assert p.is_file() and os.access(p, os.X_OK), p
    assert (pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'dsmfnnc_ros').is_file()
    assert (pkg / 'share' / 'dsmfnnc_ros' / 'package.xml').is_file()
    for c in CONFIGS:
        assert (pkg / 'share' / 'dsmfnnc_ros' / 'config' / c).is_file(), c
    assert (pkg / 'share' / 'dsmfnnc_ros' / 'config' / 'foxglove' / 'dsmfnnc.json').is_file()  # the live layout
    for f in ('sim.launch.py', 'hil.launch.py'):     # setup.py data_files -> share/<pkg>/launch (ros2 launch)
        assert (pkg / 'share' / 'dsmfnnc_ros' / 'launch' / f).is_file(), f
    assert (tmp_path / 'install' / 'setup.bash').is_file()
    # the installed controller runs from the install tree and refuses a bad params file with a reason
    site = next(pkg.glob('lib/python3*/site-packages'))
    assert (site / 'dsmfnnc_ros' / 'data' / 'fastdds_udp_user_traffic.xml').is_file()   # dsmfnnc_ros.dds
    bad = tmp_path / 'bad.yaml'
    bad.write_text('dsmfnnc_controller:\n  ros__parameters:\n    force_limit_n: -3.0\n')
    env = node_env()
    env['PYTHONPATH'] = os.pathsep.join([str(site), env.get('PYTHONPATH', '')])
    r = subprocess.run([str(pkg / 'lib' / 'dsmfnnc_ros' / 'controller'), '--ros-args', '--params-file', str(bad)],
                       env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert 'force_limit_n' in r.stdout + r.stderr


@pytest.mark.timeout(900)
@pytest.mark.skipif(os.environ.get('DSMFNNC_TEST_PIP') != '1',
                    reason='slow; .ci/run already pip-installs into a fresh venv; DSMFNNC_TEST_PIP=1 runs it here')
def test_pip_install_fresh_venv_puts_scripts_on_path(tmp_path):
    venv = tmp_path / 'venv'
    subprocess.run([sys.executable, '-m', 'venv', str(venv)], check=True)
    pip = venv / 'bin' / 'pip'
    r = subprocess.run([str(pip), 'install', '-q', f'{REPO}[ros]'], capture_output=True, text=True, timeout=850)
    assert r.returncode == 0, r.stderr[-3000:]
    for exe in EXECUTABLES:
        assert (venv / 'bin' / exe).is_file(), exe
    bad = tmp_path / 'bad.yaml'
    bad.write_text('dsmfnnc_controller:\n  ros__parameters:\n    c1: 0.0\n')
    env = node_env()
    env.pop('PYTHONPATH', None)
    r = subprocess.run([str(venv / 'bin' / 'controller'), '--ros-args', '--params-file', str(bad)], env=env,
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and 'c1' in r.stdout + r.stderr, r.stdout + r.stderr
    r = subprocess.run([str(venv / 'bin' / 'python'), '-c', 'from dsmfnnc_ros.dds import UDP_PROFILE_PATH as p; '
                        'assert p.is_file() and "site-packages" in str(p), p'], env=env, capture_output=True,
                       text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr      # the packaged Fast DDS profile (dsmfnnc_ros.dds)


def test_console_scripts_in_this_environment_are_ours():
    """
    Check every console script in a pip-installed venv runs our code.

    In a pip-installed venv (what .ci/run makes) every console script of the package is on PATH and
    runs our code.  ``can_bridge`` is also the name of a python-can (>= 4.5) script: pip installs
    python-can first, so ours must be the one left in bin/.
    """
    from importlib import metadata
    try:
        dist = metadata.distribution('dsmfnnc_ros')
    except metadata.PackageNotFoundError:
        pytest.skip('dsmfnnc_ros is not pip-installed into this interpreter')
    scripts = [ep for ep in dist.entry_points if ep.group == 'console_scripts']
    assert {ep.name for ep in scripts} >= set(EXECUTABLES) | {'dsmfnnc-can-bridge'}
    bindir = Path(sys.executable).parent
    if not (bindir / 'controller').exists():
        pytest.skip(f'console scripts not in {bindir} (editable or system install)')
    for ep in scripts:
        text = (bindir / ep.name).read_text()
        assert ep.value.split(':')[0] in text, f'{bindir / ep.name} does not run {ep.value}'
