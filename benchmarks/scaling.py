"""Cost per simulated second against N, per series: log-log fit (the exponent) and the scaling plot."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

Record = dict[str, Any]
MIN_POINTS = 3
FIT_FROM_N = 50  # below this, fixed per-run and per-event costs hide the growth with N
SCALE_FROM_N = 1000  # issue 19's exponent: over N = 1000..10,000


def series(records: list[Record]) -> dict[str, list[tuple[int, float]]]:
    """(N, CPU-s per sim-s) per ``scenario / fidelity``, for every series measured at 3 or more N."""
    out: dict[str, list[tuple[int, float]]] = {}
    for r in records:
        if "skipped" in r or not r.get("N") or not r.get("sim_s") or not r.get("cpu_s"):
            continue
        tree = f" ({r['against']})" if "against" in r else ""
        out.setdefault(f"{r['scenario']} / {r['fidelity']}{tree}", []).append((int(r["N"]), r["cpu_s"] / r["sim_s"]))
    return {k: sorted(v) for k, v in out.items() if len({n for n, _ in v}) >= MIN_POINTS}


def exponent(points: list[tuple[int, float]], from_n: int = 0) -> float | None:
    """Least-squares slope of log(cost) on log(N) over the points with N >= ``from_n``; None if < 2 points."""
    pts = [(n, c) for n, c in points if n >= from_n]
    if len({n for n, _ in pts}) < 2:
        return None
    x, y = np.log([n for n, _ in pts]), np.log([c for _, c in pts])
    return float(np.polyfit(x, y, 1)[0])


def exponent_lines(records: list[Record]) -> list[str]:
    """One printed line per series: the fitted exponent over all N and over N >= FIT_FROM_N."""
    lines = []
    for name, pts in series(records).items():
        ns = [n for n, _ in pts]
        tail = exponent(pts, FIT_FROM_N)
        tail_txt = f", {tail:.2f} over N >= {FIT_FROM_N}" if tail is not None else ""
        scale = exponent(pts, SCALE_FROM_N)
        tail_txt += f", {scale:.2f} over N >= {SCALE_FROM_N}" if scale is not None else ""
        fit = f"N^{exponent(pts):.2f} over N = {min(ns)}..{max(ns)}"
        lines.append(f"Scaling {name}: CPU-s per sim-s ~ {fit}{tail_txt}.")
    return lines


def plot(records: list[Record], path: Path) -> Path | None:
    """Write the log-log plot of every series to ``path`` (PNG); None if there is nothing to plot."""
    data = series(records)
    if not data:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5))
    for name, pts in data.items():
        n, c = zip(*pts)
        ax.loglog(n, c, "o-", label=f"{name} (N^{exponent(pts):.2f})")
    ax.loglog([10, 1000], [1e-2, 1.0], ":", color="grey", label="slope 1")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.text(ax.get_xlim()[0], 1.0, " real time", va="bottom", fontsize=8)
    ax.set_xlabel("drones N")
    ax.set_ylabel("CPU seconds per simulated second")
    ax.set_title("cosim cost against swarm size")
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
