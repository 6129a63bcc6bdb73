"""The root group of a result file: the sampled variables on ``time``, buffered a block of rows at a time.

:class:`SampleLog` takes a row either as a checked dict (:meth:`SampleLog.sample`)
or written in place into its buffers (:meth:`SampleLog.next_row`, then
:meth:`SampleLog.commit_row`); it is used only by :class:`cosim.io.recorder.Recorder`.
The buffers of all variables of one dtype are columns of one block, so the
finiteness of a whole row is one ``np.isfinite`` call, and :meth:`SampleLog.next_row`
hands out views of one staging row made once (committing it is one row copy per dtype).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

from cosim.io import layout as h5
from cosim.io.layout import Variable

AXES = ("x", "y", "z")


class SampleLog:
    """Buffers and datasets of the sampled variables.

    Parameters
    ----------
    f : the file.
    agent_ids : agent names, in agent-index order.
    variables : the checked variables (:func:`cosim.io.layout.check_variables`).
    rows : rows buffered before a block is written.
    """

    def __init__(self, f: h5py.File, agent_ids: tuple[str, ...], variables: Sequence[Variable], rows: int) -> None:
        self.rows = rows
        sizes = {"agent": len(agent_ids), "axis": len(AXES)}
        shapes = [tuple(sizes[d] for d in v.dims) for v in variables]
        row_bytes = [int(np.prod(s)) * np.dtype(v.dtype).itemsize for v, s in zip(variables, shapes)]
        # h5py advice: chunks of 10 KiB..1 MiB; the buffer block is the natural chunk unless too big.
        chunk = max(1, min(rows, 2**20 // max(row_bytes, default=8)))
        self.time = h5.make_scale(f, "time", dtype="f8", units="s", unlimited=True, chunk=chunk)
        h5.write_attr(self.time, "long_name", "simulation time")
        scales = {"agent": h5.make_scale(f, "agent", h5.str_array(agent_ids))}
        scales["axis"] = h5.make_scale(f, "axis", h5.str_array(AXES))
        self.t_buf = np.empty(rows)
        self.bufs, self.blocks = _row_buffers(variables, shapes, rows)
        staged, stage_blocks = _row_buffers(variables, shapes, 1)
        self.stage = {name: view[0] for name, view in staged.items()}  # what next_row() hands out
        self._stage_rows = [(self.blocks[dtype], block[0]) for dtype, block in stage_blocks.items()]
        self.float_stage = [(block[0], np.empty(block.shape[1], dtype=bool))
                            for dtype, block in stage_blocks.items() if dtype.kind == "f"]
        self._dsets: dict[str, h5py.Dataset] = {}
        self._slots: list[tuple[str, NDArray[Any], tuple[int, ...], str]] = []
        for v, shape in zip(variables, shapes):
            dset = h5.make_var(f, v.name, [self.time, *(scales[d] for d in v.dims)], dtype=v.dtype, chunk=chunk)
            h5.set_attrs(dset, h5.variable_attrs(v))
            self._dsets[v.name] = dset
            # dtype kinds accepted without loss of meaning: no float into an integer variable
            kinds = "biuf" if np.dtype(v.dtype).kind == "f" else "biu"
            self._slots.append((v.name, self.stage[v.name], shape, kinds))
        self._names = self.bufs.keys()
        self.k = self.written = 0  # rows in the buffer, rows in the file
        self._last_t = -np.inf
        self._row_t: float | None = None  # time of the row handed out by next_row(), until committed

    def sample(self, t: float, values: Mapping[str, NDArray[Any]]) -> bool:
        """Check and buffer one row at ``t``; return True if a block was written (see :meth:`Recorder.sample`)."""
        self._start_row(t)
        if values.keys() != self._names:
            self._bad_names(values)
        for name, buf, shape, kinds in self._slots:
            arr = values[name]
            if type(arr) is not np.ndarray:
                arr = np.asarray(arr)
            if arr.shape != shape or arr.dtype.kind not in kinds:
                self._row_t = None  # the row is not recorded
                expected = f"shape {shape} of {buf.dtype}"
                raise ValueError(f"variable {name!r}: expected {expected}, got shape {arr.shape} of {arr.dtype}")
            buf[...] = arr
        return self.commit_row()

    def next_row(self, t: float) -> dict[str, NDArray[Any]]:
        """Views of the staging row, one per variable, the same arrays at every call (see :meth:`Recorder.next_row`)."""
        self._start_row(t)
        return self.stage

    def row_is_finite(self) -> bool:
        """Whether every float of the row handed out by :meth:`next_row` is finite (one test per float dtype)."""
        for row, ok in self.float_stage:
            if not np.isfinite(row, out=ok).all():
                return False
        return True

    def commit_row(self) -> bool:
        """Record the row handed out by :meth:`next_row`; return True if a block was written."""
        t = self._row_t
        if t is None:
            raise RuntimeError("commit_row() without a row handed out by next_row()")
        i = self.k
        for block, row in self._stage_rows:
            block[i] = row
        self.t_buf[i] = t
        self._last_t, self._row_t = t, None
        self.k = i + 1
        if self.k < self.rows:
            return False
        self.flush()
        return True

    def _start_row(self, t: float) -> None:
        if not t >= self._last_t:
            raise ValueError(f"sample time must be non-decreasing, got t={t!r} after t={self._last_t!r}")
        self._row_t = t

    def _bad_names(self, values: Mapping[str, Any]) -> None:
        self._row_t = None  # the row is not recorded
        missing = sorted(set(self._names) - set(values))
        extra = sorted(set(values) - set(self._names))
        raise ValueError(f"sample() variables do not match: missing {missing}, unknown {extra}")

    def flush(self) -> None:
        """Append the buffered rows."""
        k, n0 = self.k, self.written
        if k == 0:
            return
        h5.append([(self.time, self.t_buf[:k]), *((self._dsets[n], buf[:k]) for n, buf in self.bufs.items())], n0)
        self.written, self.k = n0 + k, 0


def _row_buffers(
    variables: Sequence[Variable], shapes: Sequence[tuple[int, ...]], rows: int
) -> tuple[dict[str, NDArray[Any]], dict[np.dtype[Any], NDArray[Any]]]:
    """Per-variable buffers, shape (rows, *shape), each a view of its columns in one block per dtype.

    With one block per dtype, one row of every float variable is one
    contiguous array: a sample's finiteness is one ``np.isfinite`` call.
    Returns the buffers by name and the blocks, shape (rows, width), by dtype.
    """
    widths: dict[np.dtype[Any], int] = {}
    offsets = []
    for v, shape in zip(variables, shapes):
        dtype = np.dtype(v.dtype)
        offsets.append(widths.get(dtype, 0))
        widths[dtype] = offsets[-1] + int(np.prod(shape))
    blocks = {dtype: np.empty((rows, width), dtype=dtype) for dtype, width in widths.items()}
    bufs = {}
    for v, shape, offset in zip(variables, shapes, offsets):
        columns = blocks[np.dtype(v.dtype)][:, offset : offset + int(np.prod(shape))]
        bufs[v.name] = columns.reshape((rows, *shape))  # a view: the columns are contiguous within a row
    return bufs, blocks
