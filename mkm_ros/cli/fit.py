"""Fit the chain's k and c to crash data: PSO, then a least-squares polish.

PSO is the paper's procedure; the polish is --polish lsq (the default), --polish none keeps
the paper's PSO alone.

error = the objective (fitting.objective), m/s²: the RMSE of the vehicle-body acceleration,
model (CFC filtered like the data) vs ACD, over the ACD window, joined by the summed barrier
load cells where the data have them (weight 1 by default; --weight barrier_force=0 fits the body
acceleration alone) and by --weight engine_accel=1, each signal normalised by its data's RMS.
Reported: PSO and polished error, RMSE and ISO/TS 18571 per signal, the parameters the data
do not determine. --model bilinear fits the single-mass bilinear elasto-plastic model instead.
Writes --json and PNG plots (acceleration, deformation, convergence, force-crush when the data
have the barrier force, identifiability) beside it (or in --plots DIR).
"""
from __future__ import annotations

from pathlib import Path

from mkm_ros.cli.common import (add_config_arguments, outputs_from_args, plot_stem,
                                problem_from_args, progress_bar, settings_from_args)
from mkm_ros.errors import InputError
from mkm_ros.fitting.anchor import anchor_objective, fit_anchor
from mkm_ros.fitting.fit import fit
from mkm_ros.reporting.fit_plots import force_crush_figure, identifiability_figure
from mkm_ros.reporting.output import Outputs
from mkm_ros.reporting.plots import convergence_figure, response_figures
from mkm_ros.reporting.progress import info
from mkm_ros.reporting.summary import fit_summary_lines, metrics_lines

PLOTS = ('acceleration', 'deformation', 'convergence', 'identifiability')
ANCHOR_PLOTS = ('acceleration', 'deformation')


def add_arguments(p) -> None:
    add_config_arguments(p, pso=True)
    p.add_argument('--polish', choices=('lsq', 'none'), help="after the PSO: 'lsq' bounded "
                   "least squares (default, config polish.method), 'none' the PSO alone")
    p.add_argument('--weight', action='append', default=[], metavar='SIGNAL=W',
                   help='objective weight of body_accel, barrier_force or engine_accel '
                        '(same as --set objective.weights.SIGNAL=W)')
    p.add_argument('--model', choices=('chain', 'bilinear'), default='chain',
                   help="'chain' the configured MKM (default); 'bilinear' the single-mass "
                        'bilinear elasto-plastic model (k, ku/k, c, t0)')
    p.add_argument('--json', metavar='OUT', help='write the results as JSON')
    p.add_argument('--plots', metavar='DIR', help='folder for the PNG plots (default: beside '
                   '--json; none without either)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')


def _overrides(args) -> None:
    """--polish and --weight as --set entries (one path into the settings)."""
    if args.polish:
        args.set.append(f'polish.method={args.polish}')
    for item in args.weight:
        name, eq, value = item.partition('=')
        if not eq:
            raise InputError(f"--weight: expected SIGNAL=W (got '{item}')")
        args.set.append(f'objective.weights.{name.strip()}={value}')


def _plot_names(settings, model: str) -> tuple[str, ...]:
    """Return the plots known before the data are read (outputs are checked before any work)."""
    names = ANCHOR_PLOTS if model == 'bilinear' else PLOTS
    if model == 'chain' and settings['polish.method'] == 'none':
        names = tuple(n for n in names if n != 'identifiability')
    return names


def _has_force_crush(problem) -> bool:
    tg = problem.target
    return (problem.scenario.kind == 'barrier' and 'barrier_force' in tg.signals
            and tg.deformation_m is not None)


def _force_crush(problem, model_force, model_crush, label: str):
    tg = problem.target
    sig = tg.signals['barrier_force']
    m = sig.mask
    crush = tg.deformation_m
    return force_crush_figure((crush[m], sig.data[m], 'NHTSA test (measured)'),
                              (model_crush[m], model_force[m], label),
                              title='Force-crush: barrier force against body travel')


