"""Which files the lint tests check (test_flake8.py, test_pep257.py).

Every Python file of the package, its tests, launch files and benchmarks, except PENDING: the
files still waiting for the cleanup pass. The lead empties PENDING after that pass, so the lint
tests then cover the whole tree, as ament_python packages' test_flake8/test_pep257 do.
"""
from fnmatch import fnmatch
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOTS = ('mkm_ros', 'test', 'launch', 'benchmarks', 'setup.py')
PENDING = (  # lead: empty this tuple when their owners have cleaned these files
    # diag2
    'mkm_ros/diagnosis/*', 'mkm_ros/reporting/diagnosis.py',
    'benchmarks/bench_diagnose.py', 'test/test_diagnosis.py', 'test/blind/*',
    'test/test_blind_*.py',
)


def files() -> list[str]:
    """Repository-relative paths of the Python files the lint tests check."""
    out = []
    for root in ROOTS:
        path = REPO / root
        found = [path] if path.is_file() else sorted(path.rglob('*.py'))
        for f in found:
            rel = f.relative_to(REPO).as_posix()
            if '__pycache__' not in rel and not any(fnmatch(rel, p) for p in PENDING):
                out.append(rel)
    return out
