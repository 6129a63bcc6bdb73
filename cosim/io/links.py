"""The link table of a result file: who heard whom, per time window, without the outcome matrix.

For every window of ``link_window_s`` (frames assigned by ``tx_start``) and
every directed link ``sender -> receiver`` that carried at least one frame
above sensitivity to a listening receiver (:data:`~cosim.radio.outcomes.HEARD`),
one row in the ``radio`` group along dimension ``link``: ``link_window``,
``link_sender``, ``link_receiver``, ``link_heard`` (such frames) and
``link_delivered`` (of which delivered); the row ``sender -> sender`` counts the
frames the agent sent in the window, so that agents nobody heard still appear.
A (window, sender, receiver) may
appear in more than one row if its window was flushed early; readers sum them.

Closed windows are written a whole chunk (:data:`CHUNK_ROWS` rows) at a time
and the remaining rows when the run ends. Appending to a chunk already on disk
would make HDF5 read, recompress and move it (the chunk cache is off), and the
space it leaves behind is tracked in memory: in the N = 50 soak that was the
largest part of the heap's growth once the metadata cache was bounded. So a
SIGKILLed run's file lacks up to ``CHUNK_ROWS - 1`` rows of its last windows
(the last written one possibly cut short); a stopped or failed run writes them.

The table is what the who-hears-whom graphs of a range-limited swarm need
when the outcome matrix is too big to keep (N = 1000 at 10 Hz: 6e8 cells per
minute, but ~1e4 links per window): rows exist only for links that carried a
frame in the window. Its size is bounded by ``record.link_table_max_rows``: once
a window would pass it (a large swarm in one collision domain hears on every
pair), no further windows are counted or written, the group attribute
``link_table`` says ``truncated before window ...`` and a warning says so. Frames arrive as CSR cells
(:class:`~cosim.radio.base.FrameBlock`), so a window costs its heard cells, not ``n^2``.
"""

from __future__ import annotations

import math
import warnings

import h5py
import numpy as np
from numpy.typing import NDArray

from cosim.io import tally
from cosim.io.layout import CHECKSUM, append, var_maker
from cosim.radio.outcomes import HEARD, Cells, Outcome

DENSE_MAX_AGENTS = 4096
"""Largest swarm whose open windows fold into dense (n, n) counts (8 n^2 bytes each)."""
CHUNK_ROWS = 4096
_DELIVERED = int(Outcome.DELIVERED)
_COUNTED = np.zeros(len(Outcome), dtype=bool)
_COUNTED[[*HEARD, Outcome.SENDER]] = True
"""Codes of a cell that make a row: heard (the link exists) or sent (the sender's own cell counts one frame sent)."""


