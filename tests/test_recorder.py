"""Tests of the HDF5 recorder: layout, blocks, counts, finalisation, validation."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
import xarray as xr

from cosim.core.state import STATUS_MEANINGS
from cosim.io import layout, provenance
from cosim.io.recorder import SCHEMA_VERSION, Recorder, Variable
from cosim.radio.outcomes import FLAG_MEANINGS, N_OUTCOMES, Outcome

IDS = ("cf1", "cf2", "cf3", "cf4", "cf5")
VARIABLES = (
    Variable("position", ("agent", "axis"), "f8", "m", "true position, world frame"),
    Variable("phase", ("agent",), "f8", "rad", "primary phase"),
    Variable(
        "status",
        ("agent",),
        "i1",
        None,
        "agent status",
        {"flag_values": [0, 1, 2], "flag_meanings": STATUS_MEANINGS},
    ),
)
ROOT = {"title": "test run", "seed_entropy": str(2**100 + 7), "name": "unit"}


def make(path: Path, *, matrix: bool = True, rows: int = 1000) -> Recorder:
    """A recorder with the three test variables."""
    return Recorder(path, IDS, VARIABLES, store_outcome_matrix=matrix, root_attrs=ROOT, flush_rows=rows)


def row(k: int) -> dict[str, np.ndarray]:
    """Distinct, reproducible values for sample number k."""
    pos = np.arange(15, dtype=float).reshape(5, 3) + k
    return {"position": pos, "phase": np.full(5, 0.01 * k), "status": np.full(5, k % 3, dtype="i1")}


def outcomes_for(k: int, rng: np.random.Generator) -> tuple[int, np.ndarray]:
    """A random outcome vector with the sender's own code set."""
    codes = rng.integers(0, 6, size=5).astype(np.int8)
    sender = k % 5
    codes[sender] = Outcome.SENDER
    return sender, codes


def write_run(path: Path, n_rows: int, n_frames: int, *, matrix: bool = True, rows: int = 1000) -> np.ndarray:
    """Write and finish a run; return the outcome matrix that was logged."""
    rng = np.random.default_rng(1)
    logged = np.zeros((n_frames, 5), dtype=np.int8)
    with make(path, matrix=matrix, rows=rows) as rec:
        for k in range(n_rows):
            rec.sample(0.05 * k, row(k))
        for k in range(n_frames):
            sender, logged[k] = outcomes_for(k, rng)
            rec.frame(0.001 * k, 0.001 * k + 0.0005, sender, 20 + k % 10, logged[k])
        rec.event(1.5, 2, "fail", "mode=land")
        rec.event(2.5, -1, "gust", "")
        rec.finish({"wall_time_s": 0.25})
    return logged


def test_round_trip_root(tmp_path: Path) -> None:
    """Sampled values, dims, coordinates and units come back as written."""
    path = tmp_path / "run.h5"
    write_run(path, 30, 0)
    with xr.open_dataset(path, engine="h5netcdf", decode_timedelta=False) as ds:
        assert ds.position.dims == ("time", "agent", "axis")
        assert ds.phase.dims == ("time", "agent")
        assert list(ds.agent.values) == list(IDS)
        assert list(ds.axis.values) == ["x", "y", "z"]
        np.testing.assert_array_equal(ds.time.values, 0.05 * np.arange(30))
        for k in (0, 17, 29):
            np.testing.assert_array_equal(ds.position.values[k], row(k)["position"])
            np.testing.assert_array_equal(ds.status.values[k], row(k)["status"])
        assert ds.status.dtype == np.int8
        assert (ds.position.attrs["units"], ds.phase.attrs["units"], ds.time.attrs["units"]) == ("m", "rad", "s")
        assert "units" not in ds.status.attrs
        assert ds.status.attrs["flag_meanings"] == STATUS_MEANINGS
        assert ds.status.attrs["flag_values"].dtype == np.int8  # CF: same type as the variable
        assert ds.encoding["unlimited_dims"] == {"time"}
        assert ds.attrs["status"] == "complete"
        assert ds.attrs["schema_version"] == SCHEMA_VERSION
        assert ds.attrs["seed_entropy"] == ROOT["seed_entropy"]
        assert ds.attrs["created_utc"].endswith("Z") and ds.attrs["finished_utc"].endswith("Z")


