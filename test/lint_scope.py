"""Which files the lint tests check (test_flake8.py, test_pep257.py).

Every Python file of the package, its tests, launch files and benchmarks, except PENDING: the
files still waiting for the cleanup pass. The lead empties PENDING after that pass, so the lint
tests then cover the whole tree, as ament_python packages' test_flake8/test_pep257 do.
"""
from fnmatch import fnmatch
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOTS = ('mkm_ros', 'test', 'launch', 'benchmarks', 'setup.py')
PENDING = (  # lead: empty this tuple after the cleanup pass
    'mkm_ros/__init__.py', 'mkm_ros/__main__.py', 'mkm_ros/cli/*', 'mkm_ros/config.py',
    'mkm_ros/data/*', 'mkm_ros/diagnosis/*', 'mkm_ros/errors.py', 'mkm_ros/fitting/*',
    'mkm_ros/logging/*', 'mkm_ros/metrics/*', 'mkm_ros/model/*', 'mkm_ros/plots.py',
    'mkm_ros/reporting/*', 'mkm_ros/signals/*', 'mkm_ros/units.py', 'mkm_ros/nodes/__init__.py',
    'mkm_ros/nodes/logger.py', 'mkm_ros/nodes/replay.py',
    'benchmarks/bench_pso.py', 'benchmarks/bench_study.py', 'benchmarks/bench_diagnose.py',
    'benchmarks/bench_logger*.py', 'benchmarks/bench_kernel*.py', 'benchmarks/bench_fit*.py',
    'test/conftest.py', 'test/synthetic.py', 'test/blind/*', 'test/test_blind_*.py',
    'test/test_cli.py', 'test/test_compare.py', 'test/test_data.py', 'test/test_diagnosis.py',
    'test/test_fit.py', 'test/test_fuzz.py', 'test/test_layers.py', 'test/test_logger_replay.py',
    'test/test_mcap_io.py', 'test/test_metrics.py', 'test/test_model.py', 'test/test_pso.py',
    'test/test_signals.py', 'test/test_study.py', 'test/test_polish*.py',
    'test/test_identify*.py', 'test/test_anchor*.py', 'test/test_kernel*.py',
    'test/test_recorder*.py', 'test/test_reader*.py', 'test/test_output*.py',
    'test/test_reporting*.py', 'test/test_extended*.py', 'test/test_effects*.py',
    'test/test_logger*.py', 'test/loggerutil.py', 'test/kelvin_truth.py', 'test/test_stepping*.py',
    'benchmarks/bench_*logger*.py', 'benchmarks/identifiability.py', 'benchmarks/sigkill*.py',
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
