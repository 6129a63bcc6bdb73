"""Issue 5's studies: the theory they are held against, the tail metrics, and their notebook.

The notebook (analysis/interference_studies.ipynb) only reads sweep tables;
here ``analysis/make_figures.py`` runs it in a fresh Jupyter kernel on tables of
tiny sweeps made from the shipped sweep files (same keys, fewer values, short runs).
"""

from __future__ import annotations

import importlib.util
import json
import re
import tomllib
from pathlib import Path
from types import ModuleType
from typing import Any

import nbformat
import numpy as np
import pytest
import xarray as xr

from cosim.analysis.theory import (
    periodic_random_collision_fraction,
    periodic_random_collision_matrix,
    periodic_random_delivery_fraction,
    periodic_random_expected,
    tdma_delivery_limit,
    tdma_slots,
)
from cosim.analysis.windows import tail_metrics
from cosim.sweep import load_sweep, read_table, run_sweep
from cosim.sweep.spec import toml_value
from tests.conftest import CONFIGS, ROOT

NOTEBOOK = ROOT / "analysis" / "interference_studies.ipynb"
SWEEPS = CONFIGS / "sweeps"
# The tiny version of each study the notebook reads: axis -> the values kept.
TINY: dict[str, dict[str, list[Any]]] = {
    "aloha_vs_n": {"formation.count": [5]},
    "aloha_periodic_random": {"formation.count": [5]},
    "data_rate": {"radio.data_rate": ["250K"], "formation.count": [5]},
    "desync_convergence": {"formation.count": [4, 6], "firmware.desync_alpha": [1.0]},
    "loss": {"radio.loss_probability": [0.0, 0.5]},
    "capture": {"radio.capture_threshold_db": [60.0, 3.0], "formation.count": [5]},
    "desync_dither": {"formation.count": [5]},
    "desync_saturation": {"formation.count": [5], "firmware.desync_rule": ["slotted", "midpoint"]},
    "desync_robustness": {"formation.count": [5], "firmware.desync_rule": ["slotted"]},
    "desync_range_limited": {"firmware.desync_rule": ["slotted", "midpoint"]},
    "clock_drift": {"oscillator.clock_drift_ppm": [0.0, 100.0], "formation.count": [5]},
    "hidden_terminals": {"formation.box_m": [[50.0, 50.0]]},
    "bursty_loss": {},
}
TINY_DURATION_S = 2.0


# -- theory ---------------------------------------------------------------------------------------


def reference_collision_matrix(periods: np.ndarray, airtime: float, ramp: float) -> np.ndarray:
    """The formula term by term: receiver not busy, and no third drone within two airtimes."""
    n = periods.size
    p = np.zeros((n, n))
    for s in range(n):
        for r in range(n):
            if s != r:
                clear = [1.0 - 2.0 * airtime / periods[k] for k in range(n) if k not in (s, r)]
                p[s, r] = (1.0 - (ramp + 2.0 * airtime) / periods[r]) * (1.0 - float(np.prod(clear)))
    return p


@pytest.mark.parametrize("n", [2, 3, 7, 40])
def test_vectorised_aloha_matrix_equals_the_term_by_term_formula(n: int) -> None:
    periods = 0.1 * (1.0 + np.random.default_rng(n).uniform(-0.2, 0.2, n))
    fast = periodic_random_collision_matrix(periods, 932e-6, 130e-6)
    np.testing.assert_allclose(fast, reference_collision_matrix(periods, 932e-6, 130e-6), rtol=1e-12, atol=1e-15)


def test_delivered_collided_and_busy_add_up_and_busy_is_the_receivers_window() -> None:
    periods = np.full(10, 0.1)
    airtime, ramp = 116.5e-6, 130e-6
    collided = periodic_random_collision_fraction(periods, airtime, ramp)
    delivered = periodic_random_delivery_fraction(periods, airtime, ramp)
    busy = (ramp + 2 * airtime) / 0.1
    assert delivered == pytest.approx(1.0 - collided - busy, rel=1e-12)
    # equal periods: delivered = (1 - busy) (1 - 2 tau / T)^(N - 2)
    assert delivered == pytest.approx((1 - busy) * (1 - 2 * airtime / 0.1) ** 8, rel=1e-12)


