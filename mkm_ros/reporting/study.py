"""Render a PSO study (mkm_ros.fitting.study) and a campaign: tables, conclusion, report.

Also the study's files (CSV, Markdown, PNG, staged in an output set) and the summary table of
a campaign.

error: RMSE of vehicle-body acceleration, m/s² (the paper's; with other signals weighted by
--set, the fit's objective over them, and the paper's errors are then not shown). Parameters
in the tables are in kN/m and kN·s/m like the paper's; everything else is SI.
"""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mkm_ros.fitting.study import (ALPHA, MOST_RUNS, PAPER_BASE, PAPER_ERRORS, PAPER_SWEEPS,
                                   PAPER_TABLE2_ERROR, PAPER_TABLE3_MKM, StudyPlan, StudyResult,
                                   Sweep, compare, on_bound_fractions, reference)
from mkm_ros.reporting.output import Outputs
from mkm_ros.reporting.plots import convergence_figure, response_figures
from mkm_ros.units import KN


# -- tables ------------------------------------------------------------------------------------
def _f(x, digits=2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return '-'
    return f'{x:.{digits}f}'


def _value(v) -> str:
    return f'{v:g}'


def markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '|'.join('---' for _ in header) + '|']
    lines += ['| ' + ' | '.join(str(c) for c in row) + ' |' for row in rows]
    return '\n'.join(lines) + '\n'


