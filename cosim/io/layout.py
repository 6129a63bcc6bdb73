"""Low-level h5py layout of a result file: datasets, scales, variables, attributes, the metadata cache.

The calls here are the ones that ``xr.open_dataset(path, engine="h5netcdf")``
reads without warnings: every group has its own dimension scales (a scale's
dataset name is its dimension name), every axis of every variable has a scale
attached, strings are variable-length UTF-8, and booleans become ``int8``.
:class:`Variable` describes a sampled signal of the root group (the groups are
:mod:`cosim.io.samples`', :mod:`cosim.io.frames`' and :mod:`cosim.io.events`'). Only the
recorder and those modules use this one.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from types import MappingProxyType
from typing import Any

import h5py
import numpy as np
from h5py import h5a, h5d, h5ds, h5o, h5p, h5s, h5t
from h5py._hl import filters as h5filters
from h5py._hl.base import array_for_new_object
from numpy.typing import NDArray

from cosim.radio.outcomes import Outcome

CHECKSUM: dict[str, Any] = {"fletcher32": True}
"""HDF5's Fletcher-32 on every chunk: any reader (h5py, h5netcdf, xarray) refuses a damaged chunk."""
GZIP: dict[str, Any] = {"compression": "gzip", "compression_opts": 4, "shuffle": True, **CHECKSUM}
TEXT_CHECKSUM_ATTR = "utf8_crc32"
"""Attribute of every string dataset: CRC-32 of its UTF-8 text (the text lives in HDF5's global heap,
which no filter covers; :func:`text_checksum`)."""
COUNTED = tuple(o for o in Outcome if o is not Outcome.SENDER)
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


_DCPLS: dict[tuple[Any, ...], h5p.PropDCID] = {}


def _dcpl(shape: tuple[int, ...], dtype: np.dtype[Any], chunks: tuple[int, ...] | None,
          maxshape: tuple[int | None, ...] | None, filters: Mapping[str, Any]) -> h5p.PropDCID:
    """The creation property list h5py's ``create_dataset`` makes for these settings, made once per process."""
    strings = h5py.check_string_dtype(dtype) is not None
    key = (shape, dtype.str, strings, chunks, maxshape, tuple(sorted(filters.items())))
    dcpl = _DCPLS.get(key)
    if dcpl is None:
        dcpl = h5filters.fill_dcpl(
            h5p.create(h5p.DATASET_CREATE), shape, dtype, chunks, filters.get("compression"),
            filters.get("compression_opts"), filters.get("shuffle"), filters.get("fletcher32"), maxshape,
            None, None, False)
        dcpl.set_obj_track_times(False)  # h5py's defaults: reproducible files, attribute order untracked
        dcpl.set_attr_creation_order(0)
        _DCPLS[key] = dcpl
    return dcpl


def create_dataset(g: h5py.Group, name: str, dtype: Any, *, shape: tuple[int, ...] | None = None,
                   data: NDArray[Any] | None = None, maxshape: tuple[int | None, ...] | None = None,
                   chunks: tuple[int, ...] | None = None, **filters: Any) -> h5py.Dataset:
    """``g.create_dataset(name, shape, dtype, data, maxshape, chunks, **filters)``, the same dataset.

    Through the low-level API with the property list of each kind of dataset made once:
    h5py's own call costs ~2.5x the HDF5 work (a run creates ~40 datasets).
    """
    dtype = np.dtype(dtype)
    if data is not None:
        data = array_for_new_object(data, specified_dtype=dtype)
        shape = data.shape
    assert shape is not None
    dcpl = _dcpl(shape, dtype, chunks, maxshape, filters)
    unlimited = None if maxshape is None else tuple(h5s.UNLIMITED if m is None else m for m in maxshape)
    dsid = h5d.create(g.id, name.encode("utf-8"), h5t.py_create(dtype, logical=1),
                      h5s.create_simple(shape, unlimited), dcpl=dcpl)
    if data is not None:
        dsid.write(h5s.ALL, h5s.ALL, data)
    return h5py.Dataset(dsid)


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
        d = create_dataset(g, name, dtype, shape=(0,), maxshape=(None,), chunks=(chunk,), **GZIP)
    else:
        assert data is not None
        strings = dtype is None or h5py.check_string_dtype(np.dtype(dtype)) is not None
        # HDF5 filters refuse variable-length data: strings carry TEXT_CHECKSUM_ATTR instead
        filters = {} if strings else {"chunks": data.shape, **CHECKSUM}
        d = create_dataset(g, name, STR if dtype is None else dtype, data=data, **filters)
    if units:
        write_attr(d, "units", units)
    h5ds.set_scale(d.id, name.encode("utf-8"))
    return d


def make_var(g: h5py.Group, name: str, scales: Sequence[h5py.Dataset], *, dtype: Any, chunk: int) -> h5py.Dataset:
    """An empty dataset growing along its first scale, with a scale attached to every axis."""
    fixed = tuple(s.shape[0] for s in scales[1:])
    # gzip on variable-length strings would only compress heap pointers, and HDF5 refuses Fletcher-32 on them
    gzip = {} if h5py.check_string_dtype(np.dtype(dtype)) else GZIP
    d = create_dataset(g, name, dtype, shape=(0, *fixed), maxshape=(None, *fixed), chunks=(chunk, *fixed), **gzip)
    for i, s in enumerate(scales):
        h5ds.attach_scale(d.id, s.id, i)
    return d


def text_checksum(values: Any) -> int:
    """CRC-32 of a string dataset's values (str, bytes or an array of them), in order, each length-prefixed."""
    crc = 0
    for item in np.asarray(values, dtype=object).ravel():
        data = item if isinstance(item, bytes) else str(item).encode("utf-8")
        crc = zlib.crc32(len(data).to_bytes(8, "little") + data, crc)
    return crc


