"""Order parameters of the reference models against time: the pulse-coupled phase spread, O'Keeffe's S+-."""

from __future__ import annotations

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.lines import Line2D

from cosim.analysis.metrics import order_parameter
from cosim.analysis.order import phase_spread, phase_wave_order
from cosim.plotting.style import TIME_LABEL, TWO_PI, flying

SPREAD_FLOOR_CYCLES = 1e-9
"""Spreads below this (identical phases up to rounding) are drawn at it, so a log axis shows them."""


def plot_phase_spread(ax: Axes, ds: xr.Dataset, *, label: str = "spread", colour: str = "black",
                      floor: float = SPREAD_FLOOR_CYCLES) -> list[Line2D]:
    """Shortest arc holding every flying agent's phase, in cycles, on a log axis.

    0 means identical phases; a pulse-coupled swarm synchronised to within a
    delay ``tau`` stays below ``f tau`` cycles.

    Parameters
    ----------
    ax : the axes to draw on.
    ds : result root with ``phase`` rad and ``status``.
    label, colour : of the line (several runs can share one axes).
    floor : spreads below this many cycles are drawn at it (log scale), > 0.

    Returns
    -------
    The spread line.
    """
    if not floor > 0:
        raise ValueError(f"floor must be a positive number of cycles, got {floor}")
    spread = phase_spread(ds["phase"].values, flying(ds)) / TWO_PI
    lines = ax.plot(ds["time"].values, np.maximum(spread, floor), color=colour, lw=1.2, label=label)
    ax.set_yscale("log")
    ax.set_ylim(floor / 2, 1.0)
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel("phase spread [cycle]")
    return lines


def plot_phase_wave_order(ax: Axes, ds: xr.Dataset) -> list[Line2D]:
    """O'Keeffe's ``S+``, ``S-`` and the phase order ``Z`` of the flying agents against time.

    Parameters
    ----------
    ax : the axes to draw on.
    ds : result root with ``position`` m, ``phase`` rad and ``status``.

    Returns
    -------
    The lines S+, S- and Z, in that order.
    """
    present = flying(ds)
    t = ds["time"].values
    w_plus, w_minus = phase_wave_order(ds["position"].values, ds["phase"].values, present)
    lines = ax.plot(t, np.abs(w_plus), color="tab:red", lw=1.2, label="S+")
    lines += ax.plot(t, np.abs(w_minus), color="tab:blue", lw=1.2, ls="--", label="S−")
    lines += ax.plot(t, order_parameter(ds["phase"].values, present), color="0.4", lw=1.0, ls=":", label="Z")
    ax.set_ylim(0.0, 1.05)
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel("order parameter [1]")
    return lines
