"""The code follows ament's Python style (flake8, 99 columns, single quotes)."""

import subprocess
import sys

from conftest import REPO


def test_flake8_clean():
    proc = subprocess.run(
        [sys.executable, '-m', 'flake8', 'mesh_mcl_ros', 'test', 'setup.py'],
        cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, f'flake8 found issues:\n{proc.stdout}{proc.stderr}'