def plot_fit(out: Outputs, stem: Path, problem, result, names) -> None:
    """Stage the chain fit's PNGs (``names``) as STEM_<name>.png in out."""
    sim = result.response
    body = problem.objective.model_signal('body_accel', sim.a[:1],
                                          cfc=problem.target.signals['body_accel'].cfc)[0]
    figs = response_figures(problem.acd.t_s, problem.acd.accel_mps2, problem.acd.deformation_m,
                            [('MKM fit', sim.t_s, body, sim.deformation_m[0])],
                            title=f'{problem.chain.preset} {problem.scenario.kind} fit, error '
                                  f'{result.error:.2f} m/s²')
    figs['convergence'] = convergence_figure({'best error (PSO)': result.history})
    if result.identifiability is not None:
        figs['identifiability'] = identifiability_figure({'this fit': result.identifiability})
    if 'force_crush' in names:
        force = problem.objective.model_signal(
            'barrier_force', sim.a[:1], cfc=problem.target.signals['barrier_force'].cfc)[0]
        figs['force_crush'] = _force_crush(problem, force, sim.deformation_m[0], 'MKM fit')
    for kind in names:
        if figs.get(kind) is not None:
            out.add_figure(stem.with_name(f'{stem.name}_{kind}.png'), figs[kind])


def plot_anchor(out: Outputs, stem: Path, problem, anchor, names) -> None:
    """Stage the bilinear anchor's PNGs (``names``) as STEM_<name>.png in out."""
    resp = anchor.response
    obj = anchor_objective(problem)
    body = obj.model_signal('body_accel', resp.accel_mps2[:, :, None],
                            cfc=problem.target.signals['body_accel'].cfc)[0]
    figs = response_figures(problem.acd.t_s, problem.acd.accel_mps2, problem.acd.deformation_m,
                            [('bilinear model', resp.t_s, body, resp.d_m[0])],
                            title=f'single-mass bilinear fit, error {anchor.error:.2f} m/s²')
    if 'force_crush' in names:
        sig = problem.target.signals['barrier_force']
        force = obj.model_signal('barrier_force', resp.accel_mps2[:, :, None], cfc=sig.cfc)[0]
        figs['force_crush'] = _force_crush(problem, force, resp.d_m[0], 'bilinear model')
    for kind in names:
        if figs.get(kind) is not None:
            out.add_figure(stem.with_name(f'{stem.name}_{kind}.png'), figs[kind])


def run(args) -> int:
    _overrides(args)
    settings = settings_from_args(args)
    out = outputs_from_args(args, settings)
    json_path = out.claim(args.json, '--json') if args.json else None
    stem = plot_stem(out, args, json_path, 'fit')
    names = _plot_names(settings, args.model)
    if stem is not None:
        for kind in names:
            out.claim(stem.with_name(f'{stem.name}_{kind}.png'), '--plots', create_folders=True)
    problem = problem_from_args(args, settings)
    if stem is not None and _has_force_crush(problem):  # needs the data: checked before the fit
        names += ('force_crush',)
        out.claim(stem.with_name(f'{stem.name}_force_crush.png'), '--plots', create_folders=True)
    if args.model == 'bilinear':
        anchor = fit_anchor(problem)
        print('\n'.join(anchor_lines(anchor)))
        if stem is not None:
            plot_anchor(out, stem, problem, anchor, names)
        if json_path is not None:
            out.add_json(json_path, anchor.to_json())
    else:
        bar = progress_bar('PSO', problem.pso.iterations, args.quiet)
        result = fit(problem, progress=lambda it, best: bar.update(it, f'best {best:.3f}'))
        bar.close()
        print('\n'.join(fit_summary_lines(problem, result)))
        if stem is not None:
            plot_fit(out, stem, problem, result, names)
        if json_path is not None:
            out.add_json(json_path, result.to_json(problem))
    for f in out.commit():
        info(f'wrote {f}')
    return 0


def anchor_lines(anchor) -> list[str]:
    """Return the bilinear anchor's parameters and metrics as report lines."""
    p = anchor.parameters
    lines = ['single-mass bilinear elasto-plastic model (least squares from '
             f'{len(anchor.polish.starts)} starts):',
             f"  k  = {p['k_N_per_m']:14.6g} N/m      ku/k = {p['unloading_ratio']:.4g}",
             f"  c  = {p['c_Ns_per_m']:14.6g} N·s/m    t0   = {p['t0_s'] * 1e3:.3f} ms"]
    if anchor.on_bound:
        lines.append('  on a search bound: ' + ', '.join(anchor.on_bound))
    return lines + metrics_lines(anchor.metrics)
