"""Named, order-independent random streams under one root seed.

Each component asks for its stream by name (and optional indices); the key is
a CRC32 of the name, so adding a component never shifts another's numbers.
"""

from __future__ import annotations

import zlib

import numpy as np


def new_entropy() -> int:
    """Fresh root entropy for a run that was given no seed (record it!)."""
    return int(np.random.SeedSequence().entropy)


def stream(entropy: int, name: str, *index: int, run_key: tuple[int, ...] = ()) -> np.random.Generator:
    """Independent generator for component ``name`` under root ``entropy``.

    Parameters
    ----------
    entropy : root seed of the run (any non-negative int).
    name : component name, e.g. ``"radio.loss"``.
    index : optional further keys, e.g. an agent index.
    run_key : sweep indices, so each sweep run gets its own tree.
    """
    if entropy < 0:
        raise ValueError(f"entropy must be non-negative, got {entropy}")
    key = (*run_key, zlib.crc32(name.encode()), *index)
    return np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=key))


class UniformBlocks:
    """U[0, 1) draws from one generator per index, taken ``block_size`` at a time.

    ``Generator.random(k)`` yields the same doubles as ``k`` calls of
    ``random()``, and ``uniform(0, x)`` is ``0 + x * random()``, so
    ``x * blocks.next(i)`` equals ``rngs[i].uniform(0, x)`` bit for bit, at a
    fraction of the cost of one generator call per draw.
    """

    def __init__(self, rngs: list[np.random.Generator], block_size: int = 256) -> None:
        if block_size < 1:
            raise ValueError(f"block_size must be >= 1, got {block_size}")
        self._rngs, self._size = rngs, block_size
        self._blocks: list[list[float]] = [[] for _ in rngs]
        self._next = [0] * len(rngs)

    def next(self, i: int) -> float:
        """The next U[0, 1) draw of generator ``i``."""
        k = self._next[i]
        if k == len(self._blocks[i]):
            self._blocks[i], k = self._rngs[i].random(self._size).tolist(), 0
        self._next[i] = k + 1
        return self._blocks[i][k]
