"""The diagnosis report: a text summary, a Markdown report and its PNG plots.

Everything here renders one ``mkm_ros.diagnosis.result.DiagnosisResult``; nothing is computed
again. Files are written atomically (temp file + rename).
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from mkm_ros.diagnosis.judge import MAX_DELTA_BIC, MIN_GAIN
from mkm_ros.diagnosis.model import body_curve
from mkm_ros.errors import InputError

REPORT_FILES = ('diagnosis.md', 'diagnosis_acceleration.png', 'diagnosis_residual.png',
                'diagnosis_candidates.png')


def error_label(problem) -> str:
    """Name the error: the body acceleration's RMSE, or the objective over several signals."""
    names = problem.objective.names
    return 'RMSE body acceleration' if len(names) == 1 else 'objective (' + ', '.join(names) + ')'


def _against(discovered: dict) -> str:
    """Say how the discovered law fared against the library's partial explanation."""
    a = discovered['against']
    law = discovered.get('delta_bic')
    return (f'against {a["model"]} (a partial explanation, BIC {a["delta_bic"]:+.1f}): '
            + ('it replaces it' if a['replaced'] else 'kept, the law is not clearly better')
            + (f' (the law: BIC {law:+.1f})' if law is not None else ''))


def _get(m, *keys):
    for k in keys:
        m = m.get(k) if isinstance(m, dict) else None
    return m


def figures(result) -> list[tuple[str, float | None, float | None, float | None]]:
    """(label, before, after, data) rows of the before/after table."""
    ref, fin = result.reference.metrics, result.final.metrics
    rows = [(f'error: {error_label(result.problem)} (m/s²)', ref['error'], fin['error'], None)]
    if len(result.problem.objective.signals) > 1:
        rows.append(('RMSE body acceleration (m/s²)', ref.get('body_accel_rmse_mps2'),
                     fin.get('body_accel_rmse_mps2'), None))
    rows += [('deformation RMSE (m)', ref.get('deformation_rmse_m'),
             fin.get('deformation_rmse_m'), None)]
    for label, key in (('peak acceleration error (%)', 'peak_accel_mps2'),
                       ('dynamic crush error (%)', 'dynamic_crush_m')):
        rows.append((label, _get(ref, 'peak_errors_pct', key), _get(fin, 'peak_errors_pct', key),
                     None))
    rows.append(('ISO/TS 18571 body acceleration', _get(ref, 'iso18571', 'overall'),
                 _get(fin, 'iso18571', 'overall'), None))
    b_ref = _get(result.reference.signals, 'barrier_force')
    if b_ref:
        b_fin = _get(result.final.signals, 'barrier_force')
        rows.append(('ISO/TS 18571 barrier force', b_ref['iso18571'], b_fin['iso18571'], None))
        rows.append(('barrier force RMSE (kN)', b_ref['rmse'] / 1e3, b_fin['rmse'] / 1e3, None))
    for label, key in (('rebound velocity (m/s)', 'rebound_velocity_mps'),
                       ('restitution', 'restitution')):
        rows.append((label, _get(ref, 'pulse', key, 'model'), _get(fin, 'pulse', key, 'model'),
                     _get(ref, 'pulse', key, 'data')))
    return rows


def _pso_error(result) -> float:
    return float(getattr(result.baseline, 'pso_error', result.baseline.error))


def _num(v, fmt='.4g') -> str:
    return '-' if v is None else format(v, fmt)


