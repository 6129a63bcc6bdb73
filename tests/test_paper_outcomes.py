"""The outcome map: Wilson intervals, cell and variant labels, the paper's likelihood; the summary's formation."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import brentq

from cosim.analysis.outcomes import (
    OUTCOMES,
    label_runs,
    markdown,
    markdown_likelihood,
    outcome_map,
    paper_likelihood,
    updated_map,
    variant_label,
    wilson_interval,
)
from cosim.analysis.summary import formation_as_estimate_bias, summarize
from cosim.config.loader import load_config
from tests.conftest import CONFIGS, ROOT, RunFn

COMMITTED_MAP = ROOT / "analysis" / "paper_outcomes.csv"  # the full grid's outcome map, read by the notebook


def _score_root(k: int, n: int, z: float, upper: bool) -> float:
    """The Wilson bound as the root of the score test |k - n p| = z sqrt(n p (1 - p)), found numerically."""
    if (upper and k == n) or (not upper and k == 0):
        return 1.0 if upper else 0.0
    p_hat = k / n
    f = lambda p: (k - n * p) ** 2 - z * z * n * p * (1 - p)  # noqa: E731
    return brentq(f, p_hat + 1e-12, 1.0) if upper else brentq(f, 0.0, p_hat - 1e-12)


@pytest.mark.parametrize(("k", "n"), [(0, 50), (1, 50), (25, 50), (37, 50), (50, 50), (3, 7)])
def test_wilson_interval_is_the_score_test_inversion(k: int, n: int) -> None:
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(_score_root(k, n, 1.959963984540054, upper=False), abs=1e-9)
    assert hi == pytest.approx(_score_root(k, n, 1.959963984540054, upper=True), abs=1e-9)
    assert lo <= k / n <= hi


def test_wilson_interval_refuses_impossible_counts() -> None:
    with pytest.raises(ValueError, match="k=6, n=5"):
        wilson_interval(6, 5)
    with pytest.raises(ValueError, match="n=0"):
        wilson_interval(0, 0)


def test_variant_labels() -> None:
    assert [variant_label(*v) for v in [("none", 0.8, 10), ("exponential", 0.2, 10), ("moving_average", 0.8, 20)]] \
        == ["none", "EMA 0.2", "MA 20"]
    with pytest.raises(ValueError, match="'median'"):
        variant_label("median", 0.8, 10)


def _table(losses: tuple[float, ...] = (0.1, 0.3)) -> pd.DataFrame:
    """A made-up sweep table: two cells (loss 0.1, 0.3) x the five variants x 4 replicates."""
    variants = [("none", 0.8, 10), ("exponential", 0.8, 10), ("exponential", 0.2, 10),
                ("moving_average", 0.8, 10), ("moving_average", 0.8, 20)]
    rows = []
    for cell, loss in enumerate(losses):
        for v, (kind, alpha, window) in enumerate(variants):
            for r in range(4):
                final = "quincunx" if (v == 0) == (r < 3) else ("pentagon" if r % 2 else "ring")
                rows.append({"point": 5 * cell + v, "status": "complete", "radio.loss_probability": loss,
                             "swarming.smoothing": kind, "swarming.smoothing_alpha": alpha,
                             "swarming.smoothing_window": window, "formation_final": final,
                             "pentagon_time_s": 40.0 + r if final == "pentagon" else math.nan,
                             "distance_am_std_m": 0.01 * r, "distance_am_gm_ratio": 1.03,
                             "sync_time_s": 1.0 + r})
    rows.append(dict(rows[-1], status="failed", formation_final=""))
    return pd.DataFrame(rows)


def test_outcome_map_counts_each_cell_and_variant() -> None:
    runs = label_runs(_table(), "made_up")
    assert list(dict.fromkeys(runs["cell"])) == ["base", "loss_probability=0.3"]
    table = outcome_map(runs)
    assert len(table) == 10 and (table["n"] == 4).all()  # the failed run is left out
    none = table[(table["variant"] == "none") & (table["cell"] == "base")].iloc[0]
    assert (none["p_quincunx"], none["p_pentagon"], none["p_ring"]) == (0.75, 0.25, 0.0)
    assert (none["lo_quincunx"], none["hi_quincunx"]) == pytest.approx(wilson_interval(3, 4))
    ma = table[(table["variant"] == "MA 20") & (table["cell"] == "base")].iloc[0]
    assert (ma["p_pentagon"], ma["p_ring"], ma["p_left_quincunx"]) == (0.25, 0.5, 0.75)
    assert ma["pentagon_time_median_s"] == 41.0 and ma["sync_time_median_s"] == 2.5
    assert ma["where"] == "made_up: base"


def test_a_run_without_a_formation_counts_as_crashed() -> None:
    """formation_final is missing when fewer than four drones fly at the landing: a fifth outcome, not lost."""
    made_up = _table((0.1,))
    made_up.loc[[0, 1], "formation_final"] = [None, math.nan]  # two of no smoothing's four runs
    none = outcome_map(label_runs(made_up, "made_up")).iloc[0]
    assert (none["n"], none["p_crashed"], none["p_quincunx"]) == (4, 0.5, 0.25)
    assert (none["lo_crashed"], none["hi_crashed"]) == pytest.approx(wilson_interval(2, 4))
    assert none[[f"p_{o}" for o in OUTCOMES]].sum() == 1.0
    assert "| 0.50 [0.15, 0.85] |" in markdown(outcome_map(label_runs(made_up, "made_up")))
    made_up.loc[2, "formation_final"] = "square"
    with pytest.raises(ValueError, match="'square'"):
        outcome_map(label_runs(made_up, "made_up"))


def test_cells_are_named_against_the_sweeps_base_config() -> None:
    """A sweep that never runs its base's value names every cell by its change (the first point is no base)."""
    base = load_config(CONFIGS / "n5_quincunx.toml").config  # radio.loss_probability = 0.1
    runs = label_runs(_table((0.3, 0.5)), "paper_outcomes_grid", base)
    assert list(dict.fromkeys(runs["cell"])) == ["loss_probability=0.3", "loss_probability=0.5"]
    assert list(dict.fromkeys(label_runs(_table((0.3, 0.5)), "x")["cell"])) == ["base", "loss_probability=0.5"]
    assert outcome_map(runs)["where"].iloc[0] == "grid: loss_probability=0.3"


