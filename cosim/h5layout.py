"""Low-level h5py layout of a result file: scales, variables, and the radio and event logs.

The calls here are the ones that ``xr.open_dataset(path, engine="h5netcdf")``
reads without warnings: every group has its own dimension scales (a scale's
dataset name is its dimension name), every axis of every variable has a scale
attached, strings are variable-length UTF-8, and booleans become ``int8``.
:class:`Variable` describes a sampled signal of the root group;
:class:`FrameLog` and :class:`EventLog` own the ``radio`` and ``events``
groups. Only :class:`cosim.recorder.Recorder` uses this module.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from types import MappingProxyType
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

from cosim.radio.outcomes import FLAG_MEANINGS, N_OUTCOMES, Outcome

GZIP: dict[str, Any] = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
COUNTED = tuple(o for o in Outcome if o is not Outcome.SENDER)
_BELOW = int(Outcome.BELOW_SENSITIVITY)
"""Outcomes counted per frame as ``n_<name>``; the sender's own code is not."""
MAX_PAYLOAD = 32767  # payload_bytes is stored as i2
RESERVED_NAMES = frozenset({"time", "agent", "axis", "radio", "events", "provenance"})

STR = h5py.string_dtype()  # variable-length UTF-8: xarray reads str, not bytes


@dataclass(frozen=True)
class Variable:
    """One sampled signal, stored as ``(time, *dims)``.

    Attributes
    ----------
    name : dataset name at the root of the file.
    dims : dimensions after ``time``, each ``"agent"`` or ``"axis"``.
    dtype : NumPy dtype string such as ``"f8"`` or ``"i1"`` (no ``bool``:
        it is not valid netCDF; use ``"i1"`` with ``flag_values``).
    units : CF/UDUNITS string, or None for dimensionless codes.
    long_name : human-readable description.
    attrs : extra attributes, e.g. ``flag_values`` / ``flag_meanings``.
    """

    name: str
    dims: tuple[str, ...]
    dtype: str
    units: str | None
    long_name: str
    attrs: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))


def check_variables(variables: Sequence[Variable]) -> tuple[Variable, ...]:
    """Refuse clashing names, unknown dims, non-numeric dtypes and unstorable attributes."""
    seen: set[str] = set()
    for v in variables:
        if not v.name or "/" in v.name or v.name in seen or v.name in RESERVED_NAMES:
            reserved = ", ".join(sorted(RESERVED_NAMES))
            raise ValueError(f"variable names must be unique, without '/', not reserved ({reserved}); got {v.name!r}")
        if any(d not in ("agent", "axis") for d in v.dims):
            raise ValueError(f"variable {v.name!r}: dims must be 'agent' or 'axis', got {v.dims!r}")
        if _dtype_kind(v.dtype) not in ("i", "u", "f"):
            raise ValueError(f"variable {v.name!r}: dtype must be int or float ('i1' for flags), got {v.dtype!r}")
        variable_attrs(v)  # fail before any file exists
        seen.add(v.name)
    return tuple(variables)


def variable_attrs(v: Variable) -> dict[str, Any]:
    """Checked attributes of a variable; flag_values take the variable's dtype, as CF asks."""
    attrs = {**({"units": v.units} if v.units else {}), "long_name": v.long_name, **v.attrs}
    if "flag_values" in attrs:
        attrs["flag_values"] = np.asarray(attrs["flag_values"], dtype=v.dtype)
    return {k: attr_value(k, a) for k, a in attrs.items()}


def _dtype_kind(dtype: str) -> str:
    try:
        return np.dtype(dtype).kind
    except TypeError:
        return "?"


def str_array(items: Sequence[str]) -> NDArray[Any]:
    """Strings as an object array, which h5py stores as variable-length UTF-8."""
    return np.array(list(items), dtype=object)


