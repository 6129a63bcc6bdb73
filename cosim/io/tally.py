"""The recorder's per-cell work on a block of frames, compiled: outcome counts and link keys.

Frames arrive as CSR cells (:class:`~cosim.radio.base.FrameBlock`): frame ``f`` lists
``receivers[row_ptr[f]:row_ptr[f + 1]]`` with their ``codes``, each receiver at most
once; every agent it does not list is BELOW_SENSITIVITY. Each kernel reads every cell
once and allocates nothing, so a block costs a few ns per cell whether its frames reach
a few receivers (a range-limited swarm) or all of them (one collision domain). Without
numba (or with ``NUMBA_DISABLE_JIT``) the same source runs as Python.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cosim.core.jit import jit
from cosim.radio.outcomes import Outcome

Int64Array = NDArray[np.int64]
_BELOW, _DELIVERED = int(Outcome.BELOW_SENSITIVITY), int(Outcome.DELIVERED)


@jit
def count_cells(row_ptr: Int64Array, receivers: NDArray[np.int32], codes: NDArray[np.int8], per_frame: Int64Array,
                per_agent: Int64Array) -> int:
    """Add the block's outcomes to ``per_frame`` (k, n_codes) and ``per_agent`` (n_agents, n_codes), unlisted as BELOW.

    Returns -1, or the first frame with a code outside ``0..n_codes - 1`` (counted up to it).
    ``receivers`` must be agent indices.
    """
    k, n_codes, n = row_ptr.shape[0] - 1, per_frame.shape[1], per_agent.shape[0]
    for a in range(n):
        per_agent[a, _BELOW] += k
    for f in range(k):
        per_frame[f, _BELOW] += n - (row_ptr[f + 1] - row_ptr[f])
        for j in range(row_ptr[f], row_ptr[f + 1]):
            c, r = codes[j], receivers[j]
            if c < 0 or c >= n_codes:
                return f
            per_frame[f, c] += 1
            per_agent[r, c] += 1
            per_agent[r, _BELOW] -= 1
    return -1


@jit
def link_keys(row_ptr: Int64Array, receivers: NDArray[np.int32], codes: NDArray[np.int8], sender: NDArray[np.int32],
              window: Int64Array, w: int, n: int, counted: NDArray[np.bool_], fold: bool, keys: Int64Array,
              delivered: Int64Array) -> tuple[int, int]:
    """The counted cells (``counted[code]``) of the frames in window ``w`` as keys ``sender * n + receiver``.

    ``window``: each frame's window, shape (k,). Writes the keys into ``keys`` and those of the
    DELIVERED cells into ``delivered`` (room for every cell); returns how many of each. With
    ``fold``, ``keys`` and ``delivered`` are dense counts, shape (n * n,): one is added at each
    key (each delivered key) instead, and (0, 0) returned.
    """
    m = md = 0
    for f in range(row_ptr.shape[0] - 1):
        if window[f] != w:
            continue
        base = np.int64(sender[f]) * n
        for j in range(row_ptr[f], row_ptr[f + 1]):
            c = codes[j]
            if not counted[c]:
                continue
            key = base + receivers[j]
            if fold:
                keys[key] += 1
                delivered[key] += 1 if c == _DELIVERED else 0
                continue
            keys[m] = key
            m += 1
            if c == _DELIVERED:
                delivered[md] = key
                md += 1
    return m, md
