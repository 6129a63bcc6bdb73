"""Who hears whom in a range-limited swarm: the link table gives the outcome matrix's graphs, window by window."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.analysis.connectivity import connectivity, connectivity_from_links
from cosim.analysis.summary import summarize
from cosim.io.results import open_radio
from tests.conftest import CONFIGS, run_cli


@pytest.fixture(scope="module")
def range_limited(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """configs/range_limited_n100.toml for 3 s."""
    return run_cli(CONFIGS / "range_limited_n100.toml", tmp_path_factory.mktemp("rl"), duration=3.0)


def test_link_table_graphs_equal_the_outcome_matrix_graphs(range_limited: Path) -> None:
    """Same nodes, weighted edges, components, diameter and hidden-terminal pairs in every window."""
    radio = open_radio(range_limited)
    from_matrix, from_links = connectivity(radio, 1.0), connectivity_from_links(radio)
    assert [w.start_s for w in from_links] == [w.start_s for w in from_matrix]
    for a, b in zip(from_matrix, from_links):
        assert sorted(a.graph.nodes) == sorted(b.graph.nodes)
        assert sorted(a.graph.edges(data="weight")) == sorted(b.graph.edges(data="weight"))
        assert (a.n_weak_components, a.n_strong_components, a.diameter) == (
            b.n_weak_components, b.n_strong_components, b.diameter)
        assert a.hidden_pairs == b.hidden_pairs


def test_summary_reports_a_multi_hop_topology_with_hidden_terminals(range_limited: Path) -> None:
    """100 drones over 1 km^2 (177 m range): a few neighbours each, hidden terminals, not one clique."""
    s = summarize(range_limited)
    assert s["link_table"] == "complete" and s["connectivity_windows"] == 3
    assert 100 * 3 < s["heard_edges_mean"] < 100 * 20  # 3..20 neighbours per drone
    assert s["hidden_pairs_mean"] > 100
    assert s["delivered_fraction_all"] < 0.2  # most of the swarm is out of range of any one sender


def test_link_table_max_rows_is_a_config_key_and_passing_it_warns(range_limited: Path, tmp_path: Path) -> None:
    """record.link_table_max_rows bounds the table: the windows before it are kept, a warning names the key."""
    whole = open_radio(range_limited)
    first = int((whole["link_window"] == 0).sum())  # the rows of window 0
    with pytest.warns(UserWarning, match="would pass record.link_table_max_rows"):
        path = run_cli(CONFIGS / "range_limited_n100.toml", tmp_path, f"record.link_table_max_rows={first}",
                       duration=3.0)
    radio = open_radio(path)
    assert radio.attrs["link_table"] == "truncated before window 1"
    assert radio.sizes["link"] == first and set(radio["link_window"].values.tolist()) == {0}
