"""Docstring style as ament_pep257 checks it (pydocstyle, pep257 convention, ament's ignores)
on the files of lint_scope.files()."""
import subprocess
import sys

import pytest

import lint_scope

AMENT_IGNORES = 'D100,D101,D102,D103,D104,D105,D106,D107,D203,D212,D404'


@pytest.mark.linter
def test_pep257():
    pytest.importorskip('pydocstyle', reason='pydocstyle is not installed (requirements.txt)')
    proc = subprocess.run([sys.executable, '-m', 'pydocstyle', '--convention=pep257',
                           f'--add-ignore={AMENT_IGNORES}', *lint_scope.files()],
                          cwd=lint_scope.REPO, capture_output=True, text=True)
    assert proc.returncode == 0, 'pydocstyle found problems:\n' + proc.stdout + proc.stderr
