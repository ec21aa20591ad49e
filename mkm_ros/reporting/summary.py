"""Text summaries of a fit and of its metrics.

The same lines for `mkm fit`, `mkm compare` and the optimizer node. Units are SI (error and
RMSEs in m/s², stiffness N/m, damping N·s/m).
"""
from __future__ import annotations


def metrics_lines(m: dict) -> list[str]:
    """Summarise response_metrics(): RMSEs, ISO/TS 18571 rating, pulse table."""
    body = m.get('body_accel_rmse_mps2', m['error'])
    if abs(body - m['error']) <= 1e-12 * max(abs(body), 1.0):
        lines = [f"error (RMSE body acceleration): {m['error']:.3f} m/s²"]
    else:  # a multi-signal objective
        lines = [f"error (objective, weighted signals): {m['error']:.3f} m/s²; RMSE body "
                 f'acceleration {body:.3f} m/s²']
    if m.get('deformation_rmse_m') is not None:
        lines.append(f"deformation RMSE: {m['deformation_rmse_m']:.4f} m")
    iso = m['iso18571']
    lines.append(f"ISO/TS 18571: overall {iso['overall']:.3f} ({iso['grade']}); corridor "
                 f"{iso['corridor']:.3f}, phase {iso['phase']:.3f}, magnitude "
                 f"{iso['magnitude']:.3f}, slope {iso['slope']:.3f}")
    lines += signal_lines(m.get('signals', {}))
    pulse = m.get('pulse', {})
    if 'peak_accel_mps2' in pulse:
        lines.append(f"{'metric':<24}{'model':>12}{'data':>12}{'error %':>10}")
        for name, row in pulse.items():
            err = row.get('error_pct')
            err_txt = f'{err:10.2f}' if err is not None and err == err else f"{'':>10}"
            lines.append(f"{name:<24}{row['model']:12.4g}{row['data']:12.4g}{err_txt}")
    return lines


def signal_lines(signals: dict) -> list[str]:
    """One line per measured signal: RMSE (its unit), ISO/TS 18571 overall, objective weight."""
    lines = []
    for name, s in signals.items():
        iso = s.get('iso18571')
        iso_txt = f"ISO {iso['overall']:.3f} ({iso['grade']})" if iso else ''
        rmse = s['rmse'] / 1e3 if s['unit'] == 'N' else s['rmse']
        unit = 'kN' if s['unit'] == 'N' else s['unit']
        lines.append(f"  {name:<14} RMSE {rmse:10.4g} {unit:<5} {iso_txt:<22} weight "
                     f"{s['weight']:g}")
    return (['signals:'] + lines) if lines else []


def parameter_lines(parameters: dict, on_bound=()) -> list[str]:
    """One line per fitted parameter with its unit, flagged when it ends on a search bound."""
    lines = []
    for name, val in parameters.items():
        unit = 'N/m' if name[0] == 'k' else 'N·s/m'
        flag = '   <- on bound' if name in on_bound else ''
        lines.append(f'  {name:>3} = {val:14.6g} {unit}{flag}')
    return lines


def fit_summary_lines(problem, result) -> list[str]:
    """Summarise a FitResult: the PSO budget and time, the parameters and the metrics."""
    lines = [f'PSO: {problem.pso.particles} particles x {problem.pso.iterations} iterations, '
             f'seed {problem.pso.seed}: error {result.pso_error:.3f} m/s²']
    pol = getattr(result, 'polish', None)
    if pol is not None:
        lines.append(f'polish (least squares from {len(pol.starts)} starts, {pol.nfev} '
                     f'evaluations): error {result.error:.3f} m/s²')
    lines.append(f'{result.wall_time_s:.2f} s; best parameters:')
    lines += parameter_lines(result.parameters, result.on_bound)
    ident = getattr(result, 'identifiability', None)
    if ident is not None:
        und = ident.undetermined
        lines.append(f'undetermined by the data ({len(und)} of {len(ident.parameters)}): '
                     + (', '.join(und) if und else 'none'))
    return lines + metrics_lines(result.metrics)
