"""Which files the lint tests check (test_flake8.py, test_pep257.py).

Every Python file of the package, its tests, launch files and benchmarks, as ament_python
packages' test_flake8/test_pep257 check theirs.
"""
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOTS = ('mkm_ros', 'test', 'launch', 'benchmarks', 'setup.py')


def files() -> list[str]:
    """Repository-relative paths of the Python files the lint tests check."""
    out = []
    for root in ROOTS:
        path = REPO / root
        found = [path] if path.is_file() else sorted(path.rglob('*.py'))
        out += [rel for f in found
                if '__pycache__' not in (rel := f.relative_to(REPO).as_posix())]
    return out
