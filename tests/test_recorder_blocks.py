"""The recorder's block paths against their one-at-a-time references.

``Recorder.frames`` against ``Recorder.frame`` row by row, ``next_row`` /
``commit_row`` against ``sample``, the dense outcome counts against the sparse
ones, and the link table against the np.unique implementation it replaced:
same files, same errors.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from cosim.io import links as h5links
from cosim.io.frames import count_outcomes
from cosim.io.links import LinkLog, _Window
from cosim.io.recorder import Recorder, Variable
from cosim.radio.outcomes import HEARD, N_OUTCOMES, Outcome, dense_outcomes, sparse_outcomes

IDS = ("a", "b", "c", "d", "e")
VARIABLES = (
    Variable("position", ("agent", "axis"), "f8", "m", "position"),
    Variable("phase", ("agent",), "f8", "rad", "phase"),
    Variable("status", ("agent",), "i1", None, "status"),
    Variable("count", ("agent",), "i4", "1", "a second integer dtype"),
)
BELOW = int(Outcome.BELOW_SENSITIVITY)


def make(path: Path, rows: int = 7) -> Recorder:
    return Recorder(path, IDS, VARIABLES, store_outcome_matrix=True, root_attrs={}, flush_rows=rows)


def random_frames(rng: np.random.Generator, k: int, n: int = 5, density: float = 0.6,
                  senders: int | None = None) -> tuple[np.ndarray, ...]:
    """k frames in end order from ``senders`` (all n by default) of n agents: starts, ends, senders (int64),
    payloads (int64), codes (k, n) int8."""
    start = np.sort(rng.uniform(0.0, 3.0, k))
    end = start + rng.uniform(1e-4, 1e-3, k)
    sender = rng.integers(0, n if senders is None else senders, k)
    payload = rng.integers(0, 61, k)
    codes = np.where(rng.random((k, n)) < density, rng.choice([0, 1, 3, 4, 5, 7, 8], size=(k, n)), BELOW)
    codes = codes.astype(np.int8)
    codes[np.arange(k), sender] = Outcome.SENDER
    return start, end, sender, payload, codes


def datasets(path: Path) -> dict[str, Any]:
    """Every dataset's values (and the radio group's attributes), by name."""
    out: dict[str, Any] = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
        out["radio attrs"] = dict(f["radio"].attrs)
    return out


def assert_same_files(a: Path, b: Path, skip: tuple[str, ...] = ()) -> None:
    da, db = datasets(a), datasets(b)
    assert da.keys() == db.keys()
    for name in da:
        if not name.startswith(skip):
            np.testing.assert_array_equal(da[name], db[name], err_msg=name)


def test_frames_in_blocks_write_the_file_frame_by_frame_writes(tmp_path: Path) -> None:
    """Blocks of 1..20 frames straddling the 7-row buffer, an early flush, k = 1: same radio group as frame()."""
    rng = np.random.default_rng(7)
    start, end, sender, payload, codes = random_frames(rng, 300)
    one, many = make(tmp_path / "one.h5"), make(tmp_path / "many.h5")
    for i in range(300):
        one.frame(float(start[i]), float(end[i]), int(sender[i]), int(payload[i]), codes[i])
    i = 0
    while i < 300:
        k = int(rng.integers(1, 21))
        many.frames(start[i:i + k], end[i:i + k], sender[i:i + k], payload[i:i + k], codes[i:i + k])
        i += k
        if i > 150 and many.n_frames - many._frames.written > 3:
            many.flush()  # a block may follow a flush that left the buffer part full
    assert one.n_frames == many.n_frames == 300
    np.testing.assert_array_equal(one.outcome_totals(), many.outcome_totals())
    one.finish({})
    many.finish({})
    assert_same_files(tmp_path / "one.h5", tmp_path / "many.h5")


def test_frames_as_cells_write_the_file_the_matrix_writes(tmp_path: Path) -> None:
    """Blocks of CSR cells (receivers shuffled within a frame, k = 1 too) write what the dense blocks write."""
    rng = np.random.default_rng(8)
    start, end, sender, payload, codes = random_frames(rng, 300, density=0.3)
    dense, cells = make(tmp_path / "dense.h5"), make(tmp_path / "cells.h5")
    i = 0
    while i < 300:
        k = int(rng.integers(1, 21))
        at = slice(i, i + k)
        dense.frames(start[at], end[at], sender[at], payload[at], codes[at])
        row_ptr, receivers, code = sparse_outcomes(codes[at])
        order = np.concatenate([rng.permutation(np.arange(a, b)) for a, b in zip(row_ptr[:-1], row_ptr[1:])]
                               + [np.zeros(0, dtype=np.int64)]).astype(np.int64)
        cells.frames(start[at], end[at], sender[at], payload[at], (row_ptr, receivers[order], code[order]))
        i += k
    np.testing.assert_array_equal(dense.outcome_totals(), cells.outcome_totals())
    dense.finish({})
    cells.finish({})
    assert_same_files(tmp_path / "dense.h5", tmp_path / "cells.h5")


def test_bad_cells_are_refused(tmp_path: Path) -> None:
    """Row pointers of the wrong length, not from 0 or decreasing, receivers out of range, lengths that disagree."""
    rec = make(tmp_path / "x.h5")
    t, s = np.zeros(2), np.zeros(2, dtype=np.int64)
    r, c = np.array([1, 2], dtype=np.int32), np.array([0, 1], dtype=np.int8)
    for ptr, receivers, message in ((np.array([0, 2]), r, r"row_ptr of shape \(3,\)"),
                                    (np.array([1, 1, 2]), r, "from 0"),
                                    (np.array([0, 2, 1]), r, "non-decreasing"),
                                    (np.array([0, 1, 3]), r, r"shapes \(3,\), \(2,\), \(2,\)"),
                                    (np.array([0, 1, 2]), np.array([1, 5], dtype=np.int32), r"\[0, 5\)")):
        with pytest.raises(ValueError, match=message):
            rec.frames(t, t, s, s, (ptr, receivers, c))
    assert rec.n_frames == 0
    rec.abort("failed", "test")


@pytest.mark.parametrize(("row", "message"), [
    ((0.2, 0.1, 0, 10), "tx_start=0.2, tx_end=0.1"),
    ((0.0, 0.1, 5, 10), "sender=5"),
    ((0.0, 0.1, -1, 10), "sender=-1"),
    ((0.0, 0.1, 0, 40000), "payload_bytes=40000"),
    ((np.nan, 0.1, 0, 10), "tx_start=nan"),
])
def test_a_bad_frame_in_a_block_raises_what_frame_raises(
        tmp_path: Path, row: tuple[float, float, int, int], message: str) -> None:
    """Same ValueError as frame() for the bad row (k = 1 too), and nothing of the block is logged."""
    rec = make(tmp_path / "x.h5")
    codes = np.full((4, 5), BELOW, dtype=np.int8)
    with pytest.raises(ValueError) as single:
        rec.frame(*row, codes[0])
    assert message in str(single.value)
    start, end = np.array([0.0, 0.0, row[0], 0.0]), np.array([0.1, 0.1, row[1], 0.1])
    sender, payload = np.array([1, 1, row[2], 1]), np.array([10, 10, row[3], 10])
    for k in (slice(None), slice(2, 3)):
        with pytest.raises(ValueError) as block:
            rec.frames(start[k], end[k], sender[k], payload[k], codes[k])
        assert str(block.value) == str(single.value)
    assert rec.n_frames == 0
    rec.abort("failed", "test")


def test_block_shapes_are_checked(tmp_path: Path) -> None:
    """Outcomes of the wrong shape or dtype, columns of different lengths, float senders."""
    rec = make(tmp_path / "x.h5")
    t, s = np.zeros(3), np.zeros(3, dtype=np.int64)
    with pytest.raises(ValueError, match=r"outcomes must have shape \(3, 5\).*\(3, 4\)"):
        rec.frames(t, t, s, s, np.zeros((3, 4), dtype=np.int8))
    with pytest.raises(ValueError, match=r"outcomes must have shape \(3, 5\).*float64"):
        rec.frames(t, t, s, s, np.zeros((3, 5)))
    with pytest.raises(ValueError, match=r"must all have shape \(3,\)"):
        rec.frames(t, np.zeros(2), s, s, np.zeros((3, 5), dtype=np.int8))
    with pytest.raises(ValueError, match="integer arrays"):
        rec.frames(t, t, s.astype(float), s, np.zeros((3, 5), dtype=np.int8))
    assert rec.n_frames == 0
    rec.abort("failed", "test")


def test_next_row_and_commit_write_what_sample_writes(tmp_path: Path) -> None:
    """Rows filled in place through next_row() equal sample()'s, over several blocks; the views stay the same."""
    rng = np.random.default_rng(2)
    rows = [{"position": rng.random((5, 3)), "phase": rng.random(5),
             "status": rng.integers(0, 3, 5).astype("i1"), "count": rng.integers(0, 9, 5).astype("i4")}
            for _ in range(30)]
    a, b = make(tmp_path / "a.h5"), make(tmp_path / "b.h5")
    first = b.next_row(0.0)
    for k, values in enumerate(rows):
        a.sample(0.1 * k, values)
        view = b.next_row(0.1 * k)
        assert view.keys() == values.keys()
        assert k == 0 or all(view[name] is first[name] for name in values)
        for name, arr in values.items():
            np.copyto(view[name], arr)
        assert b.row_is_finite()
        b.commit_row()
    assert a.n_samples == b.n_samples == 30
    a.finish({})
    b.finish({})
    assert_same_files(tmp_path / "a.h5", tmp_path / "b.h5")


