"""flake8 with ament_flake8's line length (99) on the files of lint_scope.files()."""
import subprocess
import sys

import pytest

import lint_scope


@pytest.mark.linter
def test_flake8():
    pytest.importorskip('flake8', reason='flake8 is not installed (requirements.txt pins it)')
    proc = subprocess.run([sys.executable, '-m', 'flake8', '--max-line-length=99',
                           '--extend-ignore=W503', *lint_scope.files()],
                          cwd=lint_scope.REPO, capture_output=True, text=True)
    assert proc.returncode == 0, 'flake8 found problems:\n' + proc.stdout + proc.stderr