def test_paper_likelihood_multiplies_the_five_observations() -> None:
    table = outcome_map(label_runs(_table(), "made_up"))
    strict = paper_likelihood(table)
    # none stays with 3/4; each smoothing forms the pentagon with 1/4 (2/4 + the ring 1/4 when lenient)
    np.testing.assert_allclose(strict["p_all_five"], 0.75 * 0.25**4)
    np.testing.assert_allclose(strict["p_upper"], wilson_interval(3, 4)[1] * wilson_interval(1, 4)[1] ** 4)
    np.testing.assert_allclose(paper_likelihood(table, lenient=True)["p_all_five"], 0.75**5)
    assert strict["weakest"].iloc[0] == "EMA 0.8"
    two = table[table["variant"].isin(["none", "MA 20"])]  # cells of two variants: an upper bound
    np.testing.assert_allclose(paper_likelihood(two)["p_all_five"], 0.75 * 0.25)
    assert (paper_likelihood(two)["n_variants"] == 2).all()
    assert "| made_up: base (2 of 5) | <= 0.1875 |" in markdown_likelihood(two)


def test_updated_map_replaces_the_rows_of_the_sweeps_it_is_given() -> None:
    """A sweep's fresh rows take its committed rows' places; other sweeps' rows stay; new sweeps follow."""
    old = pd.concat([outcome_map(label_runs(_table(), "a")), outcome_map(label_runs(_table(), "b"))])
    fresh_b = outcome_map(label_runs(_table((0.1,)), "b")).assign(n=99)  # b now has one cell: its second goes
    fresh_c = outcome_map(label_runs(_table((0.1,)), "c"))
    new = updated_map(old, pd.concat([fresh_c, fresh_b]))
    assert list(dict.fromkeys(zip(new["sweep"], new["cell"]))) == [
        ("a", "base"), ("a", "loss_probability=0.3"), ("b", "base"), ("c", "base")]
    pd.testing.assert_frame_equal(new.iloc[:10].reset_index(drop=True), old.iloc[:10].reset_index(drop=True))
    assert (new.loc[new["sweep"] == "b", "n"] == 99).all() and len(new) == 20
    assert list(new["variant"].iloc[10:15]) == list(fresh_b["variant"])
    pd.testing.assert_frame_equal(updated_map(old, old.iloc[:0]), old.reset_index(drop=True), check_dtype=False)
    with pytest.raises(ValueError, match="repeat a key"):
        updated_map(old, pd.concat([fresh_c, fresh_c]))


