"""Report tool, the figure side: JointState fields and drift against simulated time.

Figures are built with ``matplotlib.figure.Figure`` (Agg canvas, no pyplot state).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from robot_impedance.experiments.report_data import FIELDS, SIM_TIME_LABEL, UNITS, _first_valid
from robot_impedance.io import bag


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------

def has_data(series: bag.JointStateSeries, field: str) -> bool:
    """Whether any sample carries a value of ``field``."""
    values = getattr(series, field)
    return bool(values.size) and bool(np.isfinite(values).any())


def plot_field(ax: Axes, series: bag.JointStateSeries, field: str, *,
               joints: Sequence[str] | None = None) -> None:
    """Draw one field (position/velocity/effort) of the given joints vs simulated
    time (header stamps) on ``ax``."""
    if field not in FIELDS:
        raise ValueError(f'field must be one of {FIELDS}, got {field!r}')
    t = series.sim_seconds()
    values = getattr(series, field)
    for name in joints or series.names:
        ax.plot(t, values[:, series.column(name)], label=name, linewidth=0.9)
    ax.set_ylabel(f'{field} [{UNITS[field]}]')
    ax.grid(True, alpha=0.3)


def plot_drift(ax: Axes, series: bag.JointStateSeries) -> None:
    """Draw q_j(t) - q_j(t0) of every joint vs simulated time on ``ax``."""
    t = series.sim_seconds()
    drift = series.position - _first_valid(series.position)
    for j, name in enumerate(series.names):
        ax.plot(t, drift[:, j], label=name, linewidth=0.9)
    ax.set_ylabel(f'q - q(0) [{UNITS["position"]}]')
    ax.set_xlabel(SIM_TIME_LABEL)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize='small', ncol=2)


def joint_grid_figure(series: bag.JointStateSeries, *, title: str = '',
                      fields: Sequence[str] | None = None) -> Figure:
    """One row per joint, one column per field (default: each field the series
    carries), shared simulated-time axis."""
    fields = [f for f in FIELDS if has_data(series, f)] if fields is None else list(fields)
    if not fields:
        raise ValueError('no field with data to plot')
    n_rows, n_cols = max(len(series.names), 1), len(fields)
    height = 1.6 * n_rows + 0.9
    fig = Figure(figsize=(4.2 * n_cols, height))
    FigureCanvasAgg(fig)
    # fixed margins: a layout engine costs seconds on a 7 x 3 grid
    fig.subplots_adjust(left=0.09, right=0.99, bottom=0.5 / height, top=1 - 0.75 / height,
                        hspace=0.15, wspace=0.28)
    axes = fig.subplots(n_rows, n_cols, sharex=True, squeeze=False)
    for r, name in enumerate(series.names):
        for c, field in enumerate(fields):
            ax = axes[r, c]
            plot_field(ax, series, field, joints=[name])
            ax.set_ylabel(f'{name}\n[{UNITS[field]}]' if c == 0 else f'[{UNITS[field]}]',
                          fontsize='small')
            if r == 0:
                ax.set_title(field)
    for ax in axes[-1]:
        ax.set_xlabel(SIM_TIME_LABEL)
    if title:
        fig.suptitle(title, y=1 - 0.12 / height, va='top')
    return fig


def drift_figure(series: bag.JointStateSeries, *, title: str = '') -> Figure:
    if not has_data(series, 'position'):
        raise ValueError('no positions: no drift to plot')
    fig = Figure(figsize=(8, 4), layout='constrained')
    FigureCanvasAgg(fig)
    plot_drift(fig.subplots(), series)
    if title:
        fig.suptitle(title)
    return fig


def save_figure(fig: Figure, path: str | os.PathLike[str], *, dpi: int = 110) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
