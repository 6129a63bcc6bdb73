"""Reproducibility across processes: a run inside ``cosim sweep`` equals the same run alone, bit for bit.

Both go through the installed ``cosim`` script in fresh processes (the sweep's
run in a Dask worker process); every dataset of every group is compared byte
for byte, and so are the root attributes and provenance except what records
the wall clock or the command line. ``tests/test_sweep.py`` compares the
decoded datasets of an in-process sweep with ``xarray.Dataset.equals`` (which
treats NaN as equal to NaN and ignores attributes); this is the strict version.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from cosim.sweep import load_sweep
from tests.conftest import CONFIGS

COSIM = Path(sys.executable).parent / "cosim"
SMOKE_SWEEP = CONFIGS / "sweeps" / "smoke.toml"
BASE = CONFIGS / "smoke.toml"
WALL_CLOCK_ATTRS = {"created_utc", "finished_utc", "wall_time_s"}
COMMAND_LINE_PROVENANCE = {"argv", "created_utc", "config_source", "git_dirty"}
TIMEOUT_S = 300.0


def cosim(*argv: object) -> str:
    """Run the installed script; its stdout (exit 0 asserted)."""
    done = subprocess.run([str(COSIM), *map(str, argv)], capture_output=True, text=True, timeout=TIMEOUT_S,
                          check=False)
    assert done.returncode == 0, done.stderr
    return done.stdout


def everything(path: Path) -> tuple[dict[str, Any], dict[str, bytes], dict[str, str]]:
    """(root attributes, raw bytes of every dataset by path, provenance strings) of a result."""
    data: dict[str, bytes] = {}
    with h5py.File(path, "r") as f:
        attrs = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in f.attrs.items()}

        def visit(name: str, obj: Any) -> None:
            if isinstance(obj, h5py.Dataset) and not name.startswith("provenance/"):
                value = obj[()]
                data[name] = repr(value.tolist()).encode() if obj.dtype.kind == "O" else \
                    np.asarray(value).tobytes() + str(obj.dtype).encode() + str(obj.shape).encode()

        f.visititems(visit)
        provenance = {k: f["provenance"][k].asstr()[()] for k in f["provenance"]}
    return attrs, data, provenance


@pytest.mark.slow
def test_a_sweep_run_equals_the_same_run_alone_bit_for_bit(tmp_path: Path) -> None:
    """Run 3 of the smoke sweep (periodic_random, replicate 1) against ``cosim run`` with its overrides."""
    sweep_out, alone_out = tmp_path / "sweep", tmp_path / "alone"
    report = json.loads(cosim("sweep", SMOKE_SWEEP, "--out", sweep_out, "--workers", "1", "--quiet", "--json"))
    assert report["n_failed"] == 0
    run = load_sweep(SMOKE_SWEEP).runs[3]
    assert any(o.startswith("seed=") for o in run.overrides) and any(o.startswith("name=") for o in run.overrides)
    sets = [arg for item in run.overrides for arg in ("--set", item)]
    alone = json.loads(cosim("run", BASE, "--out", alone_out, "--quiet", "--json", *sets))["output"]
    attrs_a, data_a, prov_a = everything(Path(alone))
    attrs_s, data_s, prov_s = everything(sweep_out / "runs" / run.file_name)
    assert attrs_a["seed_entropy"] == str(run.seed)
    assert data_a.keys() == data_s.keys() and len(data_a) > 20
    for name in data_a:
        assert data_a[name] == data_s[name], name
    assert {k: v for k, v in attrs_a.items() if k not in WALL_CLOCK_ATTRS} == \
        {k: v for k, v in attrs_s.items() if k not in WALL_CLOCK_ATTRS}
    assert {k: v for k, v in prov_a.items() if k not in COMMAND_LINE_PROVENANCE} == \
        {k: v for k, v in prov_s.items() if k not in COMMAND_LINE_PROVENANCE}
