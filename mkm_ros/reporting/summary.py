"""Text summaries of a fit and of its metrics: the same lines for `mkm fit`, `mkm compare` and
the optimizer node. Units are SI (error and RMSEs in m/s², stiffness N/m, damping N·s/m)."""
from __future__ import annotations


def metrics_lines(m: dict) -> list[str]:
    """The metrics block of response_metrics(): RMSEs, ISO/TS 18571 rating, pulse table."""
    lines = [f"error (RMSE body acceleration): {m['error']:.3f} m/s²"]
    if m.get('deformation_rmse_m') is not None:
        lines.append(f"deformation RMSE: {m['deformation_rmse_m']:.4f} m")
    iso = m['iso18571']
    lines.append(f"ISO/TS 18571: overall {iso['overall']:.3f} ({iso['grade']}); corridor "
                 f"{iso['corridor']:.3f}, phase {iso['phase']:.3f}, magnitude "
                 f"{iso['magnitude']:.3f}, slope {iso['slope']:.3f}")
    pulse = m.get('pulse', {})
    if 'peak_accel_mps2' in pulse:
        lines.append(f"{'metric':<24}{'model':>12}{'data':>12}{'error %':>10}")
        for name, row in pulse.items():
            err = row.get('error_pct')
            err_txt = f'{err:10.2f}' if err is not None and err == err else f"{'':>10}"
            lines.append(f"{name:<24}{row['model']:12.4g}{row['data']:12.4g}{err_txt}")
    return lines


def parameter_lines(parameters: dict, on_bound=()) -> list[str]:
    """One line per fitted parameter with its unit, flagged when it ends on a search bound."""
    lines = []
    for name, val in parameters.items():
        unit = 'N/m' if name[0] == 'k' else 'N·s/m'
        flag = '   <- on bound' if name in on_bound else ''
        lines.append(f'  {name:>3} = {val:14.6g} {unit}{flag}')
    return lines


def fit_summary_lines(problem, result) -> list[str]:
    """The PSO budget and time, the best parameters and the metrics of a FitResult."""
    lines = [f'PSO: {problem.pso.particles} particles x {problem.pso.iterations} iterations, '
             f'seed {problem.pso.seed}, {result.wall_time_s:.2f} s; best parameters:']
    lines += parameter_lines(result.parameters, result.on_bound)
    return lines + metrics_lines(result.metrics)