class LinkLog:
    """Accumulates frame blocks into per-window link counts and appends closed windows.

    Parameters
    ----------
    g : the ``radio`` group.
    n_agents : number of agents.
    window_s : window length, s (> 0).
    max_rows : most rows ever written.
    """

    def __init__(self, g: h5py.Group, n_agents: int, window_s: float, max_rows: int) -> None:
        if not window_s > 0 or max_rows < 0:
            raise ValueError(f"need link_window_s > 0 and max_link_rows >= 0, got {window_s!r}, {max_rows!r}")
        self._n, self._window_s, self._max_rows = n_agents, window_s, max_rows
        self._g = g
        g.attrs["link_table"] = "complete"
        g.attrs["link_window_s"] = window_s
        self._open: dict[int, _Window] = {}
        self.written = self.counted = 0  # rows on disk; rows of closed windows (on disk or in the tail)
        self._tail: list[NDArray[np.int64]] = []  # window, sender, receiver, heard, delivered: rows not yet written
        scale = g.create_dataset("link", shape=(0,), maxshape=(None,), dtype="i8", chunks=(CHUNK_ROWS,),
                                 **CHECKSUM)
        scale.make_scale("link")
        var = var_maker(g, scale, CHUNK_ROWS)
        self._dsets = [
            var("link_window", "i4", None, f"window index: tx_start in [k, k + 1) x {window_s} s"),
            var("link_sender", "i4", None, "sending agent, as an index into agent", index_of="agent"),
            var("link_receiver", "i4", None, "receiving agent, as an index into agent", index_of="agent"),
            var("link_heard", "i4", "1", "frames above sensitivity at a listening receiver"),
            var("link_delivered", "i4", "1", "frames delivered"),
        ]

    def add(self, tx_start: NDArray[np.float64], sender: NDArray[np.int32], cells: Cells) -> None:
        """Count one block of frames and write the windows it closes.

        Parameters
        ----------
        tx_start, sender : shape (k,), of the block's frames.
        cells : their outcomes as CSR ``(row_ptr, receivers, codes)`` (:class:`cosim.radio.base.FrameBlock`).
        """
        if self._max_rows < 0 or not len(sender):
            return
        row_ptr, receivers, codes = cells
        window = np.floor(tx_start / self._window_s).astype(np.int64)
        # windows from the block's frames, not its cells: at scale a block lies in one or two windows
        for w in np.unique(window).tolist():
            win = self._window(w)
            if win.dense is not None:  # a collision domain: counted in place
                tally.link_keys(row_ptr, receivers, codes, sender, window, w, self._n, _COUNTED, True, *win.dense)
                continue
            keys, delivered = np.empty(int(row_ptr[-1]), dtype=np.int64), np.empty(int(row_ptr[-1]), dtype=np.int64)
            m, md = tally.link_keys(row_ptr, receivers, codes, sender, window, w, self._n, _COUNTED, False, keys,
                                    delivered)
            win.add(keys[:m], delivered[:md])
        # frames end in order and last at most milliseconds: a window two behind the oldest is complete
        self.close(before=int(window.min()) - 1)

    def _window(self, w: int) -> _Window:
        if w not in self._open:
            self._open[w] = _Window(self._n)
        return self._open[w]

    def close(self, before: float = math.inf) -> None:
        """Close the windows with index below ``before`` and write their whole chunks; all rows by default."""
        blocks: list[list[NDArray[np.int64]]] = [self._tail] if self._tail else []
        rows = self.counted
        for w in sorted(k for k in self._open if k < before):
            idx, heard, delivered = self._open.pop(w).rows()
            if self._max_rows < 0 or rows + idx.size > self._max_rows:
                if self._max_rows >= 0:
                    self._g.attrs["link_table"] = f"truncated before window {w}"
                    warnings.warn(f"link table: window {w} ({w * self._window_s:g} s) would pass "
                                  f"record.link_table_max_rows = {self._max_rows}; it and every later window are "
                                  "left out (raise the key to keep them)", stacklevel=2)
                self._max_rows = -1  # nothing more, not even a smaller later window
                continue
            sender, receiver = np.divmod(idx, self._n)
            blocks.append([np.full(idx.size, w), sender, receiver, heard, delivered])
            rows += idx.size
        self.counted = rows
        self._tail = [np.concatenate(c) for c in zip(*blocks)] if blocks else []
        n0 = self.written
        end = rows if before == math.inf else n0 + (rows - n0) // CHUNK_ROWS * CHUNK_ROWS
        if end > n0:  # one resize + write per dataset: h5py's cost is per call, not per row
            k = end - n0
            append([(self._g["link"], np.arange(n0, end)), *zip(self._dsets, (c[:k] for c in self._tail))], n0)
            self._tail = [c[k:] for c in self._tail] if end < rows else []
            self.written = end



class _Window:
    """Counts of one open window: key lists (sender * n + receiver), folded into dense (n * n) counts once many.

    Only swarms of at most :data:`DENSE_MAX_AGENTS` fold (a collision domain hears on every pair);
    larger ones keep the keys until the window closes. Once folded (:attr:`dense`), the caller counts
    into the dense counts itself.
    """

    def __init__(self, n: int) -> None:
        self._n, self._size = n, n * n
        self._keys: list[tuple[NDArray[np.int64], NDArray[np.int64]]] = []
        self._pending = 0
        self.dense: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None
        """Heard and delivered counts, shape (n * n,), once folded."""

    def add(self, heard: NDArray[np.int64], delivered: NDArray[np.int64]) -> None:
        """Count the heard and the delivered cells given by their keys."""
        self._keys.append((heard, delivered))
        self._pending += heard.size
        if (self._pending > self._size // 4 or self.dense is not None) and self._n <= DENSE_MAX_AGENTS:
            self.dense = self._dense_counts()
            self._keys, self._pending = [], 0

    def _dense_counts(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Dense heard and delivered counts of the keys so far, shape (n * n,)."""
        heard, delivered = self._concatenated()
        heard, delivered = np.bincount(heard, minlength=self._size), np.bincount(delivered, minlength=self._size)
        if self.dense is not None:
            heard += self.dense[0]
            delivered += self.dense[1]
        return heard, delivered

    def _concatenated(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        empty = [np.zeros(0, np.int64)]
        return np.concatenate([h for h, _ in self._keys] or empty), np.concatenate([d for _, d in self._keys] or empty)

    def rows(self) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """The keys heard at least once, ascending, with their heard and delivered counts."""
        if self.dense is not None:
            heard, delivered = self.dense
            keys = np.flatnonzero(heard)
            return keys, heard[keys], delivered[keys]
        heard_keys, delivered_keys = self._concatenated()
        keys, heard_counts = np.unique(heard_keys, return_counts=True)
        delivered_counts = np.zeros(len(keys), dtype=np.int64)
        got, n_got = np.unique(delivered_keys, return_counts=True)
        delivered_counts[np.searchsorted(keys, got)] = n_got
        return keys, heard_counts.astype(np.int64), delivered_counts