def now_utc() -> str:
    """Wall-clock time as ISO 8601 with a ``Z`` suffix."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")


def make_scale(
    g: h5py.Group,
    name: str,
    data: NDArray[Any] | None = None,
    *,
    dtype: Any = None,
    units: str | None = None,
    unlimited: bool = False,
    chunk: int = 1024,
) -> h5py.Dataset:
    """A dimension scale whose dimension name is its dataset name (an xarray index)."""
    if unlimited:
        d = g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(chunk,), **GZIP)
    else:
        d = g.create_dataset(name, data=data, dtype=STR if dtype is None else dtype)
    if units:
        d.attrs["units"] = units
    d.make_scale(name)
    return d


def make_var(g: h5py.Group, name: str, scales: Sequence[h5py.Dataset], *, dtype: Any, chunk: int) -> h5py.Dataset:
    """An empty dataset growing along its first scale, with a scale attached to every axis."""
    fixed = tuple(s.shape[0] for s in scales[1:])
    # gzip on variable-length strings would only compress heap pointers
    gzip = {} if h5py.check_string_dtype(np.dtype(dtype)) else GZIP
    d = g.create_dataset(
        name, shape=(0, *fixed), maxshape=(None, *fixed), chunks=(chunk, *fixed), dtype=dtype, **gzip
    )
    for i, s in enumerate(scales):
        d.dims[i].attach_scale(s)
    return d


def attr_value(key: str, value: Any) -> Any:
    """Check one attribute value and convert it to what both HDF5 and netCDF accept."""
    if isinstance(value, bool | np.bool_):
        return np.int8(value)  # h5py stores bool as an HDF5 enum, which is not valid netCDF
    if isinstance(value, int) and not -(2**63) <= value < 2**63:
        raise ValueError(f"attribute {key!r}: int outside int64 (store it as a str), got {value!r}")
    if isinstance(value, str | int | float | np.integer | np.floating):
        return value
    if isinstance(value, np.ndarray | list | tuple):
        arr = np.asarray(value)
        if arr.dtype.kind in "iuf" and arr.ndim == 1:
            return arr
    raise ValueError(f"attribute {key!r}: need a str, a number or a 1-d numeric array, got {value!r}")


def set_attrs(obj: h5py.File | h5py.Group | h5py.Dataset, attrs: Mapping[str, Any]) -> None:
    """Write checked attributes on a file, group or dataset."""
    for key, value in attrs.items():
        obj.attrs[key] = attr_value(key, value)


MDC_BYTES_PER_GROWING_DATASET = 8 * 1024
"""Metadata-cache bytes allowed per dataset that grows along its first axis.