def test_row_views_share_one_block_per_dtype_and_catch_non_finite(tmp_path: Path) -> None:
    """The float variables of a row are one staging row; a NaN or inf in any makes row_is_finite False."""
    rec = make(tmp_path / "x.h5")
    ((floats, _),) = rec._samples.float_stage  # the recorder's own staging row; read-only use
    for name in ("position", "phase"):
        for bad in (np.nan, np.inf, -np.inf):
            view = rec.next_row(1.0)
            assert np.shares_memory(view[name], floats)
            for arr in view.values():
                arr[...] = 0
            assert rec.row_is_finite()
            view[name].flat[-1] = bad
            assert not rec.row_is_finite()
    view["phase"][...] = 0.0
    view["status"][...] = -1  # integers are never checked
    assert rec.row_is_finite()
    rec.commit_row()
    with pytest.raises(RuntimeError, match="without a row"):
        rec.commit_row()
    with pytest.raises(ValueError, match="missing"):
        rec.sample(2.0, {"phase": np.zeros(5)})
    with pytest.raises(RuntimeError, match="without a row"):  # a refused sample leaves no row to commit
        rec.commit_row()
    assert rec.n_samples == 1
    with pytest.raises(ValueError, match=r"t=0\.5 after t=1\.0"):
        rec.next_row(0.5)
    rec.abort("failed", "test")


