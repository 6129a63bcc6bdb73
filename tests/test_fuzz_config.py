"""Config fuzzing: mutated shipped configs either validate or fail cleanly, one line per problem."""

from __future__ import annotations

import contextlib
import copy
import io
import os
import re
import tomllib
import warnings
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st
from hypothesis.database import DirectoryBasedExampleDatabase, ReadOnlyDatabase

from cosim.cli import main
from cosim.config import ConfigError, load_config
from tests.conftest import SHIPPED_CONFIGS

DOCS = {p: tomllib.loads(p.read_text()) for p in SHIPPED_CONFIGS}
LINE = re.compile(r"^\S.*: (invalid TOML: .+|[\w.\-\[\] ()]+: .+)$")
WEIRD_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(allow_nan=True, allow_infinity=True),
    # st.builds: fresh objects, so that later mutations do not leak
    st.text(max_size=12), st.lists(st.integers(-5, 5), max_size=4), st.builds(list), st.builds(dict),
    st.dictionaries(st.text(min_size=1, max_size=6), st.integers(), max_size=2),
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path in a parsed TOML document (tables and list items included)."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


def _parent(doc: Any, path: tuple[Any, ...]) -> Any:
    for part in path[:-1]:
        doc = doc[part]
    return doc


@st.composite
def mutated(draw: st.DrawFn) -> dict[str, Any]:
    """A shipped config with one to three mutations: wrong types, deletions, unknown keys, nesting."""
    doc = copy.deepcopy(draw(st.sampled_from(list(DOCS.values()))))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        kind = draw(st.sampled_from(["replace", "delete", "unknown", "nest"]))
        if kind == "unknown" or not paths:
            target = doc if not paths else draw(st.sampled_from([doc, *[_parent(doc, p)[p[-1]] for p in paths
                                                                       if isinstance(_parent(doc, p)[p[-1]], dict)]]))
            target[draw(st.text("abcdefghij_", min_size=1, max_size=10))] = draw(WEIRD_VALUES)
            continue
        path = draw(st.sampled_from(paths))
        parent = _parent(doc, path)
        if kind == "delete":
            del parent[path[-1]]
        elif kind == "nest":
            parent[path[-1]] = {"value": parent[path[-1]]}
        else:
            parent[path[-1]] = draw(WEIRD_VALUES)
    return doc


def _dump(doc: dict[str, Any]) -> str:
    """TOML text for a document that may hold values TOML cannot express (those become bad syntax)."""
    def value(v: Any) -> str:
        if v is None:
            return "nil"  # not TOML: the loader must report invalid TOML, cleanly
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v) if v == v and abs(v) != float("inf") else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return "{" + ", ".join(f'"{k}" = {value(x)}' for k, x in v.items()) + "}"
    return "\n".join(f'"{k}" = {value(v)}' for k, v in doc.items()) + "\n"


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=mutated())
def test_mutated_configs_validate_or_fail_with_one_line_errors(tmp_path_factory: pytest.TempPathFactory,
                                                               doc: dict[str, Any]) -> None:
    """No exception but ConfigError; every error line names the file and a key (or says invalid TOML)."""
    path = tmp_path_factory.mktemp("fuzz") / "fuzzed.toml"
    path.write_text(_dump(doc))
    try:
        load_config(path)
    except ConfigError as exc:
        assert exc.lines
        for line in exc.lines:
            assert line.startswith(f"{path}: "), line
            assert "\n" not in line and "Traceback" not in line


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        ({"seed": "1"}, 3),
        ({"radio": {"loss_probability": 7}}, 3),
        ({"formation": {"kind": "pentagram"}}, 3),
        ({"firmware": {"tx_rate_hz": 1e308}}, 3),
        ({"swarming": {"smoothing_window": []}}, 3),
        ({"swarming": {"smoothing": "moving_average", "smoothing_window": 3}}, 0),
        ({"formation": {"kind": "random", "count": 7}}, 0),
    ],
)
def test_mutated_runs_exit_0_or_3_and_write_nothing_when_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], overrides: dict[str, Any], expected: int
) -> None:
    """Through the CLI: exit 0 with a result, or 3 with nothing in --out; never a traceback."""
    doc = copy.deepcopy(DOCS[next(p for p in DOCS if p.name == "smoke.toml")])
    for key, value in overrides.items():
        doc[key] = {**doc.get(key, {}), **value} if isinstance(value, dict) else value
    path = tmp_path / "mutated.toml"
    path.write_text(_dump(doc))
    out = tmp_path / "out"
    code = main(["run", str(path), "--out", str(out), "--quiet", "--duration", "0.5"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert code == expected, err
    if code == 3:
        assert not out.exists()
    else:
        assert [p.name for p in out.iterdir()] == ["smoke.h5"]


NUMERICAL = re.compile(r"^error: simulation stopped: t = \S+ s: [\w ]+ of agent \S+ "
                       r"(is not finite|diverges|failed) .+$")
MAX_RUN_AGENTS = 6  # budget: bigger swarms validate like small ones, and are run by their own tests
RUN_S = 0.1  # simulated seconds of each run (overriding a config's duration is a shortening: events may fall after)
GATE_DB = Path(__file__).parent / "hypothesis-db"
"""The gate property's example database, committed: every counterexample an exploration saved is replayed first."""
EXPLORE = int(os.environ.get("COSIM_GATE_EXAMPLES", "0"))
"""Set (e.g. to 500) to explore: random examples, counterexamples saved to :data:`GATE_DB` (commit them)."""
SUITE_EXAMPLES = 20
"""Examples of the suite's run of the gate property: its committed counterexamples, then a fixed-seed few."""


def assert_validated_config_runs(tmp: Path, doc: dict[str, Any]) -> None:
    """The gate: a config that loads runs (:data:`RUN_S`) to exit 0 with a result, or 1 naming drone, quantity, time."""
    path = tmp / "fuzzed.toml"
    path.write_text(_dump(doc))
    try:
        cfg = load_config(path, [f"duration_s={RUN_S}"]).config
    except ConfigError:
        return
    if len(cfg.agent_ids()) > MAX_RUN_AGENTS:
        return
    err = io.StringIO()
    with contextlib.redirect_stderr(err), warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning noise either
        code = main(["run", str(path), "--out", str(tmp / "out"), "--quiet", "--set", f"duration_s={RUN_S}"])
    lines = err.getvalue().splitlines()
    assert code in (0, 1), lines
    if code == 0:
        assert lines == [] and (tmp / "out" / f"{cfg.name}.h5").is_file()
    else:
        assert len(lines) == 1 and NUMERICAL.match(lines[0]), lines


def _fixed_seed_unless_exploring(test: Any) -> Any:
    return test if EXPLORE else seed(15)(test)


@pytest.mark.slow
@settings(max_examples=EXPLORE or SUITE_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck),
          database=DirectoryBasedExampleDatabase(GATE_DB) if EXPLORE else
          ReadOnlyDatabase(DirectoryBasedExampleDatabase(GATE_DB)))
@_fixed_seed_unless_exploring
@given(doc=mutated())
def test_configs_that_validate_run(tmp_path_factory: pytest.TempPathFactory, doc: dict[str, Any]) -> None:
    """validate ok means run exits 0, or 1 naming drone, quantity and time (the database key: keep this body)."""
    assert_validated_config_runs(tmp_path_factory.mktemp("gate"), doc)
