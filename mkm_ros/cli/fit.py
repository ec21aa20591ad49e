"""Fit the chain's k and c to crash data with PSO (the paper's procedure).

error = RMSE of the vehicle-body acceleration, model vs ACD, in m/s², over the ACD window
(plus objective.deformation_weight x a scaled deformation RMSE when that weight is set).
Writes --json (error, parameters, pso, history, metrics, wall_time_s) and PNG plots of
acceleration, deformation and convergence beside it (or in --plots DIR).
"""
from __future__ import annotations

from pathlib import Path

from mkm_ros.cli.common import (add_config_arguments, outputs_from_args, plot_stem,
                                problem_from_args, progress_bar, settings_from_args)
from mkm_ros.fitting.fit import fit
from mkm_ros.reporting.output import Outputs
from mkm_ros.reporting.plots import convergence_figure, response_figures
from mkm_ros.reporting.progress import info
from mkm_ros.reporting.summary import fit_summary_lines

PLOTS = ('acceleration', 'deformation', 'convergence')


def add_arguments(p) -> None:
    add_config_arguments(p, pso=True)
    p.add_argument('--json', metavar='OUT', help='write the results as JSON')
    p.add_argument('--plots', metavar='DIR', help='folder for the PNG plots (default: beside '
                   '--json; none without either)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')


def plot_fit(out: Outputs, stem: Path, problem, result) -> None:
    """Stage STEM_acceleration.png, STEM_deformation.png and STEM_convergence.png in out."""
    sim = result.response
    figs = response_figures(problem.acd.t_s, problem.acd.accel_mps2, problem.acd.deformation_m,
                            [('MKM fit', sim.t_s, sim.body_accel_mps2[0], sim.deformation_m[0])],
                            title=f'{problem.chain.preset} {problem.scenario.kind} fit, error '
                                  f'{result.error:.2f} m/s²')
    figs['convergence'] = convergence_figure({'best error': result.history})
    for kind in PLOTS:
        out.add_figure(stem.with_name(f'{stem.name}_{kind}.png'), figs[kind])


def run(args) -> int:
    settings = settings_from_args(args)
    out = outputs_from_args(args, settings)
    json_path = out.claim(args.json, '--json') if args.json else None
    stem = plot_stem(out, args, json_path, 'fit')
    if stem is not None:
        for kind in PLOTS:
            out.claim(stem.with_name(f'{stem.name}_{kind}.png'), '--plots', create_folders=True)
    problem = problem_from_args(args, settings)
    bar = progress_bar('PSO', problem.pso.iterations, args.quiet)
    result = fit(problem, progress=lambda it, best: bar.update(it, f'best {best:.3f}'))
    bar.close()
    print('\n'.join(fit_summary_lines(problem, result)))
    if stem is not None:
        plot_fit(out, stem, problem, result)
    if json_path is not None:
        out.add_json(json_path, result.to_json(problem))
    for f in out.commit():
        info(f'wrote {f}')
    return 0