def test_the_expectation_over_period_draws_is_near_the_nominal_period_and_seeded() -> None:
    collided, delivered = periodic_random_expected(50, 0.1, 0.05, 116.5e-6, 130e-6)
    nominal = periodic_random_collision_fraction(np.full(50, 0.1), 116.5e-6, 130e-6)
    assert collided == pytest.approx(nominal, rel=0.01) and collided != nominal
    assert (collided, delivered) == periodic_random_expected(50, 0.1, 0.05, 116.5e-6, 130e-6)
    with pytest.raises(ValueError, match="spread"):
        periodic_random_expected(50, 0.1, 1.0, 116.5e-6, 130e-6)


def test_tdma_slots_and_limit() -> None:
    assert tdma_slots(0.1, 116.5e-6, 130e-6) == 405
    assert tdma_slots(0.1, 932e-6, 130e-6) == 94
    assert tdma_slots(4e-3, 0.75e-3, 0.25e-3) == 4  # exactly four slots fit
    np.testing.assert_allclose(tdma_delivery_limit(np.array([1, 4, 5, 8]), 4e-3, 0.75e-3, 0.25e-3),
                               [1.0, 1.0, 0.8, 0.5])
    with pytest.raises(ValueError, match="airtime_s > 0"):
        tdma_slots(0.1, 0.0, 130e-6)


# -- tail metrics ---------------------------------------------------------------------------------


def frame_log(tx_start: list[float], delivered: list[int], collided: list[int]) -> xr.Dataset:
    zeros = np.zeros(len(tx_start), dtype=np.int64)
    data = {"n_delivered": delivered, "n_collided": collided, "n_below_sensitivity": zeros, "n_lost": zeros,
            "n_receiver_busy": [1] * len(tx_start)}
    return xr.Dataset({k: ("frame", np.asarray(v)) for k, v in data.items()}
                      | {"tx_start": ("frame", np.asarray(tx_start, dtype=float))})


def test_tail_metrics_count_only_the_last_seconds_and_date_the_last_collision() -> None:
    radio = frame_log([0.5, 1.2, 3.1, 3.9, 4.5], delivered=[0, 2, 3, 2, 3], collided=[3, 1, 0, 1, 0])
    tail = tail_metrics(radio, duration_s=5.0, tail_s=2.0)
    assert tail["tail_start_s"] == 3.0 and tail["frames_tail"] == 3
    assert tail["receptions_tail"] == 3 * 4 and tail["collisions_tail"] == 1
    assert tail["delivered_fraction_tail"] == pytest.approx(8 / 12)
    assert tail["collided_fraction_tail"] == pytest.approx(1 / 12)
    assert tail["last_collision_s"] == 3.9
    clean = tail_metrics(frame_log([1.0], [3], [0]), duration_s=5.0, tail_s=2.0)
    assert clean["last_collision_s"] is None and clean["frames_tail"] == 0
    assert clean["delivered_fraction_tail"] is None  # no reception in the tail
    with pytest.raises(ValueError, match="tail_s must be > 0"):
        tail_metrics(radio, 5.0, 0.0)


# -- the sweep files and the notebook -------------------------------------------------------------


def tiny_sweep(name: str, where: Path) -> Path:
    """The shipped sweep ``name`` with the kept axis values, 2 replicates and short runs."""
    spec = tomllib.loads((SWEEPS / f"{name}.toml").read_text(encoding="utf-8"))
    grid = {key: TINY[name].get(key, values[:1] if key != "firmware.tx_schedule" else values)
            for key, values in spec.get("grid", {}).items()}
    fixed = {**spec.get("set", {}), "duration_s": TINY_DURATION_S, "takeoff.landing_s": 0.0}
    lines = [f"base = {json.dumps(str((SWEEPS / spec['base']).resolve()))}", f"name = {json.dumps(name)}",
             f"seed = {spec['seed']}", "replicates = 2", f"tail_s = {min(spec.get('tail_s', 1.0), 1.0)}", "[set]"]
    lines += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in fixed.items()]
    lines += ["[grid]", *(f"{json.dumps(k)} = {toml_value(v)}" for k, v in grid.items())]
    for group in spec.get("zip", []):  # the first point of each zipped group
        lines += ["[[zip]]", *(f"{json.dumps(k)} = {toml_value(v[:1])}" for k, v in group.items())]
    path = where / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@pytest.mark.parametrize("name", sorted(TINY))
