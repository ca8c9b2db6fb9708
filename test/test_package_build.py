"""The package builds with colcon like any ament_python package, so `ros2 run` finds it."""

import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

from conftest import REPO


def test_colcon_build_installs_executables(tmp_path):
    colcon = Path(sys.executable).with_name('colcon')
    if not colcon.exists():
        pytest.skip('colcon is not installed in this environment')
    ws = tmp_path / 'ws'
    src = ws / 'src' / 'mesh_mcl_ros'
    src.parent.mkdir(parents=True)
    ignore = shutil.ignore_patterns('.venv', '.git', '__pycache__', 'build', 'install', 'log',
                                    'results', 'runs', '*.egg-info')
    shutil.copytree(REPO, src, ignore=ignore)
    env = dict(os.environ)
    env['PATH'] = f'{colcon.parent}:{env.get("PATH", "")}'
    proc = subprocess.run(
        [str(colcon), 'build'],
        cwd=ws, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    install = ws / 'install' / 'mesh_mcl_ros'
    for exe in ('localizer', 'replay', 'mesh-mcl'):
        path = install / 'lib' / 'mesh_mcl_ros' / exe
        assert path.is_file(), f'{path} missing; found {list(install.rglob("*"))[:20]}'
        assert os.access(path, os.X_OK)
    marker = install / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'mesh_mcl_ros'
    assert marker.is_file()
    assert (install / 'share' / 'mesh_mcl_ros' / 'package.xml').is_file()
