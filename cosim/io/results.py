"""Check and read the HDF5 result files that :mod:`cosim.io.recorder` writes.

Every reader checks the file first: a ``.part`` file, a run that did not
complete, a file from another tool or another layout version, a truncated
or damaged file, an empty file and a directory are all refused with a
:class:`ResultError` whose message is one line and whose ``exit_code`` is the
CLI's "not a usable result file" (5). A file that passes the check but whose
data HDF5 cannot read back (a damaged chunk) is refused the same way when it
is loaded.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import xarray as xr

import cosim
from cosim.core.messages import one_line
from cosim.io.recorder import SCHEMA_VERSION
from cosim.io.schema import READ_ERRORS, WRITTEN_HERE, FileKey, file_key, first_problem

SUPPORTED_SCHEMA_VERSIONS = frozenset({SCHEMA_VERSION})
EXIT_NOT_A_RESULT = 5
REQUIRED_ATTRS = ("schema_version", "status", "cosim_version")
READABLE_STATUSES = ("complete", "aborted")
"""``aborted``: a flight log of a flight that ended early, whole up to there (``error_message`` says why)."""
REQUIRED_NODES = ("time", "agent", "radio", "events")
RUN_VARIABLES: Mapping[str, Sequence[str]] = {
    "": ("position", "phase", "status"),
    "radio": ("tx_start", "tx_end", "sender"),
    "events": ("time", "agent", "kind"),
}
"""What every model's ``cosim run`` result holds and the commands read (group -> datasets)."""
PART_HINTS = {
    "running": "the run was killed or is still writing",
    "unknown": "HDF5 cannot read it: the run was probably killed mid-write",
    "complete": "the run finished but the file was never renamed",
}


class ResultError(Exception):
    """A file that is not a usable cosim result; ``exit_code`` is for the CLI."""

    def __init__(self, message: str, exit_code: int = EXIT_NOT_A_RESULT) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def check_result(path: str | Path, require: Mapping[str, Sequence[str]] | None = None) -> None:
    """Refuse anything but a complete cosim result file of a supported layout.

    Parameters
    ----------
    path : the file to check.
    require : datasets the caller will read, per group (``""`` is the root),
        e.g. :data:`RUN_VARIABLES`; none beyond the layout's own by default.

    Raises
    ------
    ResultError
        With a one-line reason: missing, a directory, ``.part``, not HDF5
        (empty, text), unreadable or truncated, not written by cosim,
        unsupported ``schema_version``, ``status`` other than ``"complete"``
        or ``"aborted"`` (a flight log whose flight ended early),
        or a required dataset missing.
    """
    path = Path(path)
    key = file_key(path)
    known = None if key is None else _VERIFIED.get(key)
    if known is not None:  # checked whole before and unchanged since
        _check_datasets(path, require or {}, known)
        return
    if path.is_dir():
        raise ResultError(f"{path}: is a directory, not a result file")
    if not path.is_file():
        raise ResultError(f"{path}: no such file")
    if path.name.endswith(".part"):
        status = _status_of_part(path)
        hint = f"; {PART_HINTS[status]}" if status in PART_HINTS else ""
        raise ResultError(f"{path}: incomplete run, status={status} (a .part file is never a result{hint})")
    attrs, nodes = _read_header(path)
    missing = [a for a in REQUIRED_ATTRS if a not in attrs]
    if missing:
        raise ResultError(f"{path}: not a cosim result (no root attribute {', '.join(missing)})")
    version = attrs["schema_version"]
    if version not in SUPPORTED_SCHEMA_VERSIONS:
        supported = ", ".join(str(v) for v in sorted(SUPPORTED_SCHEMA_VERSIONS))
        raise ResultError(f"{path}: schema_version {version!r} is not supported (this cosim "
                          f"{cosim.__version__} reads {supported}; the file was written by cosim "
                          f"{attrs['cosim_version']}{_skew(version)})")
    status = attrs["status"]
    if status not in READABLE_STATUSES:
        reason = f": {attrs['error_message']}" if "error_message" in attrs else ""
        raise ResultError(f"{path}: run did not complete, status={status}{reason}")
    absent = [n for n in REQUIRED_NODES if n not in nodes]
    if absent:
        raise ResultError(f"{path}: not a cosim result (missing {', '.join(absent)})")
    _check_datasets(path, require or {}, _verify(path))


_VERIFIED: dict[FileKey, dict[str, tuple[str, ...]]] = {}
"""Files verified in this process, by (path, inode, size, mtime), with every dataset's dimension names:
every reader checks, each file is checked once."""


def _verify(path: Path) -> dict[str, tuple[str, ...]]:
    """Every dataset read (checksums) and checked against the schema (:mod:`cosim.io.schema`); their dims."""
    key = file_key(path)
    if key is None:
        raise ResultError(f"{path}: no such file")
    known = _VERIFIED.get(key)
    if known is not None:
        return known
    dims: dict[str, tuple[str, ...]] = {}
    try:
        with h5py.File(path, "r") as f:
            problem = first_problem(f, dims, read_data=key not in WRITTEN_HERE)
    except READ_ERRORS as exc:
        raise ResultError(f"{path}: damaged HDF5 file: {one_line(exc, 300)}") from None
    if problem is not None:
        raise ResultError(f"{path}: {problem}")
    _VERIFIED[key] = dims
    return dims


def _skew(version: Any) -> str:
    if not isinstance(version, int):
        return ""
    newest = max(SUPPORTED_SCHEMA_VERSIONS)
    return ": upgrade cosim to read it" if version > newest else ": an older layout; rerun the config"


