"""Spatial culling: which agents can be within range of a sender, from a k-d tree rebuilt as they move.

The tree is built on the positions of one moment, with the candidates of a
sender those within ``range_m + 2 margin_m`` then. While no agent has moved
more than ``margin_m`` from where it was at the build, no pair has closed in
by more than ``2 margin_m``, so every agent within ``range_m`` now is a
candidate: the exact range test on the candidates alone gives the same answer
as on everyone. The first position version that breaks the bound rebuilds the
tree. Drones move slowly against radio ranges, so rebuilds are rare.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosim.config.models import Culling
from cosim.core.state import FloatArray

IntArray = NDArray[np.intp]

AUTO_MIN_AGENTS = 1000
"""``culling = "auto"`` culls from this many agents on, when the swarm is wider than twice the range.

Measured on the per-event path (radio-only, fixed density, drones creeping, loaded 2-vCPU host):
a frame costs ~40-55 us either way at N = 1000 and 3000 (the per-frame Python and the dense (n,)
outcome vector dominate, not the range test), 136 us culled against 158 us dense at N = 10000;
the compiled medium (World, kinematic) gave 1.89 vs 2.00 CPU-s at N = 1000 (3 s simulated) and
0.93 vs 0.88 at N = 300. With the swarm radio loop (World, range_limited_n100 at fixed density,
6 s, best of 5, load ~2.5), where the unculled range test is most of what is left per frame:
0.456 vs 0.623 CPU-s at N = 1000, 0.093 vs 0.111 at N = 300, and at N = 100 the tree costs more
than it saves (0.023 vs 0.014, 3 s).
"""


def use_culling(mode: Culling, position: FloatArray, range_m: float) -> bool:
    """Whether to cull: always ("on"), never ("off"), or for large, wide swarms ("auto")."""
    if mode != Culling.AUTO:
        return mode == Culling.ON
    if len(position) < AUTO_MIN_AGENTS:
        return False
    extent = float(np.max(np.ptp(position, axis=0)))
    return extent > 2.0 * range_m


class Neighbours:
    """Candidate receivers per sender, valid while every agent stays within ``margin_m`` of its build position.

    Parameters
    ----------
    range_m : largest distance at which anything is heard, m (>= 0).
    margin_m : how far agents may move before the tree is rebuilt, m (> 0).
    """

    def __init__(self, range_m: float, margin_m: float) -> None:
        if not range_m >= 0 or not margin_m > 0:
            raise ValueError(f"need range_m >= 0 and margin_m > 0, got {range_m!r}, {margin_m!r}")
        self._radius = range_m + 2.0 * margin_m
        self._margin2 = margin_m * margin_m
        self._built: FloatArray | None = None
        self._tree: Any = None  # a scipy.spatial.cKDTree once built
        self._cache: dict[int, IntArray] = {}
        self._table: tuple[IntArray, IntArray] | None = None
        self.n_builds = 0

    def stale(self, position: FloatArray) -> bool:
        """Whether :meth:`refresh` at ``position`` would rebuild the tree (an agent left its margin)."""
        built = self._built
        if built is None:
            return True
        d = position - built
        return float(np.max(np.einsum("ij,ij->i", d, d))) > self._margin2

    def refresh(self, position: FloatArray) -> None:
        """Call after the positions changed: rebuild if any agent left its margin."""
        if not self.stale(position):
            return
        self._built = position.copy()
        from scipy.spatial import cKDTree  # here: ~0.4 s to import, and most runs never cull

        self._tree = cKDTree(self._built)
        self._cache.clear()
        self._table = None
        self.n_builds += 1

    def candidates(self, sender: int) -> IntArray:
        """Sorted agent indices (the sender included) that may be in range of ``sender``."""
        got = self._cache.get(sender)
        if got is None:
            assert self._tree is not None and self._built is not None, "refresh() first"
            got = np.sort(np.asarray(self._tree.query_ball_point(self._built[sender], self._radius), dtype=np.intp))
            self._cache[sender] = got
        return got

    def table(self) -> tuple[IntArray, IntArray]:
        """Every agent's :meth:`candidates` as CSR: those of ``i`` are ``indices[indptr[i]:indptr[i + 1]]``."""
        if self._table is None:
            assert self._tree is not None and self._built is not None, "refresh() first"
            lists = self._tree.query_ball_point(self._built, self._radius, return_sorted=True)
            indptr = np.zeros(len(lists) + 1, dtype=np.intp)
            np.cumsum([len(c) for c in lists], out=indptr[1:])
            indices = np.fromiter((j for c in lists for j in c), dtype=np.intp, count=int(indptr[-1]))
            self._table = indptr, indices
        return self._table
