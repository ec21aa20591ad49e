"""Score logged simulator runs (an MCAP written by the logger) against crash data.

Reads every run of kind final, baseline or extended (or the runs named by --run) from RUN.mcap,
resamples each onto its own 1 kHz grid, and prints and plots the same metrics as `mkm fit`:
error (the fit's objective, m/s²: the body acceleration and, where the config weights them and
the crash data have them, the summed load cells against sum m_i·a_i of the recorded masses; an
engine acceleration weighted in the config is not scored here, and recordings from before the
run events gave masses are scored on the body acceleration alone), deformation RMSE, ISO/TS
18571 per signal, crash-pulse metrics.
Before/after runs of a diagnosis appear side by side. Runs of two benches (bench_id in their
run events) are never scored together: a file holding several needs --bench.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from mkm_ros.cli.common import acd_from_args, outputs_from_args, plot_stem, settings_from_args
from mkm_ros.diagnosis.effects import get as get_effect
from mkm_ros.errors import InputError
from mkm_ros.fitting.evaluate import recorded_metrics
from mkm_ros.fitting.fit import response_metrics
from mkm_ros.fitting.problem import Target
from mkm_ros.logging.runs import RecordedRun, read_runs
from mkm_ros.model.simulate import crush_m
from mkm_ros.reporting.plots import response_plot_paths, response_plots
from mkm_ros.reporting.progress import info
from mkm_ros.reporting.summary import metrics_lines

SCORED_KINDS = ('final', 'baseline', 'extended')


class EarlyContactWarning(UserWarning):
    """A run whose contact came before t = 0: its record misses what it did before t = 0."""


def add_arguments(p) -> None:
    p.add_argument('mcap', metavar='RUN.mcap', help='recording written by the logger node')
    p.add_argument('--acd', metavar='FILE', help='crash data (default: the config, else the '
                   'bundled NHTSA test)')
    p.add_argument('--config', metavar='CFG', help='config for the ACD window (default: barrier)')
    p.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                   help='override a config parameter')
    p.add_argument('--run', action='append', default=[], metavar='RUN_ID', dest='run_ids',
                   help='score only these run ids (default: every final/baseline/extended run)')
    p.add_argument('--bench', metavar='BENCH_ID', help='score the runs of this bench (needed '
                   'when the file holds runs of several)')
    p.add_argument('--json', metavar='OUT', help='write the metrics as JSON')
    p.add_argument('--plots', metavar='DIR', help='folder for PNG plots (default: beside --json)')


def select_runs(path: str, run_ids: list[str], bench: str | None) -> list[RecordedRun]:
    """Return the runs to score: those named (else every scored kind) of one bench."""
    runs = [r for r in read_runs(path, bench_id=bench)
            if (r.run_id in run_ids if run_ids else r.kind in SCORED_KINDS)]
    benches = sorted({r.bench_id for r in runs})
    if bench is None and len(benches) > 1:
        raise InputError(f'{path}: runs of {len(benches)} benches ({", ".join(benches)}); '
                         f'choose one with --bench')
    where = f' of bench {bench}' if bench is not None else ''
    if run_ids and {r.run_id for r in runs} != set(run_ids):
        missing = sorted(set(run_ids) - {r.run_id for r in runs})
        raise InputError(f'{path}: no run {missing[0]}{where} in the file')
    runs = [r for r in runs if len(r.t_s) >= 10]
    if not runs:
        raise InputError(f'{path}: no recorded {"/".join(SCORED_KINDS)} run{where} with mass '
                         f'states')
    return runs


def early_contact_s(r: RecordedRun) -> float | None:
    """Return a run's time offset (s) when its contact came before t = 0, else None.

    The record starts at t = 0: the motion before it, which the diagnosis smears into t >= 0
    and zeroes the model on (``fitting.objective``), is not in it.
    """
    names = list(r.start.get('effects') or [])
    if 'time_offset' not in names:
        return None
    values = list(r.start.get('effect_params') or [])
    at = sum(len(get_effect(n).params) for n in names[:names.index('time_offset')])
    offset = float(values[at]) if at < len(values) else 0.0
    return offset if offset < 0.0 else None


def score_run(r: RecordedRun, acd, settings) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """Score one run on its own uniform grid (the start event's dt_s).

    Returns (metrics, t [s], body acceleration [m/s²], deformation [m]).
    """
    dt = float(r.start.get('dt_s') or np.median(np.diff(r.t_s)))
    t = np.arange(0.0, r.t_s[-1] + dt / 2, dt)
    kind = r.start.get('scenario_kind', 'barrier')
    every = np.column_stack([np.interp(t, r.t_s, col) for col in r.a.T])
    accel = every[:, 0]
    deform = np.interp(t, r.t_s, crush_m(r.x, kind))
    target = Target.from_acd(acd, t, settings['objective.window_end_s'])
    if r.start.get('effort_unit') is None:  # recorded before the masses were: body only
        return response_metrics(target, acd.impact_speed_mps, dt, accel, deform), t, accel, \
            deform
    weights = {n: settings[f'objective.weights.{n}'] for n in ('body_accel', 'barrier_force')}
    weights['deformation'] = settings['objective.deformation_weight']
    metrics = recorded_metrics(target, kind, acd.impact_speed_mps, dt, every, deform,
                               r.start['masses_kg'], weights)
    return metrics, t, accel, deform


def run(args) -> int:
    settings = settings_from_args(args)
    out = outputs_from_args(args, settings, [('RUN.mcap', args.mcap)])
    json_path = out.claim(args.json, '--json') if args.json else None
    stem = plot_stem(out, args, json_path, 'compare')
    for path in response_plot_paths(stem) if stem is not None else ():
        out.claim(path, '--plots', create_folders=True)
    acd = acd_from_args(args, settings)
    runs = select_runs(args.mcap, args.run_ids, args.bench)
    results, curves = [], []
    for r in runs:
        metrics, t, accel, deform = score_run(r, acd, settings)
        label = r.kind if [q.kind for q in runs].count(r.kind) == 1 else f'{r.kind} {r.run_id}'
        complete = bool(r.end and r.end.get('complete', True))
        print(f'== run {r.run_id} ({r.kind}, {len(r.t_s)} samples'
              f'{"" if complete else ", incomplete"}'
              f'{f", bench {r.bench_id}" if r.bench_id else ""})')
        print('\n'.join(metrics_lines(metrics)))
        early = early_contact_s(r)
        if early is not None:
            warnings.warn(f'run {r.run_id}: its contact is {-1e3 * early:.2f} ms before t = 0 '
                          '(time_offset); the record holds nothing before t = 0, so it is '
                          'scored without the pulse it had there and without the zero on it: '
                          "its error is not the diagnosis' figure", EarlyContactWarning,
                          stacklevel=1)
        results.append({'run_id': r.run_id, 'kind': r.kind, 'bench_id': r.bench_id,
                        'parameters': r.parameters, 'samples': int(len(r.t_s)),
                        'complete': complete, 'metrics': metrics})
        curves.append((label, t, accel, deform))
    if stem is not None:
        response_plots(stem, acd.t_s, acd.accel_mps2, acd.deformation_m, curves,
                       title=f'{Path(args.mcap).name} against {Path(acd.source).name}', out=out)
    if json_path is not None:
        out.add_json(json_path, {'mcap': str(args.mcap), 'acd': acd.source, 'runs': results})
    for f in out.commit():
        info(f'wrote {f}')
    return 0