def summary_lines(result) -> list[str]:
    """Return the lines a terminal prints for a diagnosis.

    The verdict, the floor, the candidates and the before/after figures, for a terminal.
    """
    out = [f'diagnosis: {result.status}', f'  {result.message}', '',
           f'floor: {result.floor.describe()}']
    out += [f'warning: {w}' for w in result.warnings]
    if result.anchor:
        out.append(f'single-mass bilinear anchor: {result.anchor["error"]:.3f} m/s²')
    if result.before is not None:
        out.append(f'residual of the linear chain: {result.before.summary()}')
    out.append(f'candidates (refit; linear reference {result.reference.error:.3f} m/s², '
               f'PSO fit alone {_pso_error(result):.3f}):')
    for c in result.candidates:
        mark = 'ACCEPTED' if c is result.extended else ('accepted' if c.accepted else 'rejected')
        out.append(f'  {c.name:<42} {c.error:8.3f} m/s² {-100 * c.gain:+7.1f} %  '
                   f'BIC {c.delta_bic:+7.1f}  {mark}')
    if result.extended is not None:
        out.append('fitted effect parameters:')
        for eff, params in result.extended.effect_details().items():
            for name, p in params.items():
                out.append(f'  {eff}.{name} = {p["value"]:.4g} {p["unit"]}  ({p["meaning"]})')
    if result.discovered:
        out.append(f'discovered law: {result.discovered["formula_text"]}')
        if result.discovered.get('against'):
            out.append(f'  {_against(result.discovered)}')
    out += identified_lines(result)
    out.append(f"{'':<40}{'before':>12}{'after':>12}{'data':>10}")
    for label, b, e, d in figures(result):
        out.append(f'{label:<40}{_num(b):>12}{_num(e):>12}{_num(d):>10}')
    out.append(f'extended model: {result.final.name}; {result.timings["total_s"]:.1f} s '
               f'({result.substeps} substeps)')
    return out


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')  # files only, no display
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix='.' + path.name, suffix='.png')
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    _pyplot().close(fig)
    return str(path)


def _response_plot(path: Path, result) -> str:
    plt = _pyplot()
    tg = result.problem.target
    fig, ax = plt.subplots(figsize=(8, 4.5))
    t = tg.t_s * 1e3
    ax.plot(t, tg.accel_mps2, 'k-', lw=1.2, label='data')
    curves = [('linear chain (before)', result.reference)]
    if result.extended is not None:
        curves.append((f'extended: {result.extended.name}', result.extended))
    for label, cand in curves:
        rmse = cand.metrics.get('body_accel_rmse_mps2', cand.error)
        ax.plot(t, body_curve(result.problem, cand.response)[0], lw=1.0, label=f'{label} '
                f'(RMSE {rmse:.1f} m/s²)')
    ax.set(xlabel='time after contact [ms]', ylabel='body acceleration [m/s²]',
           title=f'{Path(result.problem.acd.source).name}: {result.status}')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _residual_plot(path: Path, result) -> str:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    before, after = result.before, result.after
    t = before.t_s * 1e3
    ax.plot(t, before.residual_mps2, lw=1.0, label=f'linear chain (RMS {before.rms_mps2:.2f})')
    if after is not None:
        ax.plot(t, after.residual_mps2, lw=1.0,
                label=f'{result.extended.name} (RMS {after.rms_mps2:.2f})')
    if result.floor.value_mps2:
        f = result.floor.value_mps2
        ax.fill_between(t, -f, f, color='0.85', label=f'floor ±{f:.2f} ({result.floor.source})')
    ax.axhline(0.0, color='k', lw=0.5)
    ax.set(xlabel='time after contact [ms]', ylabel='residual data - model [m/s²]',
           title='Residual before and after')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _candidate_plot(path: Path, result) -> str:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 1.2 + 0.45 * max(1, len(result.candidates))))
    ax.barh([c.name for c in result.candidates], [c.error for c in result.candidates],
            color=['tab:green' if c.accepted else 'tab:gray' for c in result.candidates])
    ax.axvline(result.reference.error, color='k', lw=1.0, label='linear chain')
    ax.axvline(result.reference.error * (1 - MIN_GAIN), color='r', ls='--', lw=0.8,
               label=f'-{100 * MIN_GAIN:.0f} %')
    if result.anchor:
        ax.axvline(result.anchor['error'], color='tab:purple', ls='-.', lw=0.8,
                   label='single-mass bilinear')
    if result.floor.value_mps2 and len(result.problem.objective.signals) == 1:
        ax.axvline(result.floor.value_mps2, color='0.5', ls=':', label='floor')  # a body figure
    ax.invert_yaxis()
    ax.set(xlabel=f'error: {error_label(result.problem)} [m/s²]',
           title='Candidates (green: accepted)')
    ax.legend(fontsize=8, loc='upper left', bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3, axis='x')
    return _save(fig, path)


