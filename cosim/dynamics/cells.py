"""Near neighbours in the plane by square cells: who can be within a distance of whom, in O(n).

:func:`sort_into_cells` files the used points by the square cell they fall in (a counting
sort, stable: each cell lists its points in ascending index); :func:`neighbours` lists every
used point of the 3 x 3 cells around a point's own, and :func:`ascending` sorts what a caller
keeps of them where the order of a sum must not depend on the cells. Any used point
closer to it than the cell side along both axes is among them, and any point not among
them is at least one cell side away along one axis. The pair loops of the quadrotor step
(:func:`cosim.dynamics.quadrotor_kernel.pairs`) and the Lighthouse occlusion test
(:func:`cosim.estimation.kernels.visible`) use it to look only at the points near each one.
"""

from __future__ import annotations

import math

import numpy as np

from cosim.core.jit import jit
from cosim.core.state import BoolArray, FloatArray

CELLS_PER_POINT = 4  # the cell side grows until the used points' bounding box holds at most this many cells per point
Grid = tuple[float, float, float, int, int, np.ndarray, np.ndarray, np.ndarray]
"""(x0, y0, side, nx, ny, cell (n,), order (k,), start (nx ny + 1,)): see :func:`sort_into_cells`."""


@jit
def sort_into_cells(x: FloatArray, y: FloatArray, use: BoolArray, side_min: float) -> Grid:
    """The used points (``use`` (n,)) at ``x``, ``y`` (n,), m, in square cells of side at least ``side_min``, m.

    Returns ``(x0, y0, side, nx, ny, cell, order, start)``: the cells tile the used points'
    bounding box from its corner ``(x0, y0)``, ``nx`` by ``ny`` of them (at most about
    ``CELLS_PER_POINT`` per used point: the side grows beyond ``side_min`` if needed);
    ``cell[i]`` is point i's cell (``cx + nx cy``; -1 if not used); the points of cell c are
    ``order[start[c]:start[c + 1]]``, in ascending index.
    """
    n = x.shape[0]
    k = 0
    x0, y0, x1, y1 = math.inf, math.inf, -math.inf, -math.inf
    for i in range(n):
        if use[i]:
            k += 1
            x0, x1 = min(x0, x[i]), max(x1, x[i])
            y0, y1 = min(y0, y[i]), max(y1, y[i])
    side = max(side_min, 1e-9)
    if k:
        side = max(side, math.sqrt((x1 - x0) * (y1 - y0) / (CELLS_PER_POINT * k)), (x1 - x0 + y1 - y0) / (4.0 * k))
    nx = int((x1 - x0) / side) + 1 if k else 1
    ny = int((y1 - y0) / side) + 1 if k else 1
    cell = np.full(n, -1, dtype=np.int64)
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(n):
        if use[i]:
            cx = min(int((x[i] - x0) / side), nx - 1)
            cy = min(int((y[i] - y0) / side), ny - 1)
            cell[i] = cx + nx * cy
            start[cell[i] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    order = np.empty(k, dtype=np.int64)
    fill = start[:-1].copy()
    for i in range(n):
        if cell[i] >= 0:
            order[fill[cell[i]]] = i
            fill[cell[i]] += 1
    return x0, y0, side, nx, ny, cell, order, start


@jit
def neighbours(i: int, grid: Grid, out: np.ndarray) -> int:
    """The used points other than ``i`` in the 3 x 3 cells around used point ``i``'s, into ``out`` (n,) int64.

    Returns how many; cell by cell, each cell's in ascending index (:func:`ascending` sorts a selection).
    """
    _, _, _, nx, ny, cell, order, start = grid
    cx, cy = cell[i] % nx, cell[i] // nx
    k = 0
    for gy in range(max(cy - 1, 0), min(cy + 2, ny)):
        for gx in range(max(cx - 1, 0), min(cx + 2, nx)):
            c = gx + nx * gy
            for at in range(start[c], start[c + 1]):
                if order[at] != i:
                    out[k] = order[at]
                    k += 1
    return k


@jit
def ascending(a: np.ndarray, k: int) -> None:
    """Sort ``a[:k]`` in place, ascending (insertion sort: for the few points a caller kept of its neighbours)."""
    for at in range(1, k):
        v = a[at]
        hole = at
        while hole > 0 and a[hole - 1] > v:
            a[hole] = a[hole - 1]
            hole -= 1
        a[hole] = v