An append touches a dataset's object header and the root-to-last-leaf path of
its chunk B-tree (two ~2.5 KiB nodes up to 4096 chunks, three up to 262144),
so about 5-8 KiB each: in the N = 50 soak (31 growing datasets) the cache's
hit rate was 0.997 at 4 KiB per dataset and 1.0 from 6 KiB on. Older B-tree
leaves are never read again while writing and need not stay in memory."""

# HDF5's H5C_incr__off, H5C_flash_incr__off and H5C_decr__off (h5py has no names for them)
_RESIZE_OFF = 0


def growing_datasets(f: h5py.File) -> int:
    """Number of datasets in ``f`` whose first axis is unlimited."""
    found: list[str] = []
    f.visititems(lambda name, obj: found.append(name) if isinstance(obj, h5py.Dataset)
                 and obj.maxshape and obj.maxshape[0] is None else None)
    return len(found)


def fix_metadata_cache(f: h5py.File, nbytes: int) -> None:
    """Give HDF5's metadata cache of ``f`` the fixed size ``nbytes`` (no adaptive resizing).

    HDF5 sizes the cache by the entries' bytes on disk and may grow it up to
    32 MiB, but a chunk B-tree node (2-3 KiB on disk) takes ~18 KiB in memory
    (65 keys of 272 bytes: room for 33 dimensions): with the default cache
    (1-2 MiB of such nodes before it evicts, i.e. 10-16 MiB of memory) every
    node of every growing chunk index stayed in memory, ~250 B per chunk
    written (issue 7 soak: +12 MiB of heap over an hour at N = 50). A fixed
    cache evicts the least recently used nodes once full, so the memory it
    holds stays below ~9 x ``nbytes`` (the ratio of a 1-d dataset's node).

    Raises
    ------
    ValueError
        If ``nbytes`` is below HDF5's smallest cache, 1 KiB.
    """
    if nbytes < 1024:
        raise ValueError(f"metadata cache size must be >= 1024 bytes, got {nbytes!r}")
    cfg = f.id.get_mdc_config()
    cfg.set_initial_size = True
    cfg.initial_size = cfg.min_size = cfg.max_size = nbytes
    cfg.incr_mode = cfg.flash_incr_mode = cfg.decr_mode = _RESIZE_OFF
    f.id.set_mdc_config(cfg)


@dataclass(frozen=True)
class LinkSpec:
    """Link-table layout (:mod:`cosim.h5links`): window length, s, and the most rows written."""

    window_s: float = 1.0
    max_rows: int = 5_000_000  # ~100 MB before compression; a range-limited N = 1000 minute is ~6e5


class FrameLog:
    """Buffers and datasets of the ``radio`` group, one row per frame.

    Outcome codes are counted per block, not per frame, and sparsely: in a
    range-limited swarm almost every cell is BELOW_SENSITIVITY, so only the
    other cells are located (one ``np.nonzero``) and counted per frame and per
    agent with ``np.bincount``; BELOW_SENSITIVITY is what remains. That keeps
    :meth:`cosim.recorder.Recorder.frame` down to a few buffer assignments and
    the block cost proportional to the receptions in range.
    """

    def __init__(
        self, f: h5py.File, agent_ids: tuple[str, ...], store_matrix: bool, rows: int, links: LinkSpec
    ) -> None:
        from cosim.h5links import LinkLog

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
        self.k = self.written = 0
        self.start, self.end = np.empty(rows), np.empty(rows)
        self.sender = np.empty(rows, dtype="i4")
        self.payload = np.empty(rows, dtype="i2")
        self.codes = np.empty((rows, n), dtype="i1")
        self.totals = np.zeros((n, N_OUTCOMES), dtype="i8")
        self.dsets = _frame_vars(g, self.frame, rows)
        self.matrix = _outcome_matrix(g, self.frame, agent, rows) if store_matrix else None
        self.totals_dset = g.create_dataset("agent_outcome_counts", data=self.totals)
        self.totals_dset.dims[0].attach_scale(agent)
        self.totals_dset.dims[1].attach_scale(code)
        long_name = "frames per receiving agent and outcome (written when the run ends)"
        set_attrs(self.totals_dset, {"units": "1", "long_name": long_name})
        self.links = LinkLog(g, n, links.window_s, links.max_rows)

    def bad_frame(self, tx_start: float, tx_end: float, sender: int, payload_bytes: int) -> None:
        """Raise the ValueError for a frame whose scalars are out of range."""
        raise ValueError(
            f"bad frame: need tx_start <= tx_end, 0 <= sender < {self.row_shape[0]}, "
            f"0 <= payload_bytes <= {MAX_PAYLOAD}; got tx_start={tx_start!r}, tx_end={tx_end!r}, "
            f"sender={sender!r}, payload_bytes={payload_bytes!r}"
        )

    def bad_outcomes(self, outcomes: NDArray[Any]) -> None:
        """Raise the ValueError for an outcome vector of the wrong shape or dtype."""
        raise ValueError(
            f"outcomes must have shape {self.row_shape} and an integer dtype, got {outcomes.shape} {outcomes.dtype}"
        )

    def flush(self) -> None:
        """Count and append the buffered frames."""
        k, n0 = self.k, self.written
        if k == 0:
            return
        codes = self.codes[:k]
        self._check_codes(codes, n0)
        cells = np.flatnonzero(codes.ravel() != _BELOW)  # 8x faster than a 2-d np.nonzero
        frame_i, agent_i = np.divmod(cells, codes.shape[1])
        code = codes.ravel()[cells].astype(np.int64)
        per_frame = np.bincount(frame_i * N_OUTCOMES + code, minlength=k * N_OUTCOMES).reshape(k, N_OUTCOMES)
        per_frame[:, _BELOW] = codes.shape[1] - per_frame.sum(axis=1)
        totals = np.bincount(agent_i * N_OUTCOMES + code, minlength=self.totals.size).reshape(self.totals.shape)
        totals[:, _BELOW] = k - totals.sum(axis=1)
        self.totals += totals
        blocks: list[tuple[h5py.Dataset, NDArray[Any]]] = [
            (self.frame, np.arange(n0, n0 + k)),
            (self.dsets["tx_start"], self.start[:k]),
            (self.dsets["tx_end"], self.end[:k]),
            (self.dsets["sender"], self.sender[:k]),
            (self.dsets["payload_bytes"], self.payload[:k]),
        ]
        blocks += [(self.dsets[_count_name(o)], per_frame[:, int(o)]) for o in COUNTED]
        if self.matrix is not None:
            blocks.append((self.matrix, codes))
        append(blocks, n0)
        self.links.add(self.start[:k], self.sender[:k], frame_i, agent_i, code)
        self.written, self.k = n0 + k, 0

    @staticmethod
    def _check_codes(codes: NDArray[np.int8], n0: int) -> None:
        if codes.min() >= 0 and codes.max() < N_OUTCOMES:
            return
        bad = int(np.argmax(((codes < 0) | (codes >= N_OUTCOMES)).any(axis=1)))
        raise ValueError(f"frame {n0 + bad}: outcome codes must be 0..{N_OUTCOMES - 1}, got {codes[bad].tolist()}")

    def write_totals(self) -> None:
        """At the end of the run: store the per-agent totals and every link window still open."""
        self.totals_dset[...] = self.totals
        self.links.close()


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


def append(blocks: Sequence[tuple[h5py.Dataset, NDArray[Any]]], n0: int) -> None:
    """Grow each dataset along axis 0 and write its block at row ``n0``."""
    for dset, data in blocks:
        dset.resize(n0 + len(data), axis=0)
        dset[n0 : n0 + len(data)] = data


class EventLog:
    """Buffers and datasets of the ``events`` group (rare, so plain lists)."""

    def __init__(self, f: h5py.File, agent_ids: tuple[str, ...], rows: int) -> None:
        g = f.create_group("events", track_order=True)
        self.agent_ids, self.rows = agent_ids, rows
        self.scale = make_scale(g, "event", dtype="i8", unlimited=True, chunk=min(rows, 256))
        self.scale.attrs["long_name"] = "event index, in order of logging"
        var = var_maker(g, self.scale, min(rows, 256))
        self.dsets = {
            "time": var("time", "f8", "s", "event time"),
            "agent": var("agent", STR, None, "agent id, empty for swarm-wide events"),
            "kind": var("kind", STR, None, "event kind"),
            "detail": var("detail", STR, None, "free-form detail"),
        }
        self.time: list[float] = []
        self.agent: list[str] = []
        self.kind: list[str] = []
        self.detail: list[str] = []
        self.written = 0

    def add(self, t: float, agent: int, kind: str, detail: str) -> bool:
        """Buffer one event; return True if a block was written."""
        if not -1 <= agent < len(self.agent_ids):
            raise ValueError(f"event agent must be -1 or 0..{len(self.agent_ids) - 1}, got {agent!r}")
        if not isinstance(kind, str) or not kind or not isinstance(detail, str):
            raise ValueError(f"event kind must be a non-empty str, detail a str; got {kind!r}, {detail!r}")
        self.time.append(float(t))
        self.agent.append(self.agent_ids[agent] if agent >= 0 else "")
        self.kind.append(kind)
        self.detail.append(detail)
        if len(self.time) < self.rows:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Append the buffered events."""
        k, n0 = len(self.time), self.written
        if k == 0:
            return
        blocks = [
            (self.scale, np.arange(n0, n0 + k)),
            (self.dsets["time"], np.asarray(self.time)),
            *((self.dsets[n], str_array(getattr(self, n))) for n in ("agent", "kind", "detail")),
        ]
        append(blocks, n0)
        self.written = n0 + k
        for buf in (self.time, self.agent, self.kind, self.detail):
            buf.clear()


def var_maker(g: h5py.Group, scale: h5py.Dataset, chunk: int) -> Any:
    """A shortcut that makes 1-d variables on ``scale`` with units and long_name."""

    def var(name: str, dtype: Any, units: str | None, long_name: str, **attrs: Any) -> h5py.Dataset:
        dset = make_var(g, name, [scale], dtype=dtype, chunk=chunk)
        set_attrs(dset, {**({"units": units} if units else {}), "long_name": long_name, **attrs})
        return dset

    return var
