"""The one writer of a run's HDF5 file: sampled state, the frame log, events.

The file is netCDF-4 compatible through plain h5py dimension scales, so that
``xr.open_dataset(path, engine="h5netcdf")`` opens the root (sampled state on
``time``), ``group="radio"`` (one row per transmitted frame) and
``group="events"`` without warnings. Every group carries its own scales.

Models hand over samples either as a dict (:meth:`Recorder.sample`, checked)
or by writing in place into the next buffer row (:meth:`Recorder.next_row`,
:meth:`Recorder.commit_row`: the world's path, no copies but one), and frames
one at a time (:meth:`Recorder.frame`) or in blocks (:meth:`Recorder.frames`,
validated as arrays). Data are buffered in NumPy blocks of ``flush_rows`` rows
and appended block by block (extent + hyperslab write, then ``File.flush``), so a killed run still leaves
everything up to the last block on disk (the link table, less than one of its chunks behind: :mod:`cosim.io.links`).
HDF5's raw-data chunk cache is off and its metadata cache has a fixed size
(:func:`cosim.io.layout.fix_metadata_cache`), so memory stays flat however long the run. The file is written as
``<final>.part`` and renamed to the final path only by :meth:`Recorder.finish`,
after ``status="complete"`` has been written as the last attribute.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

import cosim
from cosim.io import layout as h5
from cosim.io.events import EventLog
from cosim.io.frames import BELOW, FrameLog, count_outcomes
from cosim.io.layout import Variable
from cosim.io.samples import SampleLog
from cosim.io.schema import mark_written
from cosim.radio.outcomes import Cells

__all__ = ["SCHEMA_VERSION", "Recorder", "Variable"]

SCHEMA_VERSION = 1
"""Version of the file layout written here (root attribute ``schema_version``)."""

RESERVED_ROOT_ATTRS = frozenset({"status", "created_utc", "finished_utc", "error_message"})
END_STATUSES = frozenset({"interrupted", "failed"})


class Recorder:
    """Write one run to ``<final_path>.part`` and rename it when complete.

    Parameters
    ----------
    final_path : where the complete file ends up; never opened or removed here.
    agent_ids : agent names, in agent-index order.
    variables : the sampled signals (see :class:`Variable`).
    store_outcome_matrix : write the per-frame, per-agent outcome codes
        (``radio/outcome``); the counts are written either way.
    root_attrs : root attributes (title, cosim_version, seed_entropy as str, ...).
        ``schema_version`` defaults to :data:`SCHEMA_VERSION` and must equal it.
    flush_rows : rows buffered per signal before a block is written.
    links : window and size bound of the who-heard-whom link table (:mod:`cosim.io.links`).

    Raises
    ------
    ValueError
        On bad agent ids, variables, attributes or ``flush_rows``.

    Notes
    -----
    As a context manager, leaving the block without :meth:`finish` aborts:
    ``"interrupted"`` for KeyboardInterrupt / SystemExit (and subclasses),
    ``"failed"`` for any other exception or for a normal exit without
    ``finish()``. The exception is never swallowed.
    """

    def __init__(
        self,
        final_path: Path,
        agent_ids: Sequence[str],
        variables: Sequence[Variable],
        *,
        store_outcome_matrix: bool,
        root_attrs: Mapping[str, Any],
        flush_rows: int = 1024,
        links: h5.LinkSpec = h5.LinkSpec(),
    ) -> None:
        self.final_path = Path(final_path)
        if self.final_path.name.endswith(".part"):
            raise ValueError(f"final_path must not end in '.part', got {str(self.final_path)!r}")
        self.part_path = self.final_path.with_name(self.final_path.name + ".part")
        if not isinstance(flush_rows, int) or flush_rows < 1:
            raise ValueError(f"flush_rows must be an int >= 1, got {flush_rows!r}")
        self._agent_ids = _check_agents(agent_ids)
        self._variables = h5.check_variables(variables)
        attrs = _root_attrs(root_attrs)
        self._rows = flush_rows
        self._n = len(self._agent_ids)
        self._closed = False
        # no raw-data chunk cache: every block is written once, and with the cache on HDF5's memory
        # grew by about one written block per flush (issue 7 soak: +184 MiB over an hour at N = 50)
        self._file = h5py.File(self.part_path, "w", track_order=True, rdcc_nbytes=0)
        try:
            h5.set_attrs(self._file, attrs)
            h5.write_attr(self._file, "status", "running")
            h5.write_attr(self._file, "created_utc", h5.now_utc())
            self._samples = SampleLog(self._file, self._agent_ids, self._variables, flush_rows)
            self._frames = FrameLog(self._file, self._agent_ids, store_outcome_matrix, flush_rows, links)
            self._events = EventLog(self._file, self._agent_ids, flush_rows)
            # the chunk indexes grow with the data; only their last nodes are needed for appending
            h5.fix_metadata_cache(self._file, h5.MDC_BYTES_PER_GROWING_DATASET * h5.growing_datasets(self._file))
            self._file.flush()
        except BaseException:
            self._file.close()
            raise

    # -- sampled state ---------------------------------------------------

    def sample(self, t: float, values: Mapping[str, NDArray[Any]]) -> None:
        """Record one row of every variable at simulation time ``t`` (seconds).

        Raises
        ------
        ValueError
            If a variable is missing or unknown, has the wrong shape or a
            value of an incompatible kind (float into an integer variable),
            or if ``t`` is smaller than the previous sample time.
        """
        self._check_open()
        if self._samples.sample(t, values):
            self._file.flush()

    def next_row(self, t: float) -> dict[str, NDArray[Any]]:
        """Views of the buffer row that :meth:`commit_row` records at ``t``, one per variable.

        The fast path for a model that writes its state in place (``np.copyto``)
        instead of handing :meth:`sample` a dict of copies: nothing is checked
        but ``t``, so every view must be filled. Every call hands out the same arrays
        (a staging row, copied by :meth:`commit_row`); an uncommitted row is overwritten.

        Raises
        ------
        ValueError
            If ``t`` is smaller than the previous sample time.
        """
        self._check_open()
        return self._samples.next_row(t)

    def row_is_finite(self) -> bool:
        """Whether every float of the row handed out by :meth:`next_row` is finite (one test per float dtype)."""
        return self._samples.row_is_finite()

    def commit_row(self) -> None:
        """Record the row handed out by :meth:`next_row` (RuntimeError if none is)."""
        if self._samples.commit_row():
            self._file.flush()

    # -- frames and events -------------------------------------------------

    def frame(self, tx_start: float, tx_end: float, sender: int, payload_bytes: int,
              outcomes: NDArray[np.int8]) -> None:
        """Log one transmitted frame and its outcome at every agent.

        Parameters
        ----------
        tx_start, tx_end : start and end of the transmission, seconds.
        sender : index of the sending agent.
        payload_bytes : payload length, 0..32767.
        outcomes : shape (n_agents,), integer :class:`Outcome` codes. Code values are checked when
            the block is written (that keeps this call cheap), so a bad code raises from a later call.

        Raises
        ------
        ValueError
            On an inverted interval, an unknown sender, a bad payload length or a bad ``outcomes`` shape or dtype.
        """
        fl = self._frames
        if outcomes.shape != fl.row_shape or outcomes.dtype.kind not in "iu":
            self._check_open()
            fl.check_frame(tx_start, tx_end, sender, payload_bytes)
            fl.bad_outcomes(outcomes)
        receivers = np.flatnonzero(outcomes != BELOW)
        self._frame_cells(tx_start, tx_end, sender, payload_bytes, receivers, outcomes[receivers])

    def _frame_cells(self, tx_start: float, tx_end: float, sender: int, payload_bytes: int,
                     receivers: NDArray[np.integer], codes: NDArray[np.integer]) -> None:
        """:meth:`frame` of a frame given by its cells (see :meth:`frames`)."""
        self._check_open()
        if self._frames.put_frame(tx_start, tx_end, sender, payload_bytes, receivers, codes):
            self._frames.flush()
            self._file.flush()

    def frames(
        self, tx_start: NDArray[np.float64], tx_end: NDArray[np.float64], sender: NDArray[np.integer],
        payload_bytes: NDArray[np.integer], outcomes: NDArray[np.integer] | Cells,
    ) -> None:
        """Log ``k`` frames at once, in the order given: :meth:`frame` for each row, validated as a block.

        Parameters
        ----------
        tx_start, tx_end : shape (k,), seconds.
        sender, payload_bytes : shape (k,), integer arrays.
        outcomes : shape (k, n_agents), integer :class:`Outcome` codes, or CSR cells ``(row_ptr, receivers, codes)``
            (:class:`~cosim.radio.base.FrameBlock`); codes are checked when written, as in :meth:`frame`.

        Raises
        ------
        ValueError
            As :meth:`frame`, for the first bad frame (none of the block is logged), or if the shapes disagree.
        """
        if len(sender) == 1:  # the per-event path: scalar checks are cheaper than array ones
            if not isinstance(outcomes, tuple):
                self.frame(tx_start[0], tx_end[0], sender[0], payload_bytes[0], outcomes[0])
                return
            row_ptr, receivers, codes = outcomes
            if len(row_ptr) == 2 and row_ptr[0] == 0 and row_ptr[1] == len(receivers) == len(codes):
                self._frame_cells(tx_start[0], tx_end[0], sender[0], payload_bytes[0], receivers, codes)
                return
        self._check_open()
        fl = self._frames
        cells = fl.check_block(tx_start, tx_end, sender, payload_bytes, outcomes)
        j, k = 0, len(sender)
        while j < k:  # a block may straddle the buffer's end: fill, write, go on
            j = fl.put(tx_start, tx_end, sender, payload_bytes, cells, j)
            if fl.k == fl.rows:
                fl.flush()
                self._file.flush()

    def event(self, t: float, agent: int, kind: str, detail: str = "") -> None:
        """Log a scenario or firmware event; ``agent=-1`` for swarm-wide events.

        Raises
        ------
        ValueError
            On an unknown agent index or an empty ``kind``.
        """
        self._check_open()
        if self._events.add(t, agent, kind, detail):
            self._file.flush()

    # -- lifecycle ---------------------------------------------------------

    def buffer_bytes(self) -> int:
        """Bytes the rows wait in before they are written: at most this much of memory is data in flight.

        The sample and frame blocks and the per-agent totals (preallocated: their pages are
        touched during the first block and never grow after), plus the bound of the link
        table's unwritten rows (less than a chunk of five int64 columns).
        """
        from cosim.io.links import CHUNK_ROWS

        s, fl = self._samples, self._frames
        arrays = [s.t_buf, *s.bufs.values(), fl.start, fl.end, fl.sender, fl.payload, fl.ptr, fl.cell_r, fl.cell_c,
                  fl.totals]
        return int(sum(a.nbytes for a in arrays)) + CHUNK_ROWS * 5 * 8

    @property
    def n_samples(self) -> int:
        """Sample rows recorded so far."""
        return self._samples.written + self._samples.k

    @property
    def n_frames(self) -> int:
        """Frames logged so far."""
        return self._frames.written + self._frames.k

    def outcome_totals(self) -> NDArray[np.int64]:
        """Receptions per :class:`~cosim.radio.outcomes.Outcome` code so far, shape (7,), all agents."""
        fl = self._frames
        buffered = count_outcomes(fl.buffered(), self._n)[0].sum(axis=0)
        return fl.totals.sum(axis=0) + buffered

    @property
    def n_events(self) -> int:
        """Events logged so far."""
        return self._events.written + len(self._events.time)

    def flush(self) -> None:
        """Write every buffered row and flush HDF5 to disk."""
        self._check_open()
        self._samples.flush()
        self._frames.flush()
        self._events.flush()
        self._file.flush()

    def write_provenance(self, items: Mapping[str, str]) -> None:
        """Store each item as a scalar UTF-8 string dataset in ``/provenance``.

        Raises
        ------
        ValueError
            If a value is not a str or a key was already written.
        """
        self._check_open()
        group = self._file.require_group("provenance")
        for key, text in items.items():
            if not isinstance(text, str):
                raise ValueError(f"provenance item {key!r} must be a str, got {type(text).__name__}")
            if key in group:
                raise ValueError(f"provenance item {key!r} was already written")
            group.create_dataset(key, data=text, dtype=h5.STR)
        self._file.flush()

    def finish(self, attrs: Mapping[str, Any], *, status: str = "complete", message: str = "") -> Path:
        """Write the rest and ``attrs``, mark ``status`` (``aborted``: a flight log, ``message`` says why), rename.

        Returns
        -------
        Path
            The final path.
        """
        if status not in ("complete", "aborted"):
            raise ValueError(f"finish status must be 'complete' or 'aborted', got {status!r}")
        self._check_open()
        extra = _root_attrs(attrs, allow_schema=False)
        self.flush()
        self._frames.write_totals()
        h5.seal_text(self._file)
        h5.set_attrs(self._file, extra)
        h5.write_attr(self._file, "finished_utc", h5.now_utc())
        if status == "aborted":  # readers open it and show the mark
            h5.write_attr(self._file, "error_message", message[:4000])
        h5.write_attr(self._file, "status", status)  # last: a file that says complete is complete
        self._close()
        h5.publish(self.part_path, self.final_path)
        mark_written(self.final_path)
        return self.final_path

    def abort(self, status: str, message: str) -> Path:
        """Write what is buffered, mark the file ``status`` and close it; the ``.part`` stays.

        Best effort: a failure while writing the data does not stop the status
        from being written. Returns the ``.part`` path.
        """
        if status not in END_STATUSES:
            raise ValueError(f"abort status must be one of {sorted(END_STATUSES)}, got {status!r}")
        self._check_open()
        try:
            try:
                self.flush()
                self._frames.write_totals()
            except Exception as exc:  # keep going: the status matters more than the last block
                message = f"{message}; while flushing: {exc!r}"
            h5.write_attr(self._file, "error_message", message[:4000])  # attributes should stay small
            h5.write_attr(self._file, "finished_utc", h5.now_utc())
            h5.write_attr(self._file, "status", status)
        finally:
            self._close()
        return self.part_path

    def _close(self) -> None:
        self._closed = True
        self._file.close()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"recorder for {str(self.final_path)!r} is already closed")

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        """Abort unless finished: "interrupted" on Ctrl-C / SystemExit, else "failed"; never swallows."""
        if self._closed:
            return
        if exc is None:
            self.abort("failed", "left the recorder's with-block without finish()")
        elif isinstance(exc, (KeyboardInterrupt, SystemExit)):
            self.abort("interrupted", repr(exc))
        else:
            self.abort("failed", repr(exc))


def _check_agents(agent_ids: Sequence[str]) -> tuple[str, ...]:
    ids = tuple(agent_ids)
    if not ids or len(set(ids)) != len(ids) or not all(isinstance(a, str) and a for a in ids):
        raise ValueError(f"agent_ids must be unique non-empty strings, at least one, got {list(ids)!r}")
    return ids


def _root_attrs(attrs: Mapping[str, Any], allow_schema: bool = True) -> dict[str, Any]:
    """Validate caller attributes and fill in the defaults the readers rely on."""
    clash = RESERVED_ROOT_ATTRS.intersection(attrs)
    if clash:
        raise ValueError(f"root attributes {sorted(clash)} are written by the recorder itself")
    out = {k: h5.attr_value(k, v) for k, v in attrs.items()}
    if not allow_schema:
        if "schema_version" in out:
            raise ValueError("schema_version can only be set when the recorder is created")
        return out
    if out.setdefault("schema_version", SCHEMA_VERSION) != SCHEMA_VERSION:
        got = out["schema_version"]
        raise ValueError(f"schema_version must be {SCHEMA_VERSION} (this recorder's layout), got {got!r}")
    out.setdefault("cosim_version", cosim.__version__)
    return out