def test_each_study_varies_what_its_notebook_section_reads(name: str) -> None:
    sweep = load_sweep(SWEEPS / f"{name}.toml")
    assert set(TINY[name]) <= set(sweep.spec.axis_keys())
    untailed = ("loss", "bursty_loss", "capture", "aloha_periodic_random")
    assert name in untailed or sweep.spec.tail_s is not None  # judged in the tail


def test_notebook_is_stored_thin_and_without_outputs() -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    assert "parameters" in code[0].metadata.get("tags", [])
    assert all(cell.outputs == [] and cell.execution_count is None for cell in code), "strip outputs"
    assert "run_sweep" not in "".join(cell.source for cell in code), "the notebook only reads tables"


@pytest.fixture(scope="module")
def tiny_results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Tables of the tiny studies, made by one in-process worker (test_sweep tests the distribution).

    In-process, the runs reuse this process's loaded kernels instead of loading them in new workers.
    """
    from distributed import LocalCluster

    root = tmp_path_factory.mktemp("studies")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        for name in TINY:
            result = run_sweep(load_sweep(tiny_sweep(name, root)), root / "results" / name,
                               scheduler=cluster.scheduler_address, progress=False)
            assert result.n_failed == 0
    return root / "results"


@pytest.mark.slow
def test_make_figures_finds_the_tiny_sweeps_and_draws_them(tiny_results: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """``analysis/make_figures.py --sweeps DIR``: the notebook reads every table there, in a fresh kernel."""
    figures = tmp_path / "figures"
    argv = ["--only", "interference_studies", "--sweeps", str(tiny_results), "--figures", str(figures),
            "--gallery", str(tmp_path / "docs"), "--executed", str(tmp_path / "executed"),
            "--duration", str(TINY_DURATION_S)]
    assert make_figures().main(argv) == 0
    written = sorted(p.name for p in figures.glob("*.png"))
    studies = ("aloha", "desync", "drift", "loss", "rate", "saturation")
    assert written == [f"interference_studies_{s}.png" for s in studies]
    assert "missing:" not in capsys.readouterr().err  # every section found its table
    nb = nbformat.read(tmp_path / "executed" / NOTEBOOK.name, as_version=4)
    text = "".join(out.get("text", "") for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs)
    z = re.search(r"max \|z\| collided (\S+), delivered (\S+)", text)
    assert z is not None and all(np.isfinite(float(v)) for v in z.groups()), text[-2000:]
    assert table_runs(tiny_results / "aloha_vs_n") == 3 * 2
    assert "interference_studies_aloha" in (tmp_path / "docs" / "figures.md").read_text()


def test_make_figures_names_each_missing_sweep(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """With no tables, no figure is drawn (no theory-only curves) and each missing table is named."""
    argv = ["--only", "interference_studies", "--sweeps", str(tmp_path / "none"), "--figures", str(tmp_path / "f"),
            "--gallery", str(tmp_path / "docs"), "--executed", str(tmp_path / "executed")]
    assert make_figures().main(argv) == 0
    assert not list((tmp_path / "f").glob("*.png"))
    err = capsys.readouterr().err
    for name in TINY:
        assert f"missing: {tmp_path / 'none' / name / 'summary.h5'} (run `cosim sweep configs/sweeps/{name}.toml" in err


def make_figures() -> ModuleType:
    """``analysis/make_figures.py`` as a module."""
    spec = importlib.util.spec_from_file_location("make_figures", ROOT / "analysis" / "make_figures.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def table_runs(out: Path) -> int:
    table = read_table(out / "summary.h5")
    assert "collisions_tail" in table and (table["status"].values == "complete").all()
    return int(table.sizes["run"])
