"""A result this process just wrote is checked for its structure only; any other file is read whole."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from cosim.io import results, schema
from cosim.io.results import ResultError, check_result
from tests.conftest import CONFIGS, run_cli


def _data_reads(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    reads: list[str] = []
    real = h5py.Dataset.__getitem__

    def spy(self: h5py.Dataset, key: Any) -> Any:
        reads.append(str(self.name))
        return real(self, key)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    return reads


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_cli(CONFIGS / "smoke.toml", tmp_path_factory.mktemp("out"), seed=3, duration=2.0)


def test_a_result_written_here_is_checked_without_reading_its_data(
        written: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    results._VERIFIED.clear()
    reads = _data_reads(monkeypatch)
    check_result(written)
    assert reads == []
    assert schema.file_key(written) in schema.WRITTEN_HERE


def test_a_copy_of_it_is_read_whole(written: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    copy = tmp_path / written.name
    shutil.copy2(written, copy)  # same size and mtime, another path and inode: another file
    reads = _data_reads(monkeypatch)
    check_result(copy)
    assert {"/position", "/radio/tx_start", "/provenance/config_toml"} <= set(reads)


def test_a_file_marked_written_is_still_refused_for_its_structure(written: Path, tmp_path: Path) -> None:
    bad = tmp_path / written.name
    shutil.copy2(written, bad)
    with h5py.File(bad, "r+") as f:
        f.create_dataset("stray", data=np.zeros(3, dtype="S4"))  # root, not numeric on time
    schema.mark_written(bad)
    with pytest.raises(ResultError, match="dataset stray"):
        check_result(bad)