@pytest.mark.parametrize("n", [0, 7])
def test_xarray_opens_every_group_without_warnings(tmp_path: Path, n: int) -> None:
    """Root, radio and events open with warnings as errors, also when empty."""
    path = tmp_path / "run.h5"
    write_run(path, n, n)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for group in (None, "radio", "events"):
            with xr.open_dataset(path, engine="h5netcdf", group=group) as ds:
                ds.load()
                assert ds.sizes


def test_blocks_keep_every_row_in_order(tmp_path: Path) -> None:
    """More rows than flush_rows: every sample, frame and event is present, in order."""
    path = tmp_path / "run.h5"
    logged = write_run(path, 2500, 2500, rows=1000)
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["time"][:], 0.05 * np.arange(2500))
        np.testing.assert_array_equal(f["position"][:, 0, 0], np.arange(2500, dtype=float))
        np.testing.assert_array_equal(f["radio/frame"][:], np.arange(2500))
        np.testing.assert_array_equal(f["radio/tx_start"][:], 0.001 * np.arange(2500))
        np.testing.assert_array_equal(f["radio/outcome"][:], logged)
        np.testing.assert_array_equal(f["radio/payload_bytes"][:], 20 + np.arange(2500) % 10)
        assert f["position"].chunks[0] <= 1000 and f["position"].compression == "gzip"


def test_events_layout(tmp_path: Path) -> None:
    """Events keep time, agent id (empty for swarm-wide), kind and detail."""
    path = tmp_path / "run.h5"
    write_run(path, 1, 0)
    with xr.open_dataset(path, engine="h5netcdf", group="events") as ds:
        assert list(ds.agent.values) == ["cf3", ""]
        assert list(ds.kind.values) == ["fail", "gust"]
        assert list(ds.detail.values) == ["mode=land", ""]
        np.testing.assert_array_equal(ds.time.values, [1.5, 2.5])
        assert ds.time.attrs["units"] == "s"


@pytest.mark.parametrize("matrix", [True, False])
def test_outcome_matrix_present_or_omitted(tmp_path: Path, matrix: bool) -> None:
    """The matrix and its flag attributes exist only when asked for; counts always."""
    path = tmp_path / "run.h5"
    write_run(path, 1, 10, matrix=matrix)
    with xr.open_dataset(path, engine="h5netcdf", group="radio") as ds:
        assert ds.attrs["outcome_matrix"] == ("full" if matrix else "omitted")
        assert ("outcome" in ds) is matrix
        assert "agent_outcome_counts" in ds and "n_delivered" in ds
        assert list(ds.outcome_code.values) == FLAG_MEANINGS.split()
        if matrix:
            assert ds.outcome.dims == ("frame", "agent") and ds.outcome.dtype == np.int8
            assert ds.outcome.attrs["flag_meanings"] == FLAG_MEANINGS
            np.testing.assert_array_equal(ds.outcome.attrs["flag_values"], np.arange(N_OUTCOMES))


def test_counts_per_frame_and_per_agent(tmp_path: Path) -> None:
    """n_<outcome> per frame and agent_outcome_counts match the logged codes."""
    path = tmp_path / "run.h5"
    logged = write_run(path, 1, 2345, matrix=False, rows=1000)
    with xr.open_dataset(path, engine="h5netcdf", group="radio") as ds:
        for o in Outcome:
            if o is Outcome.SENDER:
                assert "n_sender" not in ds
                continue
            np.testing.assert_array_equal(ds[f"n_{o.name.lower()}"].values, (logged == o).sum(axis=1))
        expected = np.stack([(logged == o).sum(axis=0) for o in Outcome], axis=1)
        np.testing.assert_array_equal(ds.agent_outcome_counts.values, expected)
        assert ds.agent_outcome_counts.dims == ("agent", "outcome_code")
        np.testing.assert_array_equal(ds.sender.values, np.arange(2345) % 5)
        assert ds.sender.attrs["index_of"] == "agent"