def in_row_form(codes: np.ndarray, rows: np.ndarray) -> Any:
    """CSR cells of ``codes`` (k, n): frame ``f`` in the dense-row form (every agent, in agent order) where
    ``rows[f]``, else its cells that are not BELOW_SENSITIVITY."""
    n = codes.shape[1]
    listed = [np.arange(n) if row else np.flatnonzero(c != BELOW) for c, row in zip(codes, rows, strict=True)]
    row_ptr = np.concatenate([[0], np.cumsum([len(r) for r in listed])]).astype(np.int64)
    receivers = np.concatenate([*listed, np.zeros(0, dtype=np.int64)]).astype(np.int32)
    return row_ptr, receivers, np.concatenate([*(c[r] for c, r in zip(codes, listed)), np.zeros(0, np.int8)])


@pytest.mark.parametrize("form", ["every frame", "by the rule", "none"])
def test_the_dense_row_form_writes_the_file_the_sparse_form_writes(tmp_path: Path, form: str) -> None:
    """Frames listing every agent (as the media list a frame most agents hear), all, by the media's rule (an
    eighth of the agents) or none, against the sparse listing: same file, bit for bit (counts, links, matrix)."""
    rng = np.random.default_rng(11)
    ids = tuple(f"a{i}" for i in range(40))
    sparse, rows = (Recorder(tmp_path / f"{name}.h5", ids, VARIABLES, store_outcome_matrix=True, root_attrs={},
                             flush_rows=7) for name in ("sparse", "rows"))
    n = len(ids)
    for b in range(40):
        k = int(rng.integers(1, 21))
        start, end, sender, payload, codes = random_frames(rng, k, n=n, density=float(rng.choice([0.05, 0.5, 1.0])))
        start = start / 3.0 * 0.2 + 0.2 * b
        end = start + 1e-4
        heard = 8 * (codes != BELOW).sum(axis=1) > n
        row_form = {"every frame": np.ones(k, bool), "by the rule": heard, "none": np.zeros(k, bool)}[form]
        sparse.frames(start, end, sender, payload, sparse_outcomes(codes))
        rows.frames(start, end, sender, payload, in_row_form(codes, row_form))
    sparse.finish({})
    rows.finish({})
    assert_same_files(tmp_path / "sparse.h5", tmp_path / "rows.h5")


