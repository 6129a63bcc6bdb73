"""Numerical edge cases through ``cosim run``: each runs cleanly with finite numbers or stops with one clear line.

Two drones at one point (the swarming law divides by the distance), a drone
alone, every drone failed, zero and bound-high coupling, a zero-length run,
rates at their config bounds, and a NaN or infinity in the state.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr

import cosim.core.world
from cosim.cli import ExitCode, main
from cosim.core.state import Status
from cosim.io.results import open_dataset, open_radio
from tests.conftest import CONFIGS, poke_at

N5 = CONFIGS / "n5_quincunx.toml"
FLOATS = ("position", "velocity", "setpoint", "phase", "hidden_phase")
TWO_PI = 2.0 * np.pi


def run(tmp_path: Path, capsys: pytest.CaptureFixture[str], duration: float, *sets: str) -> tuple[xr.Dataset, Path]:
    """``cosim run n5_quincunx --duration D --set ...`` (exit 0 asserted); the root dataset and the file."""
    argv = ["run", str(N5), "--out", str(tmp_path), "--quiet", "--json", "--duration", repr(duration)]
    for item in sets:
        argv += ["--set", item]
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == ExitCode.OK, err
    path = Path(json.loads(out)["output"])
    return open_dataset(path), path


def assert_clean(ds: xr.Dataset) -> None:
    """Finite floats everywhere, phases in [0, 2 pi)."""
    for name in FLOATS:
        assert np.isfinite(ds[name].values).all(), name
    for name in ("phase", "hidden_phase"):
        values = ds[name].values
        assert (values >= 0).all() and (values < TWO_PI).all(), name


def summary(path: Path, capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    """``cosim summary --json`` must exit 0 and print strict JSON (no NaN or Infinity tokens)."""
    code = main(["summary", str(path), "--json"])
    out, err = capsys.readouterr()
    assert code == ExitCode.OK, err

    def refuse(token: str) -> None:
        raise AssertionError(f"summary printed {token}, which is not JSON")

    return json.loads(out, parse_constant=refuse)


def test_two_drones_at_the_same_point_separate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """cf1 and cf2 start at one point: finite numbers throughout, and they are apart after 8 s."""
    ds, path = run(tmp_path, capsys, 8.0, 'formation.kind="explicit"',
                   "formation.positions_m=[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]")
    assert_clean(ds)
    p = ds["position"].values
    assert np.array_equal(p[0, 0], p[0, 1])
    assert np.linalg.norm(p[-1, 0, :2] - p[-1, 1, :2]) > 0.2
    summary(path, capsys)


def test_a_drone_alone_hears_nothing_and_runs_free(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """One drone: every frame reaches nobody, its phase runs at exactly 1 Hz, it never moves sideways."""
    ds, path = run(tmp_path, capsys, 6.0, 'formation.kind="explicit"', "formation.positions_m=[[0.5, -0.5, 0.0]]")
    assert_clean(ds)
    radio = open_radio(path)
    assert radio.sizes["frame"] > 0
    assert int(radio["n_delivered"].sum()) == 0
    rate = np.diff(np.unwrap(ds["phase"].values[:, 0])) / np.diff(ds["time"].values)
    np.testing.assert_allclose(rate, TWO_PI * 1.0, rtol=1e-9)
    assert (ds["position"].values[:, 0, :2] == [0.5, -0.5]).all()
    assert (ds["setpoint"].values[:, 0, :2] == 0.0).all()
    assert summary(path, capsys)["n_agents"] == 1


def test_all_drones_failed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Every drone fails at 3 s: the run finishes, nothing is sent afterwards, summary still works."""
    events = ", ".join(f'{{at_s = 3.0, kind = "fail", drone = "cf{i}"}}' for i in range(1, 6))
    ds, path = run(tmp_path, capsys, 8.0, f"events=[{events}]")
    assert_clean(ds)
    assert not (ds["status"].values[-1] == Status.FLYING).any()
    assert (ds["position"].values[-1, :, 2] <= 1e-9).all()  # all landed
    tx = open_radio(path)["tx_start"].values
    assert tx.size > 0 and tx.max() < 3.0 + 1e-9
    metrics = summary(path, capsys)
    assert metrics["n_present_final"] == 0


