"""Benchmark: the paper's full three-sweep PSO study on Dask, with 1 worker and with more.

The three sweeps hold 12 cells but 10 distinct settings (Ni=80 Np=40 iw=0.9 is in all three), so
--seeds 10 is 100 fits. The same tasks run on a LocalCluster of each size in --workers; prints
the cluster start-up, the wall time of the fits, fits per second, the speed-up over the first
size, and checks that every size gives the same errors.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_study.py [--seeds 10] [--workers 1,2]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mkm_ros.config import default_config_path  # noqa: E402
from mkm_ros.fitting.engine import Engine  # noqa: E402
from mkm_ros.fitting.study import plan_study, run_fit_task  # noqa: E402


def run_once(plan, n_workers: int) -> dict:
    start = time.perf_counter()
    with Engine(n_workers=n_workers) as engine:
        ready = time.perf_counter()
        outcomes = engine.map(run_fit_task, plan.tasks, label=f'{n_workers} worker(s)')
        done = time.perf_counter()
    failed = sum(not o.ok for o in outcomes)
    fits = len(outcomes) - failed
    return {'workers': n_workers, 'startup_s': ready - start, 'fits_s': done - ready,
            'fits': fits, 'failed': failed, 'fits_per_s': fits / (done - ready),
            'pso_s_sum': sum(o.result['wall_time_s'] for o in outcomes if o.ok),
            'errors': [o.result['error'] if o.ok else None for o in outcomes]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--config', default=str(default_config_path('barrier_nhtsa.yaml')))
    p.add_argument('--seeds', type=int, default=10)
    p.add_argument('--workers', default=f'1,{os.cpu_count() or 1}',
                   help='comma-separated cluster sizes (default 1,os.cpu_count())')
    p.add_argument('--json', help='write the figures as JSON')
    args = p.parse_args()
    plan = plan_study(args.config, None, range(1, args.seeds + 1))
    cells = sum(len(s.values) for s in plan.sweeps)
    print(f'{plan.scenario}: {cells} cells, {len(plan.settings)} distinct settings x '
          f'{args.seeds} seeds = {len(plan.tasks)} fits; os.cpu_count() = {os.cpu_count()}')
    runs = [run_once(plan, int(n)) for n in args.workers.split(',')]
    print(f"{'workers':>8}{'start-up s':>12}{'fits wall s':>13}{'fits/s':>9}{'speed-up':>10}"
          f"{'sum PSO s':>11}{'failed':>8}")
    for r in runs:
        r['speedup'] = runs[0]['fits_s'] / r['fits_s']
        print(f"{r['workers']:>8}{r['startup_s']:>12.2f}{r['fits_s']:>13.2f}"
              f"{r['fits_per_s']:>9.2f}{r['speedup']:>10.2f}{r['pso_s_sum']:>11.2f}"
              f"{r['failed']:>8}")
    same = all(r['errors'] == runs[0]['errors'] for r in runs)
    print('identical errors for every cluster size:', same)
    if args.json:
        figures = [{k: v for k, v in r.items() if k != 'errors'} for r in runs]
        Path(args.json).write_text(json.dumps({'scenario': plan.scenario, 'seeds': args.seeds,
                                               'fits': len(plan.tasks), 'identical': same,
                                               'runs': figures}, indent=2))
    return 0 if same else 1


if __name__ == '__main__':
    sys.exit(main())
