"""PNG plots of responses against crash data and of PSO convergence (matplotlib, no display).

Figures are built with ``matplotlib.figure.Figure`` (no pyplot state, nothing to close) and
written through ``mkm_ros.reporting.output`` like every other output: pass an ``Outputs`` to
stage them with the command's other files, or none to write each at once (still atomically).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from mkm_ros.reporting.output import Outputs
from mkm_ros.units import G0

if TYPE_CHECKING:
    from matplotlib.figure import Figure

Curve = tuple[str, np.ndarray, np.ndarray, np.ndarray]  # label, t [s], accel [m/s²], crush [m]


def figure(**kw) -> Figure:
    """Return a matplotlib Figure (no pyplot); matplotlib is imported at the first plot only."""
    from matplotlib.figure import Figure
    return Figure(**kw)


def response_figures(t_data, accel_data, deform_data, curves: Sequence[Curve],
                     title: str = '') -> dict[str, Figure]:
    """Draw each (label, t, accel, deform) curve against the data (deform_data may be None).

    Returns {'acceleration': body acceleration [g] (SAE X), 'deformation': crush [m]}.
    """
    figs = {}
    fig = figure(figsize=(8, 4.5))
    ax = fig.subplots()
    ax.plot(np.asarray(t_data) * 1e3, np.asarray(accel_data) / G0, 'k-', lw=1.2, label='ACD')
    for label, t, a, _ in curves:
        ax.plot(np.asarray(t) * 1e3, np.asarray(a) / G0, lw=1.2, label=label)
    ax.set(xlabel='time after contact [ms]', ylabel='body acceleration [g] (SAE X)',
           title=title or 'Body acceleration')
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    figs['acceleration'] = fig
    fig = figure(figsize=(8, 4.5))
    ax = fig.subplots()
    if deform_data is not None:
        ax.plot(np.asarray(t_data) * 1e3, deform_data, 'k-', lw=1.2, label='ACD')
    for label, t, _, d in curves:
        ax.plot(np.asarray(t) * 1e3, d, lw=1.2, label=label)
    ax.set(xlabel='time after contact [ms]', ylabel='deformation (crush) [m]',
           title=title or 'Deformation')
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    figs['deformation'] = fig
    return figs


def convergence_figure(histories: dict[str, np.ndarray], band: dict | None = None) -> Figure:
    """Best error [m/s²] against iteration; band: {label: (lo, hi)} arrays shaded between."""
    fig = figure(figsize=(7, 4))
    ax = fig.subplots()
    for label, h in histories.items():
        ax.plot(np.arange(len(h)), h, lw=1.2, label=label)
    for label, (lo, hi) in (band or {}).items():
        ax.fill_between(np.arange(len(lo)), lo, hi, alpha=0.25,
                        label=f'{label} (range over seeds)')
    ax.set(xlabel='iteration', ylabel='best error [m/s²]', title='PSO convergence')
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig


def response_plot_paths(stem) -> list[Path]:
    """Return the files response_plots writes: STEM_acceleration.png, STEM_deformation.png."""
    stem = Path(stem)
    return [stem.with_name(f'{stem.name}_{kind}.png') for kind in ('acceleration', 'deformation')]


def _put(out: Outputs | None, path: Path, fig) -> str:
    if out is not None:
        out.add_figure(path, fig)
        return str(path)
    one = Outputs()
    one.claim(path, 'plot')
    one.add_figure(path, fig)
    one.commit()
    return str(path)


def response_plots(stem: str | Path, t_data, accel_data, deform_data, curves: Sequence[Curve],
                   title: str = '', out: Outputs | None = None) -> list[str]:
    """Plot STEM_acceleration.png and STEM_deformation.png (see response_figures).

    Staged in out when given, else written at once. Returns the paths.
    """
    figs = response_figures(t_data, accel_data, deform_data, curves, title)
    return [_put(out, path, fig) for path, fig in zip(response_plot_paths(stem), figs.values())]


def convergence_plot(path, histories: dict[str, np.ndarray], band: dict | None = None,
                     out: Outputs | None = None) -> str:
    """Plot the convergence as PNG at path, staged in out when given, else at once."""
    return _put(out, Path(path), convergence_figure(histories, band))
