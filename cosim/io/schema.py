"""What a result's datasets must look like, checked before any of them is used.

:func:`first_problem` visits every dataset of an open result file once: it reads
the data (so that HDF5 verifies each chunk's Fletcher-32), compares the text of
string datasets with their CRC-32 (:func:`cosim.io.layout.text_checksum`), and
checks dimensions and dtype against :data:`SCHEMA` (datasets it does not list,
such as a model's extra variables, must be numeric, with every axis on a
dimension scale of its length; root ones must start with ``time``). A file this
process wrote (:func:`mark_written`) needs only the structure checked: its data
are what the process wrote (a sweep worker summarises each run it just made).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py

from cosim.io.layout import COUNTED, TEXT_CHECKSUM_ATTR, text_checksum

READ_ERRORS = (OSError, KeyError, RuntimeError, ValueError, TypeError)
"""What h5py, h5netcdf and xarray raise on a damaged file."""

AGENT, AXIS = ("time", "agent"), ("time", "agent", "axis")
SCHEMA: dict[str, tuple[tuple[str, ...], str]] = {
    "time": (("time",), "f"), "agent": (("agent",), "s"), "axis": (("axis",), "s"),
    "position": (AXIS, "f"), "velocity": (AXIS, "f"), "setpoint": (AXIS, "f"),
    "phase": (AGENT, "f"), "hidden_phase": (AGENT, "f"), "status": (AGENT, "i"),
    "radio/frame": (("frame",), "i"), "radio/agent": (("agent",), "s"), "radio/outcome_code": (("outcome_code",), "s"),
    "radio/tx_start": (("frame",), "f"), "radio/tx_end": (("frame",), "f"), "radio/sender": (("frame",), "i"),
    "radio/payload_bytes": (("frame",), "i"), "radio/outcome": (("frame", "agent"), "i"),
    "radio/agent_outcome_counts": (("agent", "outcome_code"), "i"),
    **{f"radio/n_{o.name.lower()}": (("frame",), "i") for o in COUNTED},
    "radio/link": (("link",), "i"),
    **{f"radio/link_{c}": (("link",), "i") for c in ("window", "sender", "receiver", "heard", "delivered")},
    "events/event": (("event",), "i"), "events/time": (("event",), "f"),
    "events/agent": (("event",), "s"), "events/kind": (("event",), "s"), "events/detail": (("event",), "s"),
}
"""Dataset path -> (dimension names, dtype kind: "f" float, "i" integer, "s" string)."""
DAMAGED = "damaged: "  # marks a dataset problem that is damage, not a layout mismatch
FileKey = tuple[str, int, int, int]
WRITTEN_HERE: set[FileKey] = set()
"""Result files this process wrote and closed, by :func:`file_key` (so a later change is a new key)."""


def file_key(path: Path) -> FileKey | None:
    """A file as it is now: (resolved path, inode, size, mtime in ns); None if it cannot be stat'ed."""
    try:
        stat = path.stat()
    except OSError:
        return None
    return (str(path.resolve()), stat.st_ino, stat.st_size, stat.st_mtime_ns)


def mark_written(path: Path) -> None:
    """Note that this process wrote ``path`` as it is now (the recorder calls it on a finished result)."""
    key = file_key(path)
    if key is not None:
        WRITTEN_HERE.add(key)


def first_problem(f: h5py.File, dims: dict[str, tuple[str, ...]] | None = None, *,
                  read_data: bool = True) -> str | None:
    """The first thing wrong with ``f``: "damaged file: ..." or "not a usable result: dataset NAME: ...", or None.

    ``dims``, if given, receives the dimension names of every dataset checked (by path);
    ``read_data=False`` checks the structure only (no data read, no checksum compared).
    """
    found: list[str] = []
    seen = {} if dims is None else dims

    def visit(name: str, obj: Any) -> bool | None:
        if isinstance(obj, h5py.Dataset):
            try:
                problem = _dataset_problem(name, obj, seen, read_data)
            except READ_ERRORS as exc:  # e.g. its dimension scales were replaced or are damaged
                problem = f"{DAMAGED}its metadata cannot be read ({' '.join(str(exc).split())[:200]})"
            if problem is not None:
                damaged = problem.startswith(DAMAGED)
                found.append(f"{'damaged file' if damaged else 'not a usable result'}: dataset {name}: "
                             f"{problem.removeprefix(DAMAGED)}")
                return True  # stops the visit
        return None

    try:
        f.visititems(visit)
    except READ_ERRORS as exc:  # a damaged object header or link: the visit itself fails
        return f"damaged file: its structure cannot be read ({' '.join(str(exc).split())[:200]})"
    return found[0] if found else None


def _dataset_problem(name: str, dset: h5py.Dataset, seen: dict[str, tuple[str, ...]], read_data: bool) -> str | None:
    kind = "s" if h5py.check_string_dtype(dset.dtype) is not None else dset.dtype.kind.replace("u", "i")
    if read_data:
        try:
            data = dset[()]
        except READ_ERRORS as exc:
            return f"{DAMAGED}its data fail their checksum or cannot be read ({' '.join(str(exc).split())[:200]})"
        stored = dset.attrs.get(TEXT_CHECKSUM_ATTR) if kind == "s" else None
        if stored is not None and int(stored) != text_checksum(data):
            return f"{DAMAGED}its text fails its CRC-32"
    if name.startswith("provenance/"):
        if kind != "s" or dset.shape != ():
            return f"expected a scalar string, got {_described(dset)}"
        seen[name] = ()
        return None
    dims = dims_of(dset)
    if isinstance(dims, str):
        return dims
    seen[name] = dims
    expected = SCHEMA.get(name)
    if expected is not None and (dims, kind) != expected:
        want = f"{'x'.join(expected[0])} of kind {expected[1]!r}"
        return f"expected {want}, got {'x'.join(dims) or 'no dimensions'} of kind {kind!r} ({_described(dset)})"
    if expected is None and (kind not in "fi" or ("/" not in name and dims[:1] != ("time",))):
        return f"expected a numeric variable on (time, ...), got {_described(dset)}"
    return None


def dims_of(dset: h5py.Dataset) -> tuple[str, ...] | str:
    """The dimension name of every axis (a scale is its own), or what is wrong with them."""
    if dset.is_scale:
        if dset.ndim != 1:
            return f"a dimension scale must be 1-D ({_described(dset)})"
        return (dset.name.rsplit("/", 1)[-1],)
    names = []
    for axis, dim in enumerate(dset.dims):
        if len(dim) != 1:
            return f"axis {axis} must have exactly one dimension scale, has {len(dim)} ({_described(dset)})"
        scale = dim[0]
        if scale.shape[0] != dset.shape[axis]:
            return (f"axis {axis} has {dset.shape[axis]} entries but its dimension {scale.name} has {scale.shape[0]} "
                    f"({_described(dset)})")
        names.append(scale.name.rsplit("/", 1)[-1])
    return tuple(names)


def _described(dset: h5py.Dataset) -> str:
    return f"shape {dset.shape}, dtype {dset.dtype}"