def seal_text(f: h5py.File) -> None:
    """Write :data:`TEXT_CHECKSUM_ATTR` on every string dataset of ``f`` (once its text is final).

    Through the low-level API: h5py's objects cost ~1 ms per dataset, half of a short run's finish.
    """
    key = TEXT_CHECKSUM_ATTR.encode()

    def visit(name: bytes, info: h5o.ObjInfo) -> None:
        if info.type != h5o.TYPE_DATASET:
            return
        dset = h5d.open(f.id, name)
        if dset.get_type().get_class() != h5t.STRING:
            return
        values = np.empty(dset.get_space().shape, dtype=STR)
        if values.size:
            dset.read(h5s.ALL, h5s.ALL, values, mtype=h5t.py_create(STR))
        if h5a.exists(dset, key):
            h5a.delete(dset, key)
        h5a.create(dset, key, h5t.STD_I64LE, h5s.create(h5s.SCALAR)).write(np.array(text_checksum(values), "<i8"))

    h5o.visit(f.id, visit, info=True)


def publish(part: Path, final: Path) -> None:
    """fsync the closed, complete ``part`` and rename it to ``final``.

    If that fails, the ``.part`` is marked ``failed`` first (it must not say complete: it never became
    the result; if even that fails, no reader takes a ``.part`` anyway) and the OSError is raised.
    """
    try:
        with open(part, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(part, final)
    except OSError as exc:
        with h5py.File(part, "r+") as f:
            f.attrs["error_message"] = f"the final rename to {final} failed: {exc}"[:4000]
            f.attrs["status"] = "failed"
        raise


def attr_value(key: str, value: Any) -> Any:
    """Check one attribute value and convert it to what both HDF5 and netCDF accept."""
    if isinstance(value, bool | np.bool_):
        return np.int8(value)  # h5py stores bool as an HDF5 enum, which is not valid netCDF
    if isinstance(value, int) and not -(2**63) <= value < 2**63:
        raise ValueError(f"attribute {key!r}: int outside int64 (store it as a str), got {value!r}")
    if isinstance(value, str):
        return str(value)  # a StrEnum member as its plain str: h5py cannot store the subclass
    if isinstance(value, int | float | np.integer | np.floating):
        return value
    if isinstance(value, np.ndarray | list | tuple):
        arr = np.asarray(value)
        if arr.dtype.kind in "iuf" and arr.ndim == 1:
            return arr
    raise ValueError(f"attribute {key!r}: need a str, a number or a 1-d numeric array, got {value!r}")


def set_attrs(obj: h5py.File | h5py.Group | h5py.Dataset, attrs: Mapping[str, Any]) -> None:
    """Write checked attributes on a file, group or dataset."""
    for key, value in attrs.items():
        write_attr(obj, key, attr_value(key, value))


def write_attr(obj: h5py.File | h5py.Group | h5py.Dataset, key: str, value: Any) -> None:
    """``obj.attrs[key] = value``, the same attribute, through the low-level API (a third of h5py's cost)."""
    data = array_for_new_object(value)
    name = key.encode("utf-8")
    if h5a.exists(obj.id, name):
        h5a.delete(obj.id, name)
    attr = h5a.create(obj.id, name, h5t.py_create(data.dtype, logical=True), h5s.create_simple(data.shape))
    try:
        attr.write(data, mtype=h5t.py_create(data.dtype))
    finally:
        attr.close()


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
    """Number of datasets in ``f`` whose first axis is unlimited.

    Visited through the low-level API: h5py's ``visititems`` builds an object
    per item and took 5 ms of a 50 ms run's set-up.
    """
    found = 0

    def count(name: bytes, info: h5o.ObjInfo) -> None:
        nonlocal found
        if info.type == h5o.TYPE_DATASET:
            dims = h5d.open(f.id, name).get_space().get_simple_extent_dims(maxdims=True)
            if dims and dims[0] == h5s.UNLIMITED:
                found += 1

    h5o.visit(f.id, count, info=True)
    return found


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
    """Link-table layout (:mod:`cosim.io.links`): window length, s, and the most rows written."""

    window_s: float = 1.0
    max_rows: int = 5_000_000  # ~100 MB before compression; a range-limited N = 1000 minute is ~6e5


def append(blocks: Sequence[tuple[h5py.Dataset, NDArray[Any]]], n0: int) -> None:
    """Grow each dataset along axis 0 and write its block at row ``n0``.

    Numeric blocks go through h5py's low-level calls (extent, hyperslab,
    write): the same bytes in the same chunks as ``dset[n0:n0 + k] = data``,
    at less than half of its ~0.2 ms of Python per call.
    """
    for dset, data in blocks:
        k = len(data)
        if k == 0:
            continue
        if data.dtype.kind not in "biuf":  # strings: h5py's own conversion
            dset.resize(n0 + k, axis=0)
            dset[n0 : n0 + k] = data
            continue
        data = np.ascontiguousarray(data)
        dset.id.set_extent((n0 + k, *data.shape[1:]))
        file_space = dset.id.get_space()
        file_space.select_hyperslab((n0, *(0 for _ in data.shape[1:])), data.shape)
        dset.id.write(h5s.create_simple(data.shape), file_space, data)


def var_maker(g: h5py.Group, scale: h5py.Dataset, chunk: int) -> Any:
    """A shortcut that makes 1-d variables on ``scale`` with units and long_name."""

    def var(name: str, dtype: Any, units: str | None, long_name: str, **attrs: Any) -> h5py.Dataset:
        dset = make_var(g, name, [scale], dtype=dtype, chunk=chunk)
        set_attrs(dset, {**({"units": units} if units else {}), "long_name": long_name, **attrs})
        return dset

    return var