def csv_text(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def sweep_table(result: StudyResult, sweep: Sweep) -> tuple[list[str], list[list[str]]]:
    """Tabulate one sweep like the paper's appendix: one column per value of the sweep.

    Rows are the best run's k (kN/m) and c (kN·s/m), then error statistics over seeds (m/s²),
    then the paper's single-run error.
    """
    settings = sweep.settings(result.plan.base)
    cols = [result.stats[s] for s in settings]
    header = [f'{sweep.name} =', *(_value(v) for v in sweep.values)]
    names = next((list(st.best['parameters']) for st in cols if st.n), [])
    rows = []
    for name in names:
        unit = 'kN/m' if name[0] == 'k' else 'kN·s/m'
        rows.append([f'{name} [{unit}] (best run)',
                     *(f"{st.best['parameters'][name] / KN:.4g}" if st.n else '-' for st in cols)])
    rows += [['error mean [m/s²]', *(_f(st.mean, 3) for st in cols)],
             ['error sd over seeds', *(_f(st.std, 3) for st in cols)],
             ['error best', *(_f(float(st.errors.min()), 3) if st.n else '-' for st in cols)],
             ['error worst', *(_f(float(st.errors.max()), 3) if st.n else '-' for st in cols)],
             ['seed of best', *(str(st.seeds[st.best_index]) if st.n else '-' for st in cols)],
             ['runs (failed)', *(f'{st.n} ({len(st.failures)})' for st in cols)],
             ['paper error (1 run)',
              *(_f(_paper_error(result.plan, sweep, v)) for v in sweep.values)]]
    return header, rows


def _paper_error(plan: StudyPlan, sweep: Sweep, value) -> float | None:
    """Return the paper's single-run error of this cell, only where our setting is its.

    None too where the error scores more than the body acceleration (the paper's is its RMSE).
    """
    if plan.base != PAPER_BASE or plan.objective_names != ('body_accel',):
        return None
    return PAPER_ERRORS.get(sweep.name, {}).get(value)


def comparison_table(result: StudyResult) -> tuple[list[str], list[list[str]]]:
    header = ['sweep', 'setting', 'against', 'test', 'mean difference [m/s²]',
              'standard error', 't', 'df', 'p', f'real at {ALPHA:g}?']
    rows = []
    for sweep in result.plan.sweeps:
        ref = reference(result, sweep)
        for s in sweep.settings(result.plan.base):
            if s == ref:
                continue
            c = compare(result.stats[ref], result.stats[s])
            val, ref_val = getattr(s, sweep.field), getattr(ref, sweep.field)
            if c is None:
                rows.append([sweep.name, _value(val), _value(ref_val), '-', '-', '-', '-', '-',
                             '-', 'n < 2'])
                continue
            rows.append([sweep.name, _value(val), _value(ref_val), c.test, f'{c.diff:+.3f}',
                         _f(c.se, 3), _f(c.t), _f(c.df, 1), f'{c.p:.3g}',
                         'yes' if c.real else 'no'])
    return header, rows


def peak_table(result: StudyResult) -> tuple[list[str], list[list[str]]]:
    """Tabulate the peaks, Table 3 style.

    Best run of each setting, model peaks vs ACD and % error; plus the mean % error over
    seeds, and the paper's MKM row (against its own ACD) for reference.
    """
    header = ['setting', 'model peak accel [m/s²]', 'ACD peak accel [m/s²]', 'error %',
              'model peak deformation [m]', 'ACD peak deformation [m]', 'error %',
              'mean error % over seeds (accel / deformation)']
    rows = []
    for s, st in result.stats.items():
        if not st.n:
            rows.append([s.label, *['-'] * 7])
            continue
        p = st.best['peaks']
        a, d = p.get('peak_accel_mps2'), p.get('dynamic_crush_m')
        mean_a = _mean_peak(st.runs, 'peak_accel_mps2')
        mean_d = _mean_peak(st.runs, 'dynamic_crush_m')
        rows.append([s.label,
                     _f(a and a['model']), _f(a and a['data']), _f(a and a['error_pct']),
                     _f(d and d['model'], 3), _f(d and d['data'], 3), _f(d and d['error_pct']),
                     f'{_f(mean_a)} / {_f(mean_d)}'])
    pa, pd = PAPER_TABLE3_MKM['peak_accel_mps2'], PAPER_TABLE3_MKM['dynamic_crush_m']
    rows.append(['paper MKM (its own ACD, unpublished; 1 run)', _f(pa[0]), '-', _f(pa[1]),
                 _f(pd[0], 3), '-', _f(pd[1]), '-'])
    return header, rows


def _mean_peak(runs: list[dict], key: str) -> float:
    vals = [r['peaks'][key]['error_pct'] for r in runs if key in r['peaks']]
    return float(np.mean(vals)) if vals else math.nan


def runs_table(result: StudyResult) -> tuple[list[str], list[list[str]]]:
    """Every run: setting, seed, error (m/s²), wall time (s), parameters (SI), on-bound names."""
    names = next((list(st.runs[0]['parameters']) for st in result.stats.values() if st.n), [])
    header = ['Ni', 'Np', 'iw', 'seed', 'error_mps2', 'wall_time_s',
              *_parameter_columns(names), 'on_bound']
    rows = []
    for s, st in result.stats.items():
        for seed, r in zip(st.seeds, st.runs):
            rows.append([s.iterations, s.particles, _value(s.inertia), seed, repr(r['error']),
                         f"{r['wall_time_s']:.3f}", *(repr(r['parameters'][n]) for n in names),
                         ' '.join(r['on_bound'])])
    return header, rows


def on_bound_table(result: StudyResult) -> tuple[list[str], list[list[str]]]:
    """Per parameter: share of all successful runs that ended on a bound, and on which."""
    runs = [r for st in result.stats.values() for r in st.runs]
    header = ['parameter', 'on a bound %', 'on the lower %', 'on the upper %']
    rows = []
    for name, frac in on_bound_fractions(result).items():
        sides = [r['bound_side'].get(name) for r in runs]
        rows.append([name, f'{100 * frac:.0f}', f'{100 * sides.count("lower") / len(runs):.0f}',
                     f'{100 * sides.count("upper") / len(runs):.0f}'])
    return header, rows


# -- conclusion --------------------------------------------------------------------------------
def conclusion(result: StudyResult) -> str:
    """Write a few paragraphs, every number computed from ``result`` (and the paper's)."""
    plan = result.plan
    who = "the paper's choice" if plan.base == PAPER_BASE else 'the base setting'
    out = [f'Rule: two settings differ for real when a two-sided t-test on their errors over '
           f'seeds gives p < {ALPHA:g} (no correction for the several comparisons per sweep): '
           f"Welch's test for independent runs; a paired test on the per-seed differences where "
           f'the runs are nested (the Ni sweep: with one seed a shorter run is the start of the '
           f'longer one, so more iterations never do worse). Each setting is tested against '
           f'{plan.base.label} ({who}) where the sweep holds it, else against the sweep\'s lowest '
           f'mean. error = {_error_text(plan)}; {len(plan.seeds)} seeds per setting.']
    base = result.stats.get(plan.base)
    for sweep in plan.sweeps:
        settings = sweep.settings(plan.base)
        ran = [s for s in settings if result.stats[s].n]
        if not ran:
            out.append(f'{sweep.name}: no successful runs.')
            continue
        low = min(result.stats[s].mean for s in ran)
        best = [s for s in ran if result.stats[s].mean == low]  # the same mean: tied
        st = result.stats[best[0]]
        ref = reference(result, sweep)
        real, noise = [], []

        def cell(s, sweep=sweep):
            return f'{sweep.name}={_value(getattr(s, sweep.field))}'

        for s in settings:
            c = compare(result.stats[ref], result.stats[s]) if s != ref else None
            if c is not None:
                (real if c.real else noise).append(f'{cell(s)} ({c.diff:+.3f}, p={c.p:.2g})')
        text = (f'{sweep.name}: lowest mean error {"(tied) " if len(best) > 1 else ""}at '
                f'{", ".join(cell(b) for b in best)}: {st.mean:.3f} ± {_f(st.std, 3)} m/s² '
                f'(sd over {st.n} seeds). Against '
                f'{cell(ref)}: ')
        text += ('differences beyond the seed spread: ' + ', '.join(real) if real
                 else 'no difference beyond the seed spread')
        if noise:
            text += '; within it: ' + ', '.join(noise)
        paper = [_paper_error(plan, sweep, v) for v in sweep.values]
        if paper and all(p is not None for p in paper):
            span = max(paper) - min(paper)
            text += (f'. The paper\'s single runs of this sweep span {span:.2f} '
                     f'({100 * span / min(paper):.1f} % of its lowest error)')
            if base is not None and base.n > 1 and plan.base in settings:
                text += (f'; our seed-to-seed sd of one run at {plan.base.label} is '
                         f'{100 * base.std / base.mean:.2g} % of its mean')
        out.append(text + '.')
    repeats = [PAPER_ERRORS[sw.name][getattr(PAPER_BASE, sw.field)] for sw in PAPER_SWEEPS]
    repeats.append(PAPER_TABLE2_ERROR)
    if plan.base == PAPER_BASE and plan.objective_names == ('body_accel',):
        out.append(f'The paper itself reports {PAPER_BASE.label} four times (appendices A-C '
                   f'and Table 2, each with different parameters, so four runs): errors '
                   f'{", ".join(f"{e:.2f}" for e in repeats)}, a spread of '
                   f'{max(repeats) - min(repeats):.2f} between runs of one setting, larger than '
                   f'the {abs(PAPER_ERRORS["Ni"][100] - PAPER_ERRORS["Ni"][80]):.2f} between its '
                   f'Ni=80 and Ni=100 on which it chose Ni=80.')
    most = [f'{n} ({_bound_text(result, n, f)})' for n, f in on_bound_fractions(result).items()
            if f > MOST_RUNS]
    out.append('Parameters on their search bound in most runs (share of runs, which bound): '
               + (', '.join(most) + ' - the data do not identify them inside the box'
                  if most else 'none') + '.')
    counts = [len(r['on_bound']) for st in result.stats.values() for r in st.runs]
    if counts:
        n_par = len(on_bound_fractions(result))
        out[-1] += (f' A run ends with {np.mean(counts):.1f} of its {n_par} parameters on a bound '
                    f'on average (fewest {min(counts)}, most {max(counts)}).')
    failures = result.failures()
    if failures:
        out.append(f'{len(failures)} run(s) failed and are left out: ' + '; '.join(failures) + '.')
    return '\n\n'.join(out) + '\n'


def _error_text(plan: StudyPlan) -> str:
    """Name the study's error: the paper's body RMSE, or the objective set by --set."""
    if plan.objective_names == ('body_accel',):
        return 'RMSE of body acceleration, m/s²'
    return (f'the fit\'s objective over {", ".join(plan.objective_names)} (RMS_body x '
            'sqrt(sum_s w_s (RMSE_s / RMS_s)^2)), m/s², not the paper\'s body RMSE (its errors '
            'are left out)')


def _bound_text(result: StudyResult, name: str, fraction: float) -> str:
    """'100 %, upper' or '100 %: 70 % upper, 30 % lower' (shares of all successful runs)."""
    runs = [r for st in result.stats.values() for r in st.runs]
    sides = [r['bound_side'][name] for r in runs if name in r['bound_side']]
    counts = {side: sides.count(side) for side in ('upper', 'lower') if side in sides}
    if len(counts) == 1:
        return f'{100 * fraction:.0f} %, {next(iter(counts))}'
    return f'{100 * fraction:.0f} %: ' + ', '.join(f'{100 * c / len(runs):.0f} % {side}'
                                                   for side, c in counts.items())


def report(result: StudyResult) -> str:
    """Render the whole study of one scenario as Markdown."""
    plan = result.plan
    parts = [f'## PSO parameter study: {plan.scenario}\n',
             f'config `{plan.config}`, crash data `{plan.acd or "bundled NHTSA 10146"}`, seeds '
             f'{plan.seeds[0]}..{plan.seeds[-1]} ({len(plan.seeds)}), '
             f'{len(plan.settings)} distinct settings, {len(plan.tasks)} fits.\n']
    titles = {'Ni': 'Appendix A: iterations Ni', 'Np': 'Appendix B: particles Np',
              'iw': 'Appendix C: inertia weight iw'}
    for sweep in plan.sweeps:
        fixed = ', '.join(f'{k}={_value(getattr(plan.base, f))}' for k, f in
                          (('Ni', 'iterations'), ('Np', 'particles'), ('iw', 'inertia'))
                          if f != sweep.field)
        parts.append(f'### {titles.get(sweep.name, sweep.name)} ({fixed})\n')
        parts.append(markdown(*sweep_table(result, sweep)))
    parts.append('### Differences against the seed spread\n')
    parts.append(markdown(*comparison_table(result)))
    parts.append('### Peaks (Table 3 style, best run of each setting)\n')
    parts.append(markdown(*peak_table(result)))
    parts.append('### Parameters on their search bounds (all runs)\n')
    parts.append(markdown(*on_bound_table(result)))
    parts.append('### Conclusion\n')
    parts.append(conclusion(result))
    parts.append('### Plots\n')
    parts.append('Best run of each setting against the ACD, and best error against iteration '
                 '(mean over seeds, band = range over seeds): '
                 + ', '.join(f'`sweep_{sw.name}_{kind}.png`' for sw in plan.sweeps
                             for kind in ('acceleration', 'deformation', 'convergence')) + '.\n')
    return '\n'.join(parts)


def study_files(sweeps: Sequence[Sweep]) -> list[str]:
    """Return the names write_study stages in a scenario's folder."""
    names = ['study.md'] + [f'sweep_{sw.name}.csv' for sw in sweeps]
    names += ['comparisons.csv', 'peaks.csv', 'runs.csv', 'on_bound.csv']
    return names + [f'sweep_{sw.name}_{kind}.png' for sw in sweeps
                    for kind in ('acceleration', 'deformation', 'convergence')]


def write_study(result: StudyResult, out_dir, out: Outputs) -> list[Path]:
    """Stage the Markdown report, CSV tables and PNG plots of one scenario.

    The files go to out_dir through out (the caller commits). Returns the staged paths.
    """
    folder = Path(out_dir)
    files = []

    def put(name, text):
        out.add_text(folder / name, text)
        files.append(folder / name)

    put('study.md', report(result))
    for sweep in result.plan.sweeps:
        put(f'sweep_{sweep.name}.csv', csv_text(*sweep_table(result, sweep)))
    put('comparisons.csv', csv_text(*comparison_table(result)))
    put('peaks.csv', csv_text(*peak_table(result)))
    put('runs.csv', csv_text(*runs_table(result)))
    put('on_bound.csv', csv_text(*on_bound_table(result)))
    problem = result.plan.problem()
    acd = problem.acd
    for sweep in result.plan.sweeps:
        curves, means, bands = [], {}, {}
        for s in sweep.settings(result.plan.base):
            st = result.stats[s]
            if not st.n:
                continue
            label = f'{sweep.name}={_value(getattr(s, sweep.field))}'
            sim = problem.simulate(problem.vector(st.best['parameters']))
            curves.append((f'{label} (best of {st.n})', sim.t_s, sim.body_accel_mps2[0],
                           sim.deformation_m[0]))
            h = np.array([r['history'] for r in st.runs])
            means[f'{label} mean'] = h.mean(axis=0)
            bands[label] = (h.min(axis=0), h.max(axis=0))
        if not curves:
            continue
        figs = response_figures(acd.t_s, acd.accel_mps2, acd.deformation_m, curves,
                                title=f'{result.plan.scenario}: best run per {sweep.name}')
        figs['convergence'] = convergence_figure(means, band=bands)
        for kind, fig in figs.items():
            path = folder / f'sweep_{sweep.name}_{kind}.png'
            out.add_figure(path, fig)
            files.append(path)
    return files


def campaign_table(keys: Sequence[tuple[str, Any]],
                   outcomes: Sequence) -> tuple[list[str], list[list[str]]]:
    """Tabulate a campaign, one row per fit.

    Columns: file, seed, status (ok or the error message), error (m/s²), deformation RMSE (m),
    ISO/TS 18571 rating, peak % errors, parameters (SI), on-bound names.
    """
    names = next((list(o.result['parameters']) for o in outcomes if o.ok), [])
    header = ['file', 'seed', 'status', 'error_mps2', 'deformation_rmse_m', 'iso18571',
              'iso_grade', 'peak_accel_error_pct', 'peak_deformation_error_pct',
              *_parameter_columns(names), 'on_bound']
    rows = []
    for (f, seed), out in zip(keys, outcomes):
        if not out.ok:
            rows.append([f, '-' if seed is None else str(seed), out.error.replace('|', '/'),
                         *['-'] * (len(header) - 3)])
            continue
        r = out.result
        rows.append([f, str(r['seed']), 'ok', _f(r['error'], 4), _f(r['deformation_rmse_m'], 4),
                     _f(r['iso18571']['overall'], 3), r['iso18571']['grade'],
                     _f(r['peaks'].get('peak_accel_mps2', {}).get('error_pct')),
                     _f(r['peaks'].get('dynamic_crush_m', {}).get('error_pct')),
                     *(f"{r['parameters'][n]:.6g}" for n in names), ' '.join(r['on_bound'])])
    return header, rows


def _parameter_columns(names: Sequence[str]) -> list[str]:
    return [f'{n}_{"N_per_m" if n[0] == "k" else "Ns_per_m"}' for n in names]
