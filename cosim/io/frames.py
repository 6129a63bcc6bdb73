"""The ``radio`` group of a result file: one row per frame, outcome counts, the matrix and the link table.

:class:`FrameLog` buffers frames (one at a time or in blocks), validates them,
and appends a block at a time; it is used only by
:class:`cosim.io.recorder.Recorder`. The generic layout helpers are in
:mod:`cosim.io.layout`, the link table in :mod:`cosim.io.links`.
"""

from __future__ import annotations

from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

from cosim.io import tally
from cosim.io.layout import (
    CHECKSUM,
    COUNTED,
    MAX_PAYLOAD,
    LinkSpec,
    append,
    make_scale,
    make_var,
    set_attrs,
    str_array,
    var_maker,
)
from cosim.io.links import LinkLog
from cosim.radio.outcomes import FLAG_MEANINGS, N_OUTCOMES, Cells, Outcome, dense_outcomes, sparse_outcomes

BELOW = int(Outcome.BELOW_SENSITIVITY)


AGENTS_PER_CHUNK_WRITTEN = 500
MAX_CHUNKS_PER_WRITE = 16
CELLS_PER_FRAME = 64
"""Outcome cells buffered per frame to begin with (the buffer doubles when a block needs more)."""


def chunks_per_write(n_agents: int) -> int:
    """Chunks of frames buffered per write: 1 up to 999 agents, then one more per 500, at most 16.

    A write costs a fixed ~0.1 ms of h5py and HDF5 calls per dataset (13 of them), and
    frames come ~10 per agent per second: a large swarm writes several chunks per call.
    """
    return min(MAX_CHUNKS_PER_WRITE, max(1, n_agents // AGENTS_PER_CHUNK_WRITTEN))


class FrameLog:
    """Buffers and datasets of the ``radio`` group, one row per frame.

    Outcomes are buffered as CSR cells (the receivers whose code is not
    BELOW_SENSITIVITY, :class:`cosim.radio.base.FrameBlock`) and counted per
    block, not per frame (:func:`count_outcomes`), so a frame costs its listed
    cells, not the swarm's size; the matrix, if stored, is made from them.
    """

    def __init__(
        self, f: h5py.File, agent_ids: tuple[str, ...], store_matrix: bool, rows: int, links: LinkSpec
    ) -> None:
        g = f.create_group("radio", track_order=True)
        n = len(agent_ids)
        g.attrs["outcome_matrix"] = "full" if store_matrix else "omitted"
        self.frame = make_scale(g, "frame", dtype="i8", unlimited=True, chunk=rows)
        self.frame.attrs["long_name"] = "frame index, in order of logging (transmission end)"
        agent = make_scale(g, "agent", str_array(agent_ids))
        # the scale cannot be called "outcome": that name is the matrix's
        code = make_scale(g, "outcome_code", str_array([o.name.lower() for o in Outcome]))
        code.attrs["long_name"] = "outcome; label i stands for Outcome code i"
        self.row_shape = (n,)
        self.rows = rows * chunks_per_write(n)
        self.k = self.written = 0
        self.start, self.end = np.empty(self.rows), np.empty(self.rows)
        self.sender = np.empty(self.rows, dtype="i4")
        self.payload = np.empty(self.rows, dtype="i2")
        self.ptr = np.zeros(self.rows + 1, dtype=np.int64)  # CSR row pointers of the buffered frames
        cells = self.rows * min(n, CELLS_PER_FRAME)  # a frame lists each agent at most once: never grows if n <= that
        self.cell_r = np.empty(cells, dtype=np.int32)
        self.cell_c = np.empty(cells, dtype=np.int8)
        self.totals = np.zeros((n, N_OUTCOMES), dtype="i8")
        self.dsets = _frame_vars(g, self.frame, rows)
        self.matrix = _outcome_matrix(g, self.frame, agent, rows) if store_matrix else None
        self.totals_dset = g.create_dataset("agent_outcome_counts", data=self.totals, chunks=self.totals.shape,
                                            **CHECKSUM)
        self.totals_dset.dims[0].attach_scale(agent)
        self.totals_dset.dims[1].attach_scale(code)
        long_name = "frames per receiving agent and outcome (written when the run ends)"
        set_attrs(self.totals_dset, {"units": "1", "long_name": long_name})
        self.links = LinkLog(g, n, links.window_s, links.max_rows)

    def bad_frame(self, tx_start: Any, tx_end: Any, sender: Any, payload_bytes: Any) -> None:
        """Raise the ValueError for a frame whose scalars are out of range."""
        tx_start, tx_end, sender, payload_bytes = (_py(x) for x in (tx_start, tx_end, sender, payload_bytes))
        raise ValueError(
            f"bad frame: need tx_start <= tx_end, 0 <= sender < {self.row_shape[0]}, "
            f"0 <= payload_bytes <= {MAX_PAYLOAD}; got tx_start={tx_start!r}, tx_end={tx_end!r}, "
            f"sender={sender!r}, payload_bytes={payload_bytes!r}"
        )

    def bad_outcomes(self, outcomes: NDArray[Any], shape: tuple[int, ...] | None = None) -> None:
        """Raise the ValueError for outcomes of the wrong shape (``row_shape`` by default) or dtype."""
        shape = self.row_shape if shape is None else shape
        raise ValueError(
            f"outcomes must have shape {shape} and an integer dtype, got {outcomes.shape} {outcomes.dtype}"
        )

    def check_block(
        self, tx_start: NDArray[np.float64], tx_end: NDArray[np.float64], sender: NDArray[np.integer],
        payload_bytes: NDArray[np.integer], outcomes: NDArray[np.integer] | Cells,
    ) -> Cells:
        """Validate ``k`` frames at once; their outcomes as CSR cells.

        ``outcomes``: shape (k, n_agents), or CSR cells. Raises what :meth:`bad_frame` /
        :meth:`bad_outcomes` raise for the first bad one.
        """
        k = len(sender)
        columns = (tx_start, tx_end, sender, payload_bytes)
        if any(np.shape(c) != (k,) for c in columns):
            shapes = [np.shape(c) for c in columns]
            raise ValueError(f"tx_start, tx_end, sender, payload_bytes must all have shape ({k},), got {shapes}")
        if np.asarray(sender).dtype.kind not in "iu" or np.asarray(payload_bytes).dtype.kind not in "iu":
            raise ValueError("sender and payload_bytes must be integer arrays, "
                             f"got {sender.dtype}, {payload_bytes.dtype}")
        good = (tx_end >= tx_start) & (sender >= 0) & (sender < self.row_shape[0])
        good &= (payload_bytes >= 0) & (payload_bytes <= MAX_PAYLOAD)
        if not good.all():
            r = int(np.argmin(good))
            self.bad_frame(tx_start[r], tx_end[r], sender[r], payload_bytes[r])
        if isinstance(outcomes, tuple):
            return self.check_cells(k, outcomes)
        if outcomes.shape != (k, *self.row_shape) or outcomes.dtype.kind not in "iu":
            self.bad_outcomes(outcomes, (k, *self.row_shape))
        return sparse_outcomes(outcomes)

    def check_cells(self, k: int, cells: Cells) -> Cells:
        """Validate the CSR cells of ``k`` frames (codes are checked when written); return them."""
        row_ptr, receivers, codes = cells
        if (np.shape(row_ptr) != (k + 1,) or row_ptr[0] != 0 or np.any(np.diff(row_ptr) < 0)
                or np.shape(receivers) != (row_ptr[k],) or np.shape(codes) != (row_ptr[k],)):
            raise ValueError(f"outcome cells of {k} frames need row_ptr of shape ({k + 1},), from 0, non-decreasing, "
                             f"and receivers and codes of its last value, got shapes {np.shape(row_ptr)}, "
                             f"{np.shape(receivers)}, {np.shape(codes)}, row_ptr {np.asarray(row_ptr)[:8].tolist()}")
        self.check_receivers(receivers)
        return row_ptr, receivers, codes

    def check_receivers(self, receivers: NDArray[np.integer]) -> None:
        """Raise the ValueError for receivers that are not agent indices."""
        n = self.row_shape[0]
        if len(receivers) and not (0 <= receivers.min() and receivers.max() < n):
            raise ValueError(f"outcome cells: receivers must be in [0, {n}), got {receivers.min()}..{receivers.max()}")

    def put(
        self, tx_start: NDArray[np.float64], tx_end: NDArray[np.float64], sender: NDArray[np.integer],
        payload_bytes: NDArray[np.integer], cells: Cells, j: int,
    ) -> int:
        """Buffer checked frames ``j, j + 1, ...`` until the block or the buffer ends; return the next ``j``."""
        i = self.k
        m = min(len(sender) - j, self.rows - i)
        rows, frames = slice(i, i + m), slice(j, j + m)
        self.start[rows] = tx_start[frames]
        self.end[rows] = tx_end[frames]
        self.sender[rows] = sender[frames]
        self.payload[rows] = payload_bytes[frames]
        row_ptr, receivers, codes = cells
        c0, c1 = int(row_ptr[j]), int(row_ptr[j + m])
        self.put_cells(i, row_ptr[j + 1:j + m + 1] - c0, receivers[c0:c1], codes[c0:c1])
        self.k = i + m
        return j + m

    def put_cells(self, i: int, ends: NDArray[np.int64], receivers: NDArray[np.integer],
                  codes: NDArray[np.integer]) -> None:
        """Buffer the cells of frames ``i, i + 1, ...``: ``ends`` their cumulative cell counts, from the first."""
        at = self._room(i, len(receivers))
        self.cell_r[at:at + len(receivers)] = receivers
        self.cell_c[at:at + len(receivers)] = codes
        self.ptr[i + 1:i + 1 + len(ends)] = at + ends

    def check_frame(self, tx_start: float, tx_end: float, sender: int, payload_bytes: int) -> None:
        """Raise :meth:`bad_frame`'s ValueError if the frame's scalars are out of range."""
        if not (tx_end >= tx_start and 0 <= sender < self.row_shape[0] and 0 <= payload_bytes <= MAX_PAYLOAD):
            self.bad_frame(tx_start, tx_end, sender, payload_bytes)

    def put_frame(self, tx_start: float, tx_end: float, sender: int, payload_bytes: int,
                  receivers: NDArray[np.integer], codes: NDArray[np.integer]) -> bool:
        """Buffer one frame given by its cells, checked (codes when written); whether the buffer is now full."""
        self.check_frame(tx_start, tx_end, sender, payload_bytes)
        i = self.k
        self.start[i], self.end[i], self.sender[i], self.payload[i] = tx_start, tx_end, sender, payload_bytes
        self.put_row(i, receivers, codes)
        self.k = i + 1
        return self.k == self.rows

    def put_row(self, i: int, receivers: NDArray[np.integer], codes: NDArray[np.integer]) -> None:
        """Buffer the cells of frame ``i``, its receivers checked (ValueError naming the bad ones)."""
        self.check_receivers(receivers)
        at = self._room(i, len(receivers))
        self.cell_r[at:at + len(receivers)] = receivers
        self.cell_c[at:at + len(receivers)] = codes
        self.ptr[i + 1] = at + len(receivers)

    def _room(self, i: int, cells: int) -> int:
        """Where frame ``i``'s cells go, the cell buffer grown to hold ``cells`` more."""
        at = int(self.ptr[i])
        if at + cells > len(self.cell_r):
            self.cell_r = np.resize(self.cell_r, 2 * (at + cells))
            self.cell_c = np.resize(self.cell_c, 2 * (at + cells))
        return at

    def buffered(self) -> Cells:
        """The buffered frames' outcome cells (views)."""
        cells = int(self.ptr[self.k])
        return self.ptr[:self.k + 1], self.cell_r[:cells], self.cell_c[:cells]

    def flush(self) -> None:
        """Count and append the buffered frames."""
        k, n0 = self.k, self.written
        if k == 0:
            return
        cells = self.buffered()
        per_frame, per_agent = count_outcomes(cells, self.row_shape[0], n0)
        self.totals += per_agent
        blocks: list[tuple[h5py.Dataset, NDArray[Any]]] = [
            (self.frame, np.arange(n0, n0 + k)),
            (self.dsets["tx_start"], self.start[:k]),
            (self.dsets["tx_end"], self.end[:k]),
            (self.dsets["sender"], self.sender[:k]),
            (self.dsets["payload_bytes"], self.payload[:k]),
        ]
        blocks += [(self.dsets[_count_name(o)], per_frame[:, int(o)]) for o in COUNTED]
        if self.matrix is not None:
            blocks.append((self.matrix, dense_outcomes(*cells, self.row_shape[0])))
        append(blocks, n0)
        self.links.add(self.start[:k], self.sender[:k], cells)
        self.written, self.k = n0 + k, 0

    def write_totals(self) -> None:
        """At the end of the run: store the per-agent totals and every link window still open."""
        self.totals_dset[...] = self.totals
        self.links.close()


def count_outcomes(cells: Cells, n_agents: int, first: int = 0) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Frames per outcome and agents per outcome of a block of CSR cells (each receiver at most once per frame).

    Returns ``(per_frame, per_agent)``, shapes (k, N_OUTCOMES) and (n_agents, N_OUTCOMES);
    a cell not listed counts as BELOW_SENSITIVITY. Raises ValueError naming the first frame
    (numbered from ``first``) with a code that is not an outcome.
    """
    row_ptr, receivers, codes = cells
    per_frame = np.zeros((len(row_ptr) - 1, N_OUTCOMES), dtype=np.int64)
    per_agent = np.zeros((n_agents, N_OUTCOMES), dtype=np.int64)
    bad = tally.count_cells(row_ptr, receivers, codes, per_frame, per_agent)
    if bad >= 0:
        row = dense_outcomes(*_frame_cells(cells, bad), n_agents)[0]
        raise ValueError(f"frame {first + bad}: outcome codes must be 0..{N_OUTCOMES - 1}, got {row.tolist()}")
    return per_frame, per_agent


def _frame_cells(cells: Cells, i: int) -> Cells:
    """The cells of frame ``i`` alone."""
    row_ptr, receivers, codes = cells
    at = slice(int(row_ptr[i]), int(row_ptr[i + 1]))
    return np.array([0, at.stop - at.start]), receivers[at], codes[at]


def _py(x: Any) -> Any:
    """A NumPy scalar as the Python scalar it holds (so messages read the same whatever the caller passed)."""
    return x.item() if isinstance(x, np.generic) else x


def _count_name(outcome: Outcome) -> str:
    return f"n_{outcome.name.lower()}"


def _frame_vars(g: h5py.Group, frame: h5py.Dataset, rows: int) -> dict[str, h5py.Dataset]:
    var = var_maker(g, frame, rows)
    dsets = {
        "tx_start": var("tx_start", "f8", "s", "transmission start"),
        "tx_end": var("tx_end", "f8", "s", "transmission end"),
        "sender": var("sender", "i4", None, "sending agent, as an index into agent", index_of="agent"),
        "payload_bytes": var("payload_bytes", "i2", "bytes", "payload length"),
    }
    for o in COUNTED:
        name = _count_name(o)
        dsets[name] = var(name, "i4", "1", f"number of agents with outcome {o.name.lower()}")
    return dsets


def _outcome_matrix(g: h5py.Group, frame: h5py.Dataset, agent: h5py.Dataset, rows: int) -> h5py.Dataset:
    chunk = max(1, min(rows, 2**20 // agent.shape[0]))
    matrix = make_var(g, "outcome", [frame, agent], dtype="i1", chunk=chunk)
    attrs = {
        "long_name": "outcome of the frame at each agent",
        "flag_values": np.arange(N_OUTCOMES, dtype="i1"),
        "flag_meanings": FLAG_MEANINGS,
    }
    set_attrs(matrix, attrs)
    return matrix