def test_a_placement_run_read_as_estimate_bias_is_back_on_its_spots(run: RunFn) -> None:
    """Drones that do not move, placed 0.3 m off a quincunx: out of it as placed, in it exactly once re-read."""
    path = run(CONFIGS / "n5_quincunx.toml", "formation.placement_error_m=0.3", "swarming.velocity_gain_per_s=0.0",
               "takeoff.landing_s=0.0", duration=3.0)
    assert summarize(path)["formation_final"] != "quincunx"
    reread = formation_as_estimate_bias(path)
    assert reread["formation_final"] == "quincunx"
    assert reread["distance_am_gm_ratio"] == pytest.approx(1.03500, abs=1e-5)  # the exact quincunx's AM/GM
    assert reread["distance_am_std_m"] == pytest.approx(0.0, abs=1e-12)


def test_the_docs_table_is_the_committed_full_grid() -> None:
    """docs/paper_outcomes.md shows the committed map (every cell >= 50 seeds), as the notebook prints it."""
    table = pd.read_csv(COMMITTED_MAP)
    assert (table["n"] >= 50).all()
    shares = table[[f"p_{o}" for o in OUTCOMES]].sum(axis=1)
    np.testing.assert_allclose(shares, 1.0, atol=1e-9)
    docs = (ROOT / "docs" / "paper_outcomes.md").read_text()
    for line in [*markdown(table).splitlines(), *markdown_likelihood(table).splitlines()]:
        assert line in docs, f"docs/paper_outcomes.md lacks {line!r}"


@pytest.mark.slow
def test_summary_names_the_formation_and_when_the_pentagon_formed(run: RunFn) -> None:
    """From an equilibrium pentagon the swarm is a pentagon from swarming on; from a quincunx without loss it stays."""
    angles = np.deg2rad(90.0 + 72.0 * np.arange(5))
    pentagon = [[round(0.55 * float(np.cos(a)), 4), round(0.55 * float(np.sin(a)), 4), 0.0] for a in angles]
    main = CONFIGS / "n5_quincunx.toml"
    s = summarize(run(main, "formation.kind=explicit", f"formation.positions_m={pentagon}", "takeoff.landing_s=1.0",
                      duration=8.0))
    assert s["formation_final"] == "pentagon" and s["formation_time_s"] == 7.0
    assert s["pentagon_time_s"] <= 2.05  # the take-off's end, when the drones first count as flying
    assert 1.02 < s["distance_am_gm_ratio"] < 1.04  # the regular pentagon's AM/GM is 1.029
    q = summarize(run(main, "radio.loss_probability=0.0", "takeoff.landing_s=0.0", duration=8.0))
    assert q["formation_final"] == "quincunx" and q["pentagon_time_s"] is None