@pytest.mark.parametrize("density", [0.0, 0.02, 0.2, 0.3, 0.9, 1.0])
def test_outcome_counts_of_cells_equal_a_direct_count(density: float) -> None:
    """count_outcomes over the CSR cells equals a direct count of the matrix, with or without BELOW cells listed."""
    rng = np.random.default_rng(int(density * 100))
    codes = random_frames(rng, 200, n=40, density=density)[4]
    direct_frame = np.stack([(codes == o).sum(axis=1) for o in range(N_OUTCOMES)], axis=1)
    direct_agent = np.stack([(codes == o).sum(axis=0) for o in range(N_OUTCOMES)], axis=1)
    every_cell = (np.arange(0, codes.size + 1, 40), np.tile(np.arange(40, dtype=np.int32), 200), codes.ravel())
    for cells in (sparse_outcomes(codes), every_cell):
        per_frame, per_agent = count_outcomes(cells, 40)
        np.testing.assert_array_equal(per_frame, direct_frame)
        np.testing.assert_array_equal(per_agent, direct_agent)
        np.testing.assert_array_equal(dense_outcomes(*cells, 40), codes)


class ReferenceLinkLog(LinkLog):
    """The link table as counted before blocks: every cell located, windows found by np.unique over the cells."""

    def add(self, tx_start: np.ndarray, sender: np.ndarray, cells: Any) -> None:
        if self._max_rows < 0 or not len(sender):
            return
        n = self._n
        codes = dense_outcomes(*cells, n)
        cells = np.flatnonzero(codes.ravel() != BELOW)
        frame_i, agent_i = np.divmod(cells, n)
        code = codes.ravel()[cells].astype(np.int64)
        window = np.floor(tx_start / self._window_s).astype(np.int64)
        keep = np.isin(code, [int(o) for o in HEARD]) | (code == Outcome.SENDER)
        frame_i, agent_i, code = frame_i[keep], agent_i[keep], code[keep]
        key = sender[frame_i].astype(np.int64) * n + agent_i
        cell_window = window[frame_i]
        for w in np.unique(cell_window).tolist():
            at = cell_window == w
            self._open.setdefault(w, _Window(n)).add(key[at], key[at & (code == 0)])
        self.close(before=int(window.min()) - 1)


@pytest.mark.filterwarnings("ignore:link table")  # the truncated case warns, in both
@pytest.mark.parametrize("max_rows", [5_000_000, 700])
@pytest.mark.parametrize("dense_max", [4096, 10])
def test_link_table_equals_the_np_unique_implementation(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, max_rows: int, dense_max: int) -> None:
    """Sparse and dense blocks, of many or of two senders, over 0.05 s windows (blocks straddle them), 16-row
    chunks: same datasets and attrs, whether windows fold into dense counts (30 agents <= ``dense_max``) or not.

    With ``max_rows`` = 700 the table is truncated, at the same window in both.
    """
    monkeypatch.setattr(h5links, "CHUNK_ROWS", 16)
    monkeypatch.setattr(h5links, "DENSE_MAX_AGENTS", dense_max)
    paths = {"add": 0, "_dense_counts": 0}
    for method in paths:
        def counted(self: _Window, *args: Any, _name: str = method, _f: Any = getattr(_Window, method)) -> Any:
            paths[_name] += 1
            return _f(self, *args)
        monkeypatch.setattr(_Window, method, counted)
    rng = np.random.default_rng(max_rows % 97)
    n, t0 = 30, 0.0
    files = {name: h5py.File(tmp_path / f"{name}.h5", "w") for name in ("new", "old")}
    logs = {"new": LinkLog(files["new"].create_group("radio"), n, 0.05, max_rows),
            "old": ReferenceLinkLog(files["old"].create_group("radio"), n, 0.05, max_rows)}
    for _ in range(60):
        k = int(rng.integers(1, 80))
        few = int(rng.choice([2, n, n]))  # 2 senders: many frames each
        start, _end, sender, _payload, codes = random_frames(rng, k, n=n, density=float(rng.choice([0.05, 0.9])),
                                                             senders=few)
        start = t0 + start / 3.0 * rng.uniform(0.01, 0.2)  # 1 to 4 windows per block
        t0 = float(start[-1])
        for log in logs.values():
            log.add(start, sender.astype(np.int32), sparse_outcomes(codes))
    for log, f in zip(logs.values(), files.values()):
        log.close()
        f.close()
    assert logs["new"].counted == logs["old"].counted > 0
    least = 5 if max_rows > 700 else 1  # truncation stops counting early
    assert paths["add"] >= least
    assert (paths["_dense_counts"] >= least) == (dense_max > n)  # folded (a collision domain) or keys to the end
    assert_same_files(tmp_path / "new.h5", tmp_path / "old.h5")
    with h5py.File(tmp_path / "new.h5", "r") as f:
        truncated = str(f["radio"].attrs["link_table"]).startswith("truncated")
        assert truncated == (max_rows == 700)
        assert f["radio/link"].shape[0] > 16