def write_report(result, folder) -> list[str]:
    """diagnosis.md and its PNG plots in ``folder`` (which must exist); returns the paths."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f'--report: {folder} is not a folder')
    files = [_response_plot(folder / 'diagnosis_acceleration.png', result),
             _residual_plot(folder / 'diagnosis_residual.png', result),
             _candidate_plot(folder / 'diagnosis_candidates.png', result)]
    md = folder / 'diagnosis.md'
    text = markdown(result, [Path(f).name for f in files])
    fd, tmp = tempfile.mkstemp(dir=folder, prefix='.diagnosis.md.')
    with os.fdopen(fd, 'w', encoding='utf-8') as fh:
        fh.write(text)
    os.replace(tmp, md)
    return [str(md)] + files


def identified_lines(result) -> list[str]:
    """One line per model (before, after): how many parameters the data leave undetermined."""
    out = []
    for label, cand in (('linear chain', result.reference), ('extended', result.extended)):
        ident = None if cand is None else cand.identifiability
        if ident is not None:
            names = ident.undetermined
            out.append(f'undetermined parameters, {label}: {len(names)} of '
                       f'{len(ident.parameters)} ({", ".join(names) or "none"}; 95 % interval '
                       'wider than a decade, or on a bound)')
    return out


def markdown(result, images: list[str]) -> str:
    """Return the Markdown report of ``result`` referring to ``images``."""
    lines = [f'# Diagnosis of {Path(result.problem.acd.source).name}', '',
             f'**{result.status.replace("_", " ")}**: {result.message}', '',
             f'Floor: {result.floor.describe()}.'] + [f'Warning: {w}' for w in result.warnings]
    if result.anchor:
        lines += ['', f'Single-mass bilinear elasto-plastic anchor: '
                      f'{result.anchor["error"]:.3f} m/s² ({len(result.anchor["parameters"])} '
                      'parameters).']
    lines += ['', '## Before and after', '', '| figure | linear chain | extended | data |',
              '|---|---:|---:|---:|']
    lines += [f'| {label} | {_num(b)} | {_num(e)} | {_num(d)} |'
              for label, b, e, d in figures(result)]
    lines += ['', f'Before: the best linear chain found anywhere ({result.reference.error:.3f} '
                  f'm/s²; the PSO fit alone {_pso_error(result):.3f}).']
    lines += [''] + [f'{line[0].upper()}{line[1:]}.' for line in identified_lines(result)]
    if result.extended is not None:
        lines += ['', '## Identified effects', '']
        for e in result.extended.effects:
            lines += [f'**{e.name}**: {e.meaning} ({e.reference}).', '',
                      '| parameter | value | unit | meaning |', '|---|---:|---|---|']
            for name, p in result.extended.effect_details()[e.name].items():
                lines.append(f'| {name} | {p["value"]:.4g} | {p["unit"]} | {p["meaning"]} |')
            lines.append('')
    if result.discovered:
        d = result.discovered
        lines += ['## Discovered law', '', f'{d["formula_text"]}', '', f'`{d["formula_symbols"]}`',
                  '']
        if d.get('against'):
            lines += [_against(d) + '.', '']
    if result.before is not None:
        lines += ['## Residual', '', f'Linear chain: {result.before.summary()}.']
        if result.after is not None:
            lines += ['', f'Extended: {result.after.summary()}.']
    if result.candidates:
        lines += ['', '## Candidates', '',
                  '| model | error (m/s²) | vs linear | ΔBIC | accepted | why |',
                  '|---|---:|---:|---:|---|---|']
        for c in result.candidates:
            lines.append(f'| {c.name} | {c.error:.3f} | {-100 * c.gain:+.1f} % | '
                         f'{c.delta_bic:+.1f} | {"yes" if c.accepted else "no"} | '
                         f'{"; ".join(c.reasons)} |')
        lines += ['', f'Accepted only with an error at least {100 * MIN_GAIN:.0f} % below the '
                      f'linear chain (a second effect: below the single), a BIC at least '
                      f'{-MAX_DELTA_BIC:.0f} lower on N_eff, and held-out signals no worse.']
    lines += ['', '## Plots', ''] + [f'![{name}]({name})' for name in images]
    lines += ['', f'{result.substeps} substeps; {result.timings["total_s"]:.1f} s in all.', '']
    return '\n'.join(lines)