def test_finish_renames_and_writes_status_last(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """finish() writes status='complete' as the last root attribute, then renames."""
    path = tmp_path / "run.h5"
    written: list[tuple[str, object]] = []
    original = layout.write_attr

    def spy(obj: h5py.File, key: str, value: object) -> None:
        written.append((key, value))
        original(obj, key, value)

    rec = make(path)
    rec.sample(0.0, row(0))
    assert rec.part_path == tmp_path / "run.h5.part" and rec.part_path.exists() and not path.exists()
    monkeypatch.setattr(layout, "write_attr", spy)
    assert rec.finish({"n_samples": rec.n_samples}) == path
    monkeypatch.undo()
    assert written[-1] == ("status", "complete")
    assert ("n_samples", 1) in written
    assert path.exists() and not rec.part_path.exists()
    with pytest.raises(RuntimeError, match="closed"):
        rec.sample(1.0, row(1))


def test_abort_keeps_part_readable(tmp_path: Path) -> None:
    """abort() leaves the .part with the status and every row up to then."""
    path = tmp_path / "run.h5"
    rec = make(path, rows=100)
    for k in range(250):
        rec.sample(float(k), row(k))
    rec.frame(0.0, 0.001, 0, 10, np.array([6, 0, 0, 1, 3], dtype=np.int8))
    assert rec.abort("interrupted", "KeyboardInterrupt()") == rec.part_path
    assert not path.exists()
    with h5py.File(rec.part_path, "r") as f:
        assert f.attrs["status"] == "interrupted"
        assert f.attrs["error_message"] == "KeyboardInterrupt()"
        assert f["time"].shape == (250,)
        np.testing.assert_array_equal(f["radio/agent_outcome_counts"][1], [1] + [0] * (N_OUTCOMES - 1))


@pytest.mark.parametrize(("exc", "status"), [(RuntimeError("boom"), "failed"), (KeyboardInterrupt(), "interrupted")])
def test_context_manager_aborts_and_reraises(tmp_path: Path, exc: BaseException, status: str) -> None:
    """An exception inside the with-block marks the .part and propagates."""
    path = tmp_path / "run.h5"
    with pytest.raises(type(exc)):
        with make(path) as rec:
            rec.sample(0.0, row(0))
            raise exc
    with h5py.File(rec.part_path, "r") as f:
        assert f.attrs["status"] == status
        assert f.attrs["error_message"] == repr(exc)
        assert f["time"].shape == (1,)


def test_existing_final_file_untouched_by_failed_run(tmp_path: Path) -> None:
    """A failed run with the same final path never modifies the existing file."""
    path = tmp_path / "run.h5"
    path.write_bytes(b"previous result")
    before = path.stat()
    (tmp_path / "run.h5.part").write_bytes(b"stale part")  # a stale .part is simply overwritten
    with pytest.raises(ValueError):
        with make(path) as rec:
            rec.sample(0.0, row(0))
            rec.sample(1.0, {"phase": np.zeros(5)})
    assert path.read_bytes() == b"previous result"
    assert path.stat().st_mtime_ns == before.st_mtime_ns
    assert h5py.is_hdf5(rec.part_path)


def test_blocks_survive_a_kill(tmp_path: Path) -> None:
    """A process that dies without closing leaves every flushed block readable."""
    path = tmp_path / "run.h5"
    code = f"""
import os, numpy as np
from cosim.io.recorder import Recorder, Variable
rec = Recorder({str(path)!r}, ["a", "b"], [Variable("phase", ("agent",), "f8", "rad", "phase")],
               store_outcome_matrix=True, root_attrs={{}}, flush_rows=100)
for k in range(250):
    rec.sample(float(k), {{"phase": np.full(2, float(k))}})
os._exit(0)
"""
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    with h5py.File(tmp_path / "run.h5.part", "r") as f:
        assert f.attrs["status"] == "running"
        np.testing.assert_array_equal(f["phase"][:, 1], np.arange(200, dtype=float))


def test_sample_validation(tmp_path: Path) -> None:
    """Missing, unknown, misshapen or mistyped variables and going back in time are refused."""
    rec = make(tmp_path / "run.h5")
    rec.sample(1.0, row(0))
    bad_shape = {**row(1), "phase": np.zeros(4)}
    with pytest.raises(ValueError, match=r"'phase'.*\(5,\).*\(4,\)"):
        rec.sample(2.0, bad_shape)
    with pytest.raises(ValueError, match=r"missing \['status'\]"):
        rec.sample(2.0, {k: v for k, v in row(1).items() if k != "status"})
    with pytest.raises(ValueError, match=r"unknown \['speed'\]"):
        rec.sample(2.0, {**row(1), "speed": np.zeros(5)})
    with pytest.raises(ValueError, match="'status'.*int8.*float64"):
        rec.sample(2.0, {**row(1), "status": np.zeros(5)})
    with pytest.raises(ValueError, match=r"t=0\.5 after t=1\.0"):
        rec.sample(0.5, row(1))
    rec.sample(1.0, row(1))  # equal times are allowed
    assert rec.n_samples == 2
    rec.abort("failed", "test")


def test_frame_and_event_validation(tmp_path: Path) -> None:
    """Bad frames and events raise ValueError naming the values."""
    rec = make(tmp_path / "run.h5", rows=2)
    ok = np.array([6, 0, 0, 0, 0], dtype=np.int8)
    with pytest.raises(ValueError, match="sender=5"):
        rec.frame(0.0, 0.1, 5, 10, ok)
    with pytest.raises(ValueError, match="tx_start=0.2, tx_end=0.1"):
        rec.frame(0.2, 0.1, 0, 10, ok)
    with pytest.raises(ValueError, match=r"shape \(5,\).*\(4,\)"):
        rec.frame(0.0, 0.1, 0, 10, ok[:4])
    with pytest.raises(ValueError, match="agent must be -1"):
        rec.event(0.0, 9, "fail")
    rec.frame(0.0, 0.1, 0, 10, ok)
    with pytest.raises(ValueError, match=r"frame 1: outcome codes.*\[6, 9, 0, 0, 0\]"):
        rec.frame(0.0, 0.1, 0, 10, np.array([6, 9, 0, 0, 0], dtype=np.int8))
    rec.abort("failed", "test")


def test_constructor_validation(tmp_path: Path) -> None:
    """Reserved or unstorable attributes, bad variables and ids are refused before any file exists."""
    path = tmp_path / "run.h5"
    cases = [
        ({"root_attrs": {"status": "x"}}, "written by the recorder"),
        ({"root_attrs": {"seed": 2**100}}, "int64"),
        ({"root_attrs": {"schema_version": 99}}, "schema_version"),
        ({"agent_ids": ["a", "a"]}, "unique"),
        ({"variables": [Variable("time", ("agent",), "f8", "s", "t")]}, "reserved"),
        ({"variables": [Variable("v", ("space",), "f8", "m", "v")]}, "dims"),
        ({"variables": [Variable("v", ("agent",), "?", None, "v")]}, "dtype"),
        ({"variables": [Variable("v", ("agent",), "nonsense", None, "v")]}, "dtype"),
        ({"variables": [Variable("v", ("agent",), "f8", None, "v", {"bad": None})]}, "attribute 'bad'"),
        ({"flush_rows": 0}, "flush_rows"),
    ]
    for change, message in cases:
        kwargs = {"agent_ids": IDS, "variables": VARIABLES, "root_attrs": ROOT, **change}
        with pytest.raises(ValueError, match=message):
            Recorder(path, kwargs.pop("agent_ids"), kwargs.pop("variables"), store_outcome_matrix=True, **kwargs)
    assert not (tmp_path / "run.h5.part").exists()
    with pytest.raises(ValueError, match="abort status"):
        make(path).abort("complete", "no")


def test_bool_attrs_and_provenance(tmp_path: Path) -> None:
    """Booleans become int8; provenance items are scalar UTF-8 strings."""
    path = tmp_path / "run.h5"
    rec = make(path)
    items = provenance.collect("a = 1 # é\n", "x.toml", "{}", 2**100, ["cosim", "run", "x.toml"])
    rec.write_provenance(items)
    with pytest.raises(ValueError, match="already written"):
        rec.write_provenance({"argv": "[]"})
    rec.finish({"converged": True})
    with h5py.File(path, "r") as f:
        assert f.attrs["converged"] == 1 and f.attrs["converged"].dtype == np.int8
        assert f["provenance/config_toml"].asstr()[()] == "a = 1 # é\n"
        assert f["provenance/seed_entropy"].asstr()[()] == str(2**100)


def test_provenance_collect(tmp_path: Path) -> None:
    """collect() returns strings only; git outside a checkout is 'unknown'."""
    items = provenance.collect("x = 2\n", "cfg.toml", '{"x": 2}', 42, ["a", "b c"])
    assert all(isinstance(v, str) for v in items.values())
    assert items["config_sha256"] == hashlib.sha256(b"x = 2\n").hexdigest()
    assert items["config_toml"] == "x = 2\n" and items["seed_entropy"] == "42"
    assert json.loads(items["argv"]) == ["a", "b c"]
    packages = json.loads(items["packages_json"])
    assert {"python", "platform", "numpy", "h5py", "cosim"} <= packages.keys()
    assert items["git_dirty"] in {"true", "false", "unknown"}
    assert provenance.git_state(tmp_path) == ("unknown", "unknown")
    assert items["created_utc"].endswith("Z")


def _link_run(path: Path, n_frames: int, *, rows: int,
              links: object = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames 4 ms apart (250 per 1 s window) with random codes; returns (tx_start, sender, codes)."""
    from cosim.io.layout import LinkSpec

    rng = np.random.default_rng(3)
    rec = Recorder(path, IDS, VARIABLES, store_outcome_matrix=True, root_attrs=ROOT, flush_rows=rows,
                   links=links if links is not None else LinkSpec())
    starts, senders, logged = np.arange(n_frames) * 0.004, [], []
    for k, t in enumerate(starts):
        sender, codes = outcomes_for(k, rng)
        codes[rng.random(5) < 0.2] = Outcome.BURST_LOST
        codes[sender] = Outcome.SENDER
        rec.frame(float(t), float(t) + 0.001, sender, 10, codes)
        senders.append(sender)
        logged.append(codes)
        if k == 300:
            rec.flush()  # an early flush splits window 1 over two blocks
    rec.finish({})
    return starts, np.array(senders), np.array(logged)


@pytest.mark.parametrize("chunk_rows", [4096, 8])
def test_link_table_counts_heard_delivered_and_sent_per_window(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, chunk_rows: int
) -> None:
    """Summed rows per (window, sender, receiver) equal direct counts of the logged codes.

    With 8-row chunks the rows are written during the run, a chunk at a time;
    with the default 4096 all of them when the run ends.
    """
    from cosim.analysis.connectivity import link_table
    from cosim.io import links as h5links
    from cosim.radio.outcomes import HEARD

    monkeypatch.setattr(h5links, "CHUNK_ROWS", chunk_rows)
    path = tmp_path / "links.h5"
    starts, senders, codes = _link_run(path, 1000, rows=64)
    with xr.open_dataset(path, group="radio", engine="h5netcdf") as radio:
        assert radio.attrs["link_table"] == "complete"
        table = link_table(radio)
        assert len(np.unique(radio["link_window"].values)) < radio.sizes["link"]  # several rows per window
    window = np.floor(starts / 1.0).astype(int)
    assert sorted(table) == sorted(set(window.tolist()))
    for w, (s, r, heard, delivered) in table.items():
        frames = window == w
        for j, i, h, d in zip(s, r, heard, delivered):
            mine = frames & (senders == j)
            if i == j:
                assert h == mine.sum() and d == 0
            else:
                assert h == np.isin(codes[mine, i], HEARD).sum() and d == (codes[mine, i] == Outcome.DELIVERED).sum()
        assert sum(h for j, i, h in zip(s, r, heard) if i == j) == frames.sum()


def test_link_rows_are_written_a_whole_chunk_at_a_time(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """During the run the link table on disk is whole 16-row chunks, less than one chunk behind; all at the end."""
    from cosim.io import links as h5links

    monkeypatch.setattr(h5links, "CHUNK_ROWS", 16)
    rng = np.random.default_rng(5)
    rec = Recorder(tmp_path / "x.h5", IDS, VARIABLES, store_outcome_matrix=False, root_attrs=ROOT, flush_rows=50)
    links, dset = rec._frames.links, rec._file["radio/link"]  # the recorder's own objects; read-only use
    seen = []
    for k in range(3000):  # 12 windows of 1 s
        sender, codes = outcomes_for(k, rng)
        rec.frame(0.004 * k, 0.004 * k + 0.001, sender, 10, codes)
        seen.append((dset.shape[0], links.counted))
    rec.finish({})
    assert all(n % 16 == 0 and 0 <= counted - n < 16 for n, counted in seen)
    assert seen[-1][0] > 0 and len({n for n, _ in seen}) > 5
    with h5py.File(tmp_path / "x.h5", "r") as f:
        assert f["radio/link"].shape[0] == links.counted > seen[-1][0]
        assert f["radio/link_window"][-1] == 11 and np.all(np.diff(f["radio/link_window"][:]) >= 0)


def test_link_table_stops_at_its_row_bound(tmp_path: Path) -> None:
    """Past max_rows no further window is written and the group says where it was truncated."""
    from cosim.io.layout import LinkSpec

    path = tmp_path / "links.h5"
    with pytest.warns(UserWarning, match=r"window 1 \(1 s\) would pass record.link_table_max_rows = 40"):
        _link_run(path, 1000, rows=100, links=LinkSpec(window_s=1.0, max_rows=40))
    with h5py.File(path, "r") as f:
        assert f["radio"].attrs["link_table"].startswith("truncated before window")
        assert 0 < f["radio/link"].shape[0] <= 40
        assert set(f["radio/link_window"][:].tolist()) == {0}


def test_metadata_cache_has_a_fixed_size_per_growing_dataset(tmp_path: Path) -> None:
    """8 KiB per unlimited dataset, no adaptive resizing; a cache below 1 KiB is refused."""
    from cosim.io import layout as h5

    rec = make(tmp_path / "x.h5")
    f = rec._file  # the recorder's own file handle, read-only use
    growing = h5.growing_datasets(f)
    # time + 3 variables; frame, tx_start, tx_end, sender, payload, the counts, outcome; link + 5; event + 4
    assert growing == 4 + 5 + len(h5.COUNTED) + 1 + 6 + 5
    cfg = f.id.get_mdc_config()
    assert cfg.max_size == cfg.min_size == f.id.get_mdc_size()[0] == growing * h5.MDC_BYTES_PER_GROWING_DATASET
    assert (cfg.incr_mode, cfg.flash_incr_mode, cfg.decr_mode) == (0, 0, 0)
    with pytest.raises(ValueError, match="got 1000"):
        h5.fix_metadata_cache(f, 1000)
    rec.abort("failed", "test")
