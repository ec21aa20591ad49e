"""Fit every crash-data file of a campaign on Dask and write one summary table.

--acd takes globs ('runs/*.csv'), folders and files (ACD CSV or NHTSA .EV5), repeatable. Each
fit runs on a worker of a LocalCluster sized to the machine (or of --scheduler's cluster); a
file that cannot be fitted is reported in its row and the others complete (exit status 1).
Writes OUT.csv and OUT.md: file, seed, status, error (the objective, m/s²: the RMSE of the body
acceleration, with the summed load cells too where a file has them),
deformation RMSE (m), ISO/TS 18571 rating, peak % errors, parameters (SI), on-bound names.
"""
from __future__ import annotations

from pathlib import Path

from mkm_ros.cli.common import add_config_arguments, overrides_from_args, progress_bar
from mkm_ros.config import default_config_path
from mkm_ros.data.load import input_files
from mkm_ros.errors import InputError
from mkm_ros.fitting.engine import Engine
from mkm_ros.fitting.study import expand_acd, plan_campaign, run_fit_task
from mkm_ros.reporting.output import Outputs
from mkm_ros.reporting.progress import info
from mkm_ros.reporting.study import campaign_table, csv_text, markdown

MAX_SEEDS = 10_000  # seeds a run asks for: each is a whole fit (a typo of 1e11 is no campaign)


def add_engine_arguments(p) -> None:
    p.add_argument('--scheduler', metavar='ADDR', help='existing Dask scheduler '
                   '(tcp://host:port); '
                   'default: a LocalCluster with one single-threaded worker per core')
    p.add_argument('--workers', type=int, metavar='N', help='LocalCluster workers (default: '
                   'os.cpu_count())')
    p.add_argument('--quiet', action='store_true', help='no progress bar')


def add_arguments(p) -> None:
    p.add_argument('--acd', action='append', required=True, metavar='GLOB',
                   help="crash data: glob, folder or file (.csv, .EV5); repeatable")
    add_config_arguments(p, acd=False, pso=True)
    p.add_argument('--seeds', type=int, default=1, metavar='N', help='fit each file with N seeds '
                   '(--seed, default 1, onwards); 1 = the config\'s or --seed\'s seed')
    p.add_argument('--out', default='campaign', metavar='STEM', help='writes STEM.csv and '
                   'STEM.md (default: ./campaign)')
    add_engine_arguments(p)


def run_on_engine(args, label: str, tasks: list, what: str = '') -> list:
    """Run run_fit_task over tasks on the verb's Dask engine, with a progress bar.

    The first line says `<n> fits <what> on <workers> Dask worker(s)`.
    """
    with Engine(args.scheduler, args.workers) as engine:
        info(f'{len(tasks)} fits {what}on {engine.n_workers} Dask worker(s)')
        bar = progress_bar(label, len(tasks), args.quiet)
        outcomes = engine.map(run_fit_task, tasks, label=label, report=info,
                              progress=lambda done, total, failed: bar.update(
                                  done, f'{failed} failed' if failed else ''))
        bar.close()
    return outcomes


def run(args) -> int:
    if not 1 <= args.seeds <= MAX_SEEDS:
        raise InputError(f'--seeds: must be 1 to {MAX_SEEDS} (got {args.seeds})')
    overrides = overrides_from_args(args)
    seeds = [None]
    if args.seeds > 1:
        first = overrides.pop('pso.seed', 1)
        seeds = list(range(first, first + args.seeds))
    files = expand_acd(args.acd)
    config = args.config or str(default_config_path())
    out = Outputs([('--config', config)]
                  + [('--acd', f) for name in files for f in input_files(name)])
    stem = Path(args.out)
    csv_path = out.claim(stem.with_name(stem.name + '.csv'), '--out')
    md_path = out.claim(stem.with_name(stem.name + '.md'), '--out')
    tasks, keys = plan_campaign(config, files, seeds, overrides)
    outcomes = run_on_engine(args, 'campaign', tasks, f'of {len(files)} file(s) ')
    table = campaign_table(keys, outcomes)
    md = markdown(*table)
    out.add_text(csv_path, csv_text(*table))
    out.add_text(md_path, md)
    out.commit()
    print(md, end='')
    failed = sum(not o.ok for o in outcomes)
    info(f'wrote {csv_path} and {md_path}' + (f'; {failed} of {len(tasks)} fits failed'
                                              if failed else ''))
    return 1 if failed else 0
