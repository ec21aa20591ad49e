"""Benchmark: a full `mkm diagnose`, in-process, beside the plain fit of the same data.

Each run times `fit(problem)` (what `mkm fit` does: PSO at the paper's budget, then the polish)
and `run_diagnosis(problem)` (that fit, the linear polish, floor, anchor, every candidate of
the library, pairs, discovery when it runs), the same problem, in one process. The bundled
NHTSA test 10146 (10 kHz channels read from its EV5 files) is timed by default; `--acd FILE`
times another crash file, e.g. a 10 kHz case written by the blind suite (test/blind). Prints
every run's stage times, the medians and the diagnosis / fit ratio, and the targets (issue 10:
<= 5 s median for the bundled test, <= 10 s for a 10 kHz blind case). Measured on a shared
machine the figures are noisy: compare the ratio.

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
from mkm_ros.diagnosis import DEFAULT_SUBSTEPS, run_diagnosis  # noqa: E402
from mkm_ros.fitting.fit import fit  # noqa: E402
from mkm_ros.fitting.problem import build_problem  # noqa: E402

TARGET_BUNDLED_S = 5.0
TARGET_OTHER_S = 10.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--acd', help='crash data (default: the bundled NHTSA test 10146)')
    ap.add_argument('--substeps', type=int, default=DEFAULT_SUBSTEPS)
    args = ap.parse_args()
    problem = build_problem(load_settings(default_config_path()), load_acd(args.acd))
    target = TARGET_BUNDLED_S if args.acd is None else TARGET_OTHER_S
    warnings.simplefilter('ignore')  # parameters on their bounds are reported, not benchmarked
    rate = 1.0 / problem.acd.dt_s
    print(f'{problem.acd.source}: {rate:.0f} Hz data, PSO {problem.pso.particles} x '
          f'{problem.pso.iterations} per fit, {args.substeps} substeps')
    fits, walls = [], []
    run_diagnosis(problem, substeps=args.substeps)  # warm-up: compiled kernels, caches
    for run in range(args.runs):
        t0 = time.perf_counter()
        fit(problem)
        fits.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        result = run_diagnosis(problem, substeps=args.substeps)
        walls.append(time.perf_counter() - t0)
        stages = ', '.join(f'{k[:-2]} {v:.2f}' for k, v in result.timings.items()
                           if k != 'total_s')
        print(f'run {run + 1}: diagnosis {walls[-1]:6.2f} s ({stages}); plain fit '
              f'{fits[-1]:.2f} s')
    print(f'result: {result.status}, effects {result.identified_effects}, error '
          f'{result.reference.error:.2f} -> {result.final.error:.2f} m/s²')
    median, fit_median = statistics.median(walls), statistics.median(fits)
    print(f'median full diagnosis: {median:.2f} s; median plain fit: {fit_median:.2f} s; '
          f'ratio {median / fit_median:.1f}x; target {target:.0f} s: '
          f'{"met" if median <= target else "NOT met"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
