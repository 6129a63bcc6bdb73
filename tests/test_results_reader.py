"""The result reader against xarray's own (h5netcdf): the same datasets, bit for bit, for every kind of run."""

from __future__ import annotations

from pathlib import Path

import pytest
import xarray as xr

from cosim.io.results import open_dataset
from tests.conftest import CONFIGS, run_cli

# one of each model and medium, a run with events and one with quadrotors and the estimator
KINDS = ["smoke.toml", "paper/okeeffe_static_sync.toml", "paper/pco_n9.toml", "n5_quincunx_quadrotor.toml",
         "range_limited_n100.toml"]
GROUPS = [None, "radio", "events", "provenance"]


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("reader")
    # smoke.toml's drone fails at 3 s: its run is whole (5 s)
    return {kind: run_cli(CONFIGS / kind, out, duration=None if kind == "smoke.toml" else 2.0) for kind in KINDS}


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("group", GROUPS, ids=lambda g: g or "root")
def test_each_group_reads_as_xarray_reads_it(results: dict[str, Path], kind: str, group: str | None) -> None:
    ours = open_dataset(results[kind], group)
    with xr.open_dataset(results[kind], engine="h5netcdf", group=group, decode_timedelta=False) as theirs:
        reference = theirs.load()
    xr.testing.assert_identical(ours, reference)  # values, dims, coordinates, attributes
    assert list(ours.variables) == list(reference.variables)
    for name, variable in reference.variables.items():
        assert ours[name].dtype == variable.dtype, name
        assert {k: type(v) for k, v in ours[name].attrs.items()} == {k: type(v) for k, v in variable.attrs.items()}
    assert {k: type(v) for k, v in ours.attrs.items()} == {k: type(v) for k, v in reference.attrs.items()}


def test_the_events_group_of_a_run_with_events_is_not_empty(results: dict[str, Path]) -> None:
    assert open_dataset(results["smoke.toml"], "events").sizes["event"] > 0  # the comparison above saw real rows
