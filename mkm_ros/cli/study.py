"""Repeat the paper's PSO parameter study (appendices A-C) over seeds, on Dask.

Three sweeps as in the paper: Ni in 40,60,80,100 (Np 40, iw 0.9); Np in 20,30,40,50 (Ni 80,
iw 0.9); iw in 0.9,1.0,1.1,1.2 (Ni 80, Np 40), each setting with --seeds seeds; a setting shared
by sweeps is fitted once. Without --config both scenarios run: the paper's force set-up with the
Myvi (config/paper_myvi.yaml) and the barrier fit (config/barrier_nhtsa.yaml), against the same
crash data. Writes OUT/<config name>/: study.md (appendix-style tables with the paper's
single-run errors beside ours, Welch t-tests, Table 3 style peaks, conclusion), sweep_*.csv,
comparisons.csv, peaks.csv, runs.csv and response and convergence PNGs; prints study.md.
error = RMSE of body acceleration, m/s² (the paper's procedure; the fit's objective where --set
weights more signals). Exit status 1 if any fit failed (the rest complete).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from mkm_ros.cli.campaign import MAX_SEEDS, add_engine_arguments, run_on_engine
from mkm_ros.cli.common import overrides_from_args
from mkm_ros.config import default_config_path
from mkm_ros.data.load import input_files
from mkm_ros.errors import InputError
from mkm_ros.fitting.study import (PAPER_BASE, PAPER_SWEEPS, FitTask, Setting, Sweep, collect,
                                   plan_study)
from mkm_ros.reporting.output import Outputs
from mkm_ros.reporting.study import report, study_files, write_study
from mkm_ros.reporting.progress import info

SCENARIO_CONFIGS = ('paper_myvi.yaml', 'barrier_nhtsa.yaml')


def _numbers(kind):
    def parse(text):
        try:
            values = tuple(kind(v) for v in text.split(',') if v.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {kind.__name__} values "
                                             f"(got '{text}')") from None
        if not values:
            raise argparse.ArgumentTypeError('expected at least one value')
        return values
    return parse


def add_arguments(p) -> None:
    p.add_argument('--acd', metavar='FILE', help='crash data, ACD CSV or NHTSA .EV5 (default: '
                   'the config\'s, else the bundled NHTSA test 10146)')
    p.add_argument('--config', metavar='CFG', help='run one scenario with this config')
    p.add_argument('--both', action='store_true', help='run both scenarios (the default without '
                   '--config): ' + ', '.join(SCENARIO_CONFIGS))
    p.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                   help='override a config parameter, SI units (not the PSO Ni, Np, iw, seed)')
    p.add_argument('--seeds', type=int, default=10, metavar='N', help='seeds per setting (10)')
    p.add_argument('--first-seed', type=int, default=1, metavar='S', help='seeds S..S+N-1 (1)')
    p.add_argument('--out', default='study', metavar='DIR', help='output folder (./study)')
    sw = {s.name: s for s in PAPER_SWEEPS}
    p.add_argument('--ni', type=_numbers(int), default=sw['Ni'].values, metavar='LIST',
                   help='iterations of the Ni sweep (40,60,80,100)')
    p.add_argument('--np', type=_numbers(int), default=sw['Np'].values, metavar='LIST',
                   help='particles of the Np sweep (20,30,40,50)')
    p.add_argument('--iw', type=_numbers(float), default=sw['iw'].values, metavar='LIST',
                   help='inertia weights of the iw sweep (0.9,1.0,1.1,1.2)')
    p.add_argument('--base', type=_numbers(float), metavar='NI,NP,IW',
                   help='the fixed values of the other two sweeps (80,40,0.9)')
    add_engine_arguments(p)


def run(args) -> int:
    if args.config and args.both:
        raise InputError('--both: runs the two bundled scenarios; drop --config (or --both)')
    if not 1 <= args.seeds <= MAX_SEEDS:
        raise InputError(f'--seeds: must be 1 to {MAX_SEEDS} (got {args.seeds})')
    base = PAPER_BASE
    if args.base is not None:
        ni, n_p, iw = args.base if len(args.base) == 3 else (0.5, 0.5, 0)
        if ni != int(ni) or n_p != int(n_p):
            raise InputError('--base: expected NI,NP,IW with integer NI and NP (got '
                             f"{','.join(f'{v:g}' for v in args.base)})")
        base = Setting(int(ni), int(n_p), iw)
    sweeps = (Sweep('Ni', 'iterations', args.ni), Sweep('Np', 'particles', args.np),
              Sweep('iw', 'inertia', args.iw))
    configs = ([args.config] if args.config
               else [str(default_config_path(name)) for name in SCENARIO_CONFIGS])
    folder = Path(args.out)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    overrides = overrides_from_args(args)
    plans = [plan_study(cfg, args.acd, seeds, sweeps, base, overrides) for cfg in configs]
    if len({p.scenario for p in plans}) != len(plans):
        raise InputError('--config: two scenarios with one name')
    out = _outputs(plans, folder)
    tasks = [t for plan in plans for t in plan.tasks]
    outcomes = run_on_engine(args, 'study', tasks, f'({len(plans)} scenario(s) x '
                             f'{len(plans[0].settings)} settings x {args.seeds} seeds) ')
    failed, start, counts = 0, 0, []
    for plan in plans:
        result = collect(plan, outcomes[start:start + len(plan.tasks)])
        start += len(plan.tasks)
        failed += len(result.failures())
        counts.append(len(write_study(result, folder / plan.scenario, out)))
        print(report(result))
    out.commit()
    for plan, n in zip(plans, counts):
        info(f'wrote {n} files to {folder / plan.scenario}')
    return 1 if failed else 0


def _outputs(plans, folder: Path) -> Outputs:
    """Claim the study's output files against every config and crash-data file."""
    out = Outputs()
    for plan in plans:
        acd = plan.acd or FitTask(plan.config, None, plan.overrides).settings()['acd'] or None
        out.protect([('--config', plan.config)] + [('--acd', f) for f in input_files(acd)])
    for plan in plans:
        for name in study_files(plan.sweeps):
            out.claim(folder / plan.scenario / name, '--out', create_folders=True)
    return out
