"""Benchmark: a full `mkm diagnose` of one crash test, at the paper's PSO budget.

Baseline fit plus every candidate of the library (PSO 40 particles x 80 iterations each, with
the Levenberg-Marquardt polish and, when they run, the pairs), in-process, on the bundled NHTSA
test 10146 unless --acd is given. Prints every run's stage times, the median wall time of the
runs with the in-process baseline fit time (`mkm fit`'s work) beside it, and the budget check.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_diagnose.py [--runs 3] [--acd FILE]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mkm_ros.config import default_config_path, load_settings  # noqa: E402
from mkm_ros.data.load import load_acd  # noqa: E402
from mkm_ros.diagnosis.pipeline import DEFAULT_SUBSTEPS, run_diagnosis  # noqa: E402
from mkm_ros.fitting.fit import fit  # noqa: E402
from mkm_ros.fitting.problem import build_problem  # noqa: E402

BUDGET_S = 30.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--acd', help='crash data (default: the bundled NHTSA test 10146)')
    ap.add_argument('--particles', type=int, default=40)
    ap.add_argument('--iterations', type=int, default=80)
    ap.add_argument('--substeps', type=int, default=DEFAULT_SUBSTEPS)
    args = ap.parse_args()
    settings = load_settings(default_config_path(), {'pso.particles': args.particles,
                                                     'pso.iterations': args.iterations})
    problem = build_problem(settings, load_acd(args.acd))
    warnings.simplefilter('ignore')  # parameters on their bounds are reported, not benchmarked
    fits, walls = [], []
    print(f'{problem.acd.source}: PSO {args.particles} x {args.iterations} per fit, '
          f'{args.substeps} substeps')
    for run in range(args.runs):
        t0 = time.perf_counter()
        fit(problem)
        fits.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        result = run_diagnosis(problem, substeps=args.substeps)
        walls.append(time.perf_counter() - t0)
        t = result.timings
        print(f'run {run + 1}: {walls[-1]:6.2f} s  (baseline {t["baseline_s"]:.2f}, linear refits '
              f'{t["linear_refit_s"]:.2f}, evidence {t["evidence_s"]:.2f}, candidates '
              f'{t["candidates_s"]:.2f}, pairs {t["pairs_s"]:.2f})  baseline fit alone '
              f'{fits[-1]:.2f} s')
    final = result.extended or result.reference
    print(f'result: {result.status}, effects {result.identified_effects}, error '
          f'{result.baseline.error:.2f} -> {final.error:.2f} m/s²')
    median = statistics.median(walls)
    print(f'median full diagnosis: {median:.2f} s (budget {BUDGET_S:.0f} s: '
          f'{"ok" if median <= BUDGET_S else "OVER"}); median baseline fit in-process: '
          f'{statistics.median(fits):.2f} s')
    return 0 if median <= BUDGET_S else 1


if __name__ == '__main__':
    sys.exit(main())
