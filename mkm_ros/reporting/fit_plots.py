"""Plots of a fit beyond the time histories: the force-crush picture and identifiability.

Figures are ``matplotlib.figure.Figure`` objects (no pyplot), staged through
``mkm_ros.reporting.output`` by the caller like every other output.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mkm_ros.reporting.plots import figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

SHOWN_DECADES = 6.0  # wider intervals are drawn clipped (and labelled) at this width


def force_crush_figure(measured: tuple, model: tuple, title: str = '') -> Figure:
    """Plot the barrier force against body travel, measured | model side by side.

    Each panel shows the other curve in grey behind it for comparison. measured, model:
    (crush m (T,), force N (T,), label); force in SAE X of the car (negative while pushing it
    back), drawn as compression (kN).
    """
    fig = figure(figsize=(10, 4.2))
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    curves = [measured, model]
    for i, ax in enumerate(axes):
        other = curves[1 - i]
        ax.plot(other[0], -np.asarray(other[1]) / 1e3, color='0.75', lw=1.0, label=other[2])
        d, f, label = curves[i]
        ax.plot(d, -np.asarray(f) / 1e3, color='k' if i == 0 else 'C1', lw=1.3, label=label)
        ax.set(xlabel='body travel since contact (crush) [m]', title=label)
        ax.grid(alpha=0.3)
        ax.legend(loc='upper left')
    axes[0].set_ylabel('barrier force on the car, compression [kN]')
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def identifiability_figure(cases: dict) -> Figure:
    """Plot the width of each parameter's 95 % interval (decades) per case.

    cases: {label: Identifiability}. Hatched bars: undetermined (wider than a decade or on a
    bound).
    """
    labels = list(cases)
    names = [p.name for p in cases[labels[0]].parameters]
    fig = figure(figsize=(8, 0.17 * len(names) * len(labels) + 2.2))
    ax = fig.subplots()
    height = 0.8 / len(labels)
    y = np.arange(len(names))
    for j, label in enumerate(labels):
        ident = cases[label]
        width = np.array([min(p.width_decades, SHOWN_DECADES) for p in ident.parameters])
        bad = [not p.determined for p in ident.parameters]
        bars = ax.barh(y + j * height, width, height, color=f'C{j}',
                       label=f'{label}: {len(ident.undetermined)} of {len(names)} undetermined')
        for bar, b in zip(bars, bad):
            if b:
                bar.set_hatch('//')
    ax.axvline(1.0, color='k', lw=1.0, ls='--')
    ax.set_yticks(y + 0.4 - height / 2, names)
    ax.invert_yaxis()
    ax.set(xlabel=f'95 % interval width [decades] (clipped at {SHOWN_DECADES:g}; dashed: the '
                  'one-decade rule)')
    ax.set_xlim(0, SHOWN_DECADES * 1.02)
    ax.legend(loc='lower center', bbox_to_anchor=(0.5, 1.0), fontsize='small',
              title='Which parameters do the data determine? (hatched: undetermined)')
    fig.tight_layout()
    return fig