def _check_datasets(path: Path, require: Mapping[str, Sequence[str]], dims: Mapping[str, tuple[str, ...]]) -> None:
    """Refuse the file if a required dataset is not among those its check found (``dims``, by path)."""
    missing = [f"{group}/{name}".lstrip("/") for group, names in require.items() for name in names
               if f"{group}/{name}".lstrip("/") not in dims]
    if missing:
        raise ResultError(f"{path}: not a usable result (no dataset {', '.join(missing)})")


def _read_header(path: Path) -> tuple[dict[str, Any], set[str]]:
    """Root attributes and top-level names, or a ResultError if HDF5 cannot read the file."""
    if not h5py.is_hdf5(path):
        raise ResultError(f"{path}: not an HDF5 file")
    try:
        with h5py.File(path, "r") as f:
            return _plain_attrs(f.attrs), set(f.keys())
    except READ_ERRORS as exc:
        # HDF5 reports a truncated or damaged file as OSError on open
        raise ResultError(f"{path}: unreadable HDF5 file (truncated or damaged?): {one_line(exc, 300)}") from None


def _status_of_part(path: Path) -> str:
    try:
        with h5py.File(path, "r") as f:
            return str(f.attrs.get("status", "unknown"))
    except READ_ERRORS:
        return "unknown"


def open_dataset(path: str | Path, group: str | None = None) -> xr.Dataset:
    """Check the file, then load the root or one group into memory and close the file.

    Parameters
    ----------
    path : a complete result file.
    group : None for the sampled state, ``"radio"``, ``"events"`` or ``"provenance"``.

    Raises
    ------
    ResultError
        If the file is not a usable result, the group does not exist or
        its data cannot be read back (a damaged file).
    """
    check_result(path)
    dims = _verify(Path(path))  # known by now: the check verified the file
    try:
        with h5py.File(path, "r") as f:
            node = f if group is None else f.get(group)
            if not isinstance(node, h5py.Group):
                raise ResultError(f"{path}: no group {group!r} in the file")
            return _load_group(node, "" if group is None else f"{group}/", dims)
    except READ_ERRORS as exc:
        where = group or "the root group"
        raise ResultError(f"{path}: damaged file, cannot read {where}: {one_line(exc, 300)}") from None


def _load_group(group: h5py.Group, prefix: str, dims: Mapping[str, tuple[str, ...]]) -> xr.Dataset:
    """The group's datasets in memory as ``xr.open_dataset(engine="h5netcdf", decode_timedelta=False)`` gives them.

    Read with h5py, with the dimension names the file's check found (``dims`` by
    dataset path; ``prefix`` is the group's): h5netcdf spends ~0.1 s per file on
    per-variable metadata, more than a short run costs. A dataset named as its own
    dimension is that dimension's scale, i.e. a coordinate.
    """
    coords: dict[str, xr.Variable] = {}
    data: dict[str, xr.Variable] = {}
    for name, dset in group.items():
        if not isinstance(dset, h5py.Dataset):
            continue
        axes = dims[prefix + name]
        string = h5py.check_string_dtype(dset.dtype) is not None
        values = np.asarray(dset.asstr()[()], dtype=str) if string else dset[()]
        attrs = _plain_attrs(dset.attrs, decode_only=True, skip=_NETCDF_BOOKKEEPING)
        (coords if axes == (name,) else data)[name] = xr.Variable(axes, values, attrs, fastpath=True)
    return xr.Dataset(data, coords, attrs=_plain_attrs(group.attrs, decode_only=True))


_NETCDF_BOOKKEEPING = frozenset({"CLASS", "NAME", "DIMENSION_LIST", "REFERENCE_LIST", "_Netcdf4Dimid",
                                 "_Netcdf4Coordinates", "_nc3_strict"})
"""Attributes of the dimension-scale machinery, which xarray does not show either."""


def open_radio(path: str | Path) -> xr.Dataset:
    """The frame log: one row per frame, dims ``frame``, ``agent``, ``outcome_code``."""
    return open_dataset(path, "radio")


def open_events(path: str | Path) -> xr.Dataset:
    """The event log: one row per event, dim ``event``."""
    return open_dataset(path, "events")


def read_attrs(path: str | Path, *, check: bool = True) -> dict[str, Any]:
    """Root attributes as plain Python values; ``check=False`` also reads ``.part`` files."""
    path = Path(path)
    if check:
        check_result(path)
        with h5py.File(path, "r") as f:
            return _plain_attrs(f.attrs)
    return _read_header(path)[0]


def read_provenance(path: str | Path, *, check: bool = True) -> dict[str, str]:
    """The ``/provenance`` strings (empty if the run wrote none)."""
    path = Path(path)
    if check:
        check_result(path)
    else:
        _read_header(path)
    try:
        with h5py.File(path, "r") as f:
            group = f.get("provenance")
            if group is None:
                return {}
            return {key: group[key].asstr()[()] for key in group}
    except READ_ERRORS as exc:
        raise ResultError(f"{path}: damaged file, cannot read the provenance: {one_line(exc, 300)}") from None


def _plain_attrs(attrs: h5py.AttributeManager, *, decode_only: bool = False,
                 skip: frozenset[str] = frozenset()) -> dict[str, Any]:
    """Attributes but ``skip`` (never read), text decoded; NumPy values as Python ones unless ``decode_only``."""
    out: dict[str, Any] = {}
    for key in attrs:
        if key in skip:
            continue
        value = attrs[key]
        if isinstance(value, bytes):
            value = value.decode("utf-8", "replace")
        elif not decode_only and isinstance(value, np.generic | np.ndarray):
            value = value.tolist()
        out[key] = value
    return out