def test_zero_coupling_keeps_every_phase_difference(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """K = 0 and no frequency spread: pulses are heard but every phase difference stays as it started."""
    ds, path = run(tmp_path, capsys, 6.0, "oscillator.coupling_k=0.0")
    assert_clean(ds)
    assert int(open_radio(path)["n_delivered"].sum()) > 0
    theta = np.unwrap(ds["phase"].values, axis=0)
    spread = theta - theta[:, :1]
    np.testing.assert_allclose(spread, np.broadcast_to(spread[0], spread.shape), atol=1e-9)


@pytest.mark.parametrize("k", [3.2, -3.2], ids=["K+max", "K-max"])
def test_coupling_at_the_config_bound(tmp_path: Path, capsys: pytest.CaptureFixture[str], k: float) -> None:
    """|K| = 3.2 (the config's bound): finite numbers, phases in range."""
    ds, path = run(tmp_path, capsys, 6.0, f"oscillator.coupling_k={k}")
    assert_clean(ds)
    summary(path, capsys)


def test_zero_length_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """duration 0: one sample at t = 0, no frames, summary works."""
    ds, path = run(tmp_path, capsys, 0.0)
    assert_clean(ds)
    assert ds["time"].values.tolist() == [0.0]
    assert open_radio(path).sizes["frame"] == 0
    assert summary(path, capsys)["n_agents"] == 5


@pytest.mark.parametrize(("sets", "duration"), [
    (("firmware.tx_rate_hz=1500.0",), 1.0),
    (("record.sample_rate_hz=1000.0",), 1.0),
    (("oscillator.natural_frequency_hz=1000.0",), 0.5),
], ids=["tx_rate_hz-1500", "sample_rate_hz-1000", "natural_frequency_hz-1000"])
def test_rates_at_their_config_bounds(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      sets: tuple[str, ...], duration: float) -> None:
    """The highest rates the config allows run with finite numbers and the rates they ask for."""
    ds, path = run(tmp_path, capsys, duration, *sets)
    assert_clean(ds)
    n_frames = open_radio(path).sizes["frame"]
    if "tx_rate_hz" in sets[0]:
        assert n_frames >= 0.9 * 5 * 1500 * duration
    if "sample_rate_hz" in sets[0]:
        np.testing.assert_allclose(np.diff(ds["time"].values), 1e-3, rtol=1e-9)
        assert ds.sizes["time"] == 1000
    summary(path, capsys)


def _poison(quantity: str, agent: int, value: float) -> Any:
    def poison(world: cosim.core.world.World) -> None:
        getattr(world.state, quantity)[agent, 2] = value
    return poke_at(2.0, poison)


@pytest.mark.parametrize(("quantity", "agent", "value"), [
    ("position", 4, np.inf), ("velocity", 0, -np.inf), ("position", 1, np.nan)], ids=["inf", "-inf", "nan"])
def test_non_finite_state_stops_the_run_naming_drone_quantity_and_time(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        quantity: str, agent: int, value: float) -> None:
    """Exit 1 and one line ``simulation stopped: t = 2 s: QUANTITY of agent cfN is not finite``; the file is finite."""
    monkeypatch.setattr(cosim.core.world.World, "run", _poison(quantity, agent, value))
    code = main(["run", str(N5), "--out", str(tmp_path), "--quiet", "--duration", "5"])
    err = capsys.readouterr().err
    assert code == ExitCode.RUN_FAILED == 1
    (line,) = err.splitlines()
    assert line.startswith(f"error: simulation stopped: t = 2 s: {quantity} of agent cf{agent + 1} is not finite"), line
    part = tmp_path / "n5_quincunx.h5.part"
    assert line.endswith(f"the partial result is kept as {part} (status failed)")
    import h5py

    with h5py.File(part) as f:
        assert f["time"].shape[0] == 40  # 0 .. 1.95 s: the poisoned sample is never written
        assert np.isfinite(f["position"][:]).all() and np.isfinite(f["velocity"][:]).all()
