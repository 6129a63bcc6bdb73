"""``cosim sweep``: the sweep file, its expansion and seeds, and real sweeps on Dask.

The real sweeps share one 2-worker LocalCluster (module fixture) through
``--scheduler``; one test lets the sweep start its own default LocalCluster,
and one starts a separate ``dask scheduler`` + ``dask worker`` pair.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr

from cosim.analysis.windows import tail_metrics
from cosim.cli.exits import ExitCode
from cosim.cli.sweep import MISSING_DASK, add_commands
from cosim.config.loader import ConfigError, apply_overrides
from cosim.io.results import check_result, open_dataset, open_radio, read_attrs, read_provenance
from cosim.sweep import load_sweep, read_table, run_sweep
from cosim.sweep.spec import derive_seed, toml_value
from tests.conftest import CONFIGS, run_cli

SMOKE_SWEEP = CONFIGS / "sweeps" / "smoke.toml"
BASE = CONFIGS / "smoke.toml"
START_TIMEOUT_S = 60.0


def sweep_cli(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, dict[str, Any], str]:
    """Run ``cosim sweep ARGS --quiet --json`` in-process; returns (exit code, JSON, stderr)."""
    parser = argparse.ArgumentParser(prog="cosim")
    add_commands(parser.add_subparsers(dest="command", required=True))
    argv = ["sweep", *map(str, args), "--quiet", "--json"]
    parsed = parser.parse_args(argv)
    code = int(parsed.handler(parsed, argv))
    out, err = capsys.readouterr()
    return code, json.loads(out), err


def write_sweep(tmp_path: Path, body: str, name: str = "s.toml") -> Path:
    """A sweep file on the smoke config (by absolute path), with ``body`` after ``base``."""
    path = tmp_path / name
    path.write_text(f'base = "{BASE}"\n{body}', encoding="utf-8")
    return path


def sweep_errors(path: Path) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    return info.value.lines


# -- the sweep file -------------------------------------------------------------------------------


@pytest.mark.parametrize("path", sorted((CONFIGS / "sweeps").glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_sweep_validates(path: Path) -> None:
    """Every sweep in configs/sweeps/ loads with all its runs valid, names and seeds unique."""
    runs = load_sweep(path).runs
    assert runs and len({r.name for r in runs}) == len({r.seed for r in runs}) == len(runs)


def test_expansion_is_grid_times_zip_times_replicates(tmp_path: Path) -> None:
    """Grid axes then zip groups form one product (last fastest); replicates are innermost."""
    path = write_sweep(tmp_path, """seed = 3
replicates = 2
[set]
duration_s = 0.5
[grid]
"firmware.tx_schedule" = ["dual_phase", "periodic_random"]
"radio.loss_probability" = [0.0, 0.1, 0.2]
[[zip]]
"oscillator.coupling_k" = [0.05, 0.1]
"takeoff.duration_s" = [1.0, 0.5]
""")
    sweep = load_sweep(path)
    assert len(sweep.runs) == 2 * 3 * 2 * 2
    assert [r.index for r in sweep.runs] == list(range(24))
    assert [(r.point, r.replicate) for r in sweep.runs[:3]] == [(0, 0), (0, 1), (1, 0)]
    assert dict(sweep.runs[-1].values) == {"firmware.tx_schedule": "periodic_random", "radio.loss_probability": 0.2,
                                          "oscillator.coupling_k": 0.1, "takeoff.duration_s": 0.5}
    assert dict(sweep.runs[2].values)["oscillator.coupling_k"] == 0.1  # the zip group varies fastest
    run = sweep.runs[5]
    assert run.name == "s-p00002-r001" and run.overrides[0] == "duration_s=0.5"
    assert run.overrides[-2:] == ('name="s-p00002-r001"', f"seed={run.seed}")
    resolved = json.loads(run.resolved_json)
    assert resolved["seed"] == run.seed and resolved["radio"]["loss_probability"] == 0.1
    assert resolved["takeoff"]["duration_s"] == 1.0 and resolved["duration_s"] == 0.5


def test_seeds_are_distinct_reproducible_and_keyed_by_point_and_replicate(tmp_path: Path) -> None:
    """Seed of (p, r) = SeedSequence(seed, spawn_key=(p, r)); more replicates leave old seeds alone."""
    body = '[grid]\n"radio.loss_probability" = [0.0, 0.1, 0.2, 0.3]\n'
    small = load_sweep(write_sweep(tmp_path, f"seed = 5\nreplicates = 3\n{body}", "a.toml"))
    again = load_sweep(write_sweep(tmp_path, f"seed = 5\nreplicates = 3\n{body}", "b.toml"))
    more = load_sweep(write_sweep(tmp_path, f"seed = 5\nreplicates = 5\n{body}", "c.toml"))
    other = load_sweep(write_sweep(tmp_path, f"seed = 6\nreplicates = 3\n{body}", "d.toml"))
    seeds = [r.seed for r in small.runs]
    assert len(set(seeds)) == len(seeds) == 12
    assert seeds == [r.seed for r in again.runs]
    assert {(r.point, r.replicate): r.seed for r in small.runs}.items() <= \
        {(r.point, r.replicate): r.seed for r in more.runs}.items()
    assert not set(seeds) & {r.seed for r in other.runs}
    child = np.random.SeedSequence(5).spawn(3)[2].spawn(2)[1]  # spawn_key (2, 1)
    assert derive_seed(5, 2, 1) == int(child.generate_state(1, np.uint64)[0]) >> 1 == small.runs[7].seed
    with pytest.raises(ValueError, match=r"\(5, -1, 0\)"):
        derive_seed(5, -1, 0)


def test_nested_tables_mean_dotted_keys(tmp_path: Path) -> None:
    """``[grid.radio]`` with ``loss_probability = [...]`` is the axis ``radio.loss_probability``."""
    nested = load_sweep(write_sweep(tmp_path, "seed = 1\n[grid.radio]\nloss_probability = [0.0, 0.5]\n", "n.toml"))
    dotted = load_sweep(write_sweep(tmp_path, 'seed = 1\n[grid]\n"radio.loss_probability" = [0.0, 0.5]\n', "d.toml"))
    assert nested.spec.axis_keys() == ["radio.loss_probability"]
    assert [r.resolved_json.replace("n-p", "d-p") for r in nested.runs] == [r.resolved_json for r in dotted.runs]


def test_every_problem_of_the_sweep_file_is_reported_at_once(tmp_path: Path) -> None:
    """Unknown keys (with a hint), bad values, empty axes, reserved and repeated keys, unequal zips."""
    path = write_sweep(tmp_path, """seed = 1
replicate = 2
[set]
seed = 4
[grid]
"radio.loss_probability" = [0.1]
"formation.count" = []
[[zip]]
"radio.loss_probability" = [0.2, 0.3]
"takeoff.duration_s" = [1.0]
""")
    lines = sweep_errors(path)
    assert f"{path}: replicate: unknown key (did you mean 'replicates'?) (got 2)" in lines
    assert f"{path}: grid.formation.count: List should have at least 1 item after validation, not 0 (got [])" in lines
    assert len(lines) == 2  # the cross-field checks run once the fields are valid
    del_bad = path.read_text().replace("replicate = 2\n", "").replace('"formation.count" = []\n', "")
    path.write_text(del_bad)
    assert sweep_errors(path) == [
        f"{path}: set.seed: the sweep sets name and seed of every run (got 'seed')",
        f"{path}: zip.0.radio.loss_probability: key already varied or set in grid (got 'radio.loss_probability')",
        f"{path}: zip.0: zipped axes must have equal lengths (got {{'radio.loss_probability': 2, "
        "'takeoff.duration_s': 1})",
    ]


def test_missing_seed_and_unreadable_files_are_config_errors(tmp_path: Path) -> None:
    """seed is required; a missing sweep file or base config is one error line."""
    assert sweep_errors(write_sweep(tmp_path, "")) == [f"{tmp_path / 's.toml'}: seed: Field required"]
    (line,) = sweep_errors(tmp_path / "absent.toml")
    assert line.startswith(f"{tmp_path / 'absent.toml'}: cannot read the file")
    (tmp_path / "b.toml").write_text('base = "nope.toml"\nseed = 1\n')
    (line,) = sweep_errors(tmp_path / "b.toml")
    assert line.startswith(f"{tmp_path / 'nope.toml'}: cannot read the file")


def test_invalid_grid_points_are_all_reported_before_anything_runs(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Each bad point is named with its values and the config loader's message; exit 3, nothing written."""
    path = write_sweep(tmp_path, 'seed = 1\nreplicates = 3\n[grid]\n"radio.loss_probability" = [0.1, 1.5, -0.2]\n'
                                 '"firmware.tx_schedule" = ["dual_phase", "sometimes"]\n')
    lines = sweep_errors(path)
    assert len(lines) == 7  # 5 of the 6 points are bad, 2 of them twice; each point once, not per replicate
    assert (f"{path}: point 2 (radio.loss_probability=1.5, firmware.tx_schedule=\"dual_phase\"): "
            "radio.loss_probability: Input should be less than or equal to 1 (got 1.5)") in lines
    code, report, err = sweep_cli(capsys, path, "--out", tmp_path / "out")
    assert code == ExitCode.CONFIG and report["status"] == "config_error" and report["errors"] == lines
    assert err.splitlines() == [f"error: {line}" for line in lines] and not (tmp_path / "out").exists()


def test_without_dask_the_sweep_exits_8_naming_the_extra(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """dask.distributed is the ``sweep`` extra: a valid sweep without it exits 8 with the install line, runs nothing."""
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed: find_spec gives None
    code, report, err = sweep_cli(capsys, SMOKE_SWEEP, "--out", tmp_path / "out")
    assert code == ExitCode.MISSING_EXTRA == 8 and report["status"] == "missing_extra"
    assert err == f"error: {MISSING_DASK}\n" and "pip install -e '.[sweep]'" in err
    assert not (tmp_path / "out").exists()
    bad = write_sweep(tmp_path, 'seed = 1\n[grid]\n"radio.loss_probability" = [1.5]\n')
    assert sweep_cli(capsys, bad, "--out", tmp_path / "out")[0] == ExitCode.CONFIG  # the file is checked first


@pytest.mark.parametrize("value", [0, -3, 2**62, 0.1, -1e-300, float("inf"), True, "dual_phase", 'a "q" \\ é',
                                   [1.0, 2.0], [[0, 1], [2, 3]], {"x": 1, "y z": [True]}, []])
def test_override_values_round_trip_through_the_loader(value: Any) -> None:
    """toml_value writes what apply_overrides reads back as the same value."""
    data: dict[str, Any] = {}
    assert apply_overrides(data, [f"a.b={toml_value(value)}"]) == []
    assert data == {"a": {"b": value}}


def test_a_value_toml_cannot_hold_is_refused() -> None:
    with pytest.raises(ValueError, match=r"NoneType.*\(got None\)"):
        toml_value(None)


def test_a_result_of_another_config_is_not_overwritten(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A complete file under a run's name made from another config: exit 4 before anything runs."""
    sweep = load_sweep(SMOKE_SWEEP)
    run_cli(BASE, tmp_path / "out" / "runs", f"name={sweep.runs[1].name}", duration=0.5)
    capsys.readouterr()
    code, report, _ = sweep_cli(capsys, SMOKE_SWEEP, "--out", tmp_path / "out")
    assert code == ExitCode.OUTPUT
    assert report["errors"] == [f"{tmp_path / 'out' / 'runs' / sweep.runs[1].file_name}: holds a result of another "
                                "config than run 1 of this sweep (delete it or use another --out)"]
    assert sorted(p.name for p in (tmp_path / "out" / "runs").iterdir()) == [sweep.runs[1].file_name]


def test_a_stored_config_matches_when_the_keys_both_know_agree() -> None:
    """Fields added by another cosim version are ignored; a differing value is not."""
    from cosim.sweep.execute import _same_config

    expected = json.dumps({"seed": 1, "radio": {"loss_probability": 0.1}, "new": {"x": 1}})
    assert _same_config(json.dumps({"seed": 1, "radio": {"loss_probability": 0.1}, "old": 2}), expected)
    assert not _same_config(json.dumps({"seed": 1, "radio": {"loss_probability": 0.2}}), expected)
    assert not _same_config(None, expected)


# -- real sweeps ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    """A 2-worker LocalCluster of single-threaded processes, as the sweep makes by default."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as local:
        yield local


@pytest.fixture(scope="module")
def smoke_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``cosim sweep configs/sweeps/smoke.toml --workers 2``, on a LocalCluster of its own; the out dir."""
    out = tmp_path_factory.mktemp("smoke") / "out"
    parser = argparse.ArgumentParser(prog="cosim")
    add_commands(parser.add_subparsers(dest="command", required=True))
    argv = ["sweep", str(SMOKE_SWEEP), "--out", str(out), "--workers", "2", "--quiet"]
    args = parser.parse_args(argv)
    assert args.handler(args, argv) == ExitCode.OK
    return out


def test_local_sweep_writes_one_file_per_run_and_the_table(smoke_out: Path) -> None:
    """4 complete results plus a table that xarray reads on dimension ``run`` and a CSV with the same rows."""
    out = smoke_out
    sweep = load_sweep(SMOKE_SWEEP)
    files = sorted((out / "runs").glob("*.h5"))
    assert [f.name for f in files] == [r.file_name for r in sweep.runs]
    for f, run in zip(files, sweep.runs, strict=True):
        check_result(f)
        assert read_attrs(f)["seed_entropy"] == str(run.seed)
    table = xr.open_dataset(out / "summary.h5", engine="h5netcdf")
    assert table.sizes == {"run": 4} and table["run"].values.tolist() == [0, 1, 2, 3]
    assert table["status"].values.tolist() == ["complete"] * 4
    assert table["seed"].values.tolist() == [r.seed for r in sweep.runs]
    assert table["firmware.tx_schedule"].values.tolist() == ["dual_phase"] * 2 + ["periodic_random"] * 2
    assert table["tx_schedule"].values.tolist() == table["firmware.tx_schedule"].values.tolist()
    assert (table["n_frames"].values > 0).all() and table["collided_fraction_all"].dtype == np.float64
    with open(out / "summary.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [row["name"] for row in rows] == table["name"].values.tolist()
    assert rows[3]["n_frames"] == str(int(table["n_frames"][3]))
    assert not list(out.rglob("*.part"))


def test_rerun_skips_every_complete_run(smoke_out: Path, capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """The second time nothing runs (no cluster is even started) and no result is touched."""
    from cosim.sweep import execute

    def no_cluster(*_args: Any) -> Any:
        raise AssertionError("a rerun with every result complete started a Dask cluster")

    monkeypatch.setattr(execute, "_dask_client", no_cluster)
    out = smoke_out
    before = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*.h5")}
    code, report, _ = sweep_cli(capsys, SMOKE_SWEEP, "--out", out)
    assert code == ExitCode.OK and (report["n_skipped"], report["n_ran"], report["n_failed"]) == (4, 0, 0)
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*.h5")} == before
    assert read_table(out / "summary.h5")["status"].values.tolist() == ["complete"] * 4


def test_a_rerun_trusts_a_current_summary_and_checks_a_changed_result(
        smoke_out: Path, cluster: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A result whose stored summary matches its size and mtime is skipped unchecked; one changed since is
    checked whole, found damaged and run again."""
    from cosim.sweep import execute

    runs = tmp_path / "out" / "runs"
    shutil.copytree(smoke_out / "runs", runs)  # copy2: sizes and mtimes kept, so the summaries still match
    sweep = load_sweep(SMOKE_SWEEP)
    damaged = runs / sweep.runs[1].file_name
    damaged.write_bytes(damaged.read_bytes()[:4096])
    checked: dict[str, bool] = {}

    def spy(path: Path, *, check: bool = True) -> dict[str, str]:
        checked[Path(path).name] = check
        return read_provenance(path, check=check)

    monkeypatch.setattr(execute, "read_provenance", spy)
    result = run_sweep(sweep, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False)
    assert (result.n_skipped, result.n_ran, result.n_failed) == (3, 1, 0)
    assert checked == {run.file_name: run.index == 1 for run in sweep.runs}
    check_result(damaged)
    assert read_attrs(damaged)["seed_entropy"] == str(sweep.runs[1].seed)


@pytest.mark.slow
def test_a_new_tail_adds_the_tail_metrics_without_running_again(
        cluster: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """tail_s adds the channel of each run's last seconds; changing it resummarises, never reruns."""
    body = 'seed = 5\nreplicates = 1\n[set]\nduration_s = 1.0\n'
    path = write_sweep(tmp_path, body)
    out = tmp_path / "out"
    code, report, err = sweep_cli(capsys, path, "--out", out, "--scheduler", cluster.scheduler_address)
    assert code == ExitCode.OK and report["n_ran"] == 1, err
    assert "collisions_tail" not in read_table(out / "summary.h5")
    result = next((out / "runs").glob("*.h5"))
    made = result.stat().st_mtime_ns
    path.write_text(path.read_text().replace("replicates = 1", "replicates = 1\ntail_s = 0.5"))
    code, report, err = sweep_cli(capsys, path, "--out", out, "--scheduler", cluster.scheduler_address)
    assert code == ExitCode.OK and report["n_failed"] == 0, err
    assert result.stat().st_mtime_ns == made
    row = read_table(out / "summary.h5").isel(run=0)
    expected = tail_metrics(open_radio(result), 1.0, 0.5)
    assert expected["frames_tail"] > 0
    for key, value in expected.items():
        got = row[key].item()
        assert np.isnan(got) if value is None else got == value, key
    code, report, _ = sweep_cli(capsys, path, "--out", out)
    assert report["n_skipped"] == 1  # the stored summary now has this tail


def test_a_run_in_a_sweep_equals_the_same_run_alone(smoke_out: Path, tmp_path: Path) -> None:
    """`cosim run BASE --set ... --seed S` reproduces the sweep's run, dataset for dataset."""
    out = smoke_out
    run = load_sweep(SMOKE_SWEEP).runs[3]
    sets = [o for o in run.overrides if not o.startswith(("name=", "seed="))]
    alone = run_cli(BASE, tmp_path, *sets, seed=run.seed)
    in_sweep = out / "runs" / run.file_name
    for group in (None, "radio", "events"):
        assert open_dataset(alone, group).equals(open_dataset(in_sweep, group)), group


def test_a_run_that_raises_is_recorded_and_the_sweep_goes_on(
        cluster: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A run whose result cannot be renamed into place fails alone: exit 1, table still written."""
    sweep = load_sweep(SMOKE_SWEEP)
    blocker = tmp_path / "runs" / sweep.runs[2].file_name
    blocker.mkdir(parents=True)
    (blocker / "keep").write_text("a directory where the result should go")
    code, report, err = sweep_cli(capsys, SMOKE_SWEEP, "--out", tmp_path, "--scheduler", cluster.scheduler_address)
    assert code == ExitCode.RUN_FAILED and (report["n_ran"], report["n_failed"]) == (3, 1)
    table = read_table(tmp_path / "summary.h5")
    assert table["status"].values.tolist() == ["complete", "complete", "failed", "complete"]
    # the runner reports the failed rename as an OutputError naming the cause and the kept .part
    error = str(table["error"].values[2])
    assert error.startswith("OutputError: ") and "Is a directory" in error, error
    frames = table["n_frames"].values
    assert np.isnan(frames[2]) and not np.isnan(np.delete(frames, 2)).any()
    assert f"error: run 2 ({sweep.runs[2].name}): OutputError" in err


@pytest.mark.slow
def test_killing_a_worker_mid_sweep_still_yields_every_result(cluster: Any, tmp_path: Path) -> None:
    """SIGKILL one worker process once results start to appear; its run is rescheduled and completes."""
    from distributed import Client

    path = write_sweep(tmp_path, 'seed = 2\nreplicates = 3\n[set]\nduration_s = 1.0\n'
                                 '[grid]\n"firmware.tx_schedule" = ["dual_phase", "periodic_random"]\n')
    sweep = load_sweep(path)
    with Client(cluster) as client:
        pids = sorted(client.run(os.getpid).values())
    killed: dict[str, int] = {}

    def kill_when_results_appear() -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not list((tmp_path / "out" / "runs").glob("*.h5")) and time.monotonic() < deadline:
            time.sleep(0.01)
        killed["done_before"] = len(list((tmp_path / "out" / "runs").glob("*.h5")))
        os.kill(pids[0], signal.SIGKILL)

    killer = threading.Thread(target=kill_when_results_appear)
    killer.start()
    result = run_sweep(sweep, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False)
    killer.join()
    assert killed["done_before"] < len(sweep.runs) - 2  # killed mid-sweep
    assert result.n_failed == 0 and result.n_complete == len(sweep.runs) == 6
    for run in sweep.runs:
        check_result(tmp_path / "out" / "runs" / run.file_name)


@pytest.fixture
def external_scheduler(tmp_path: Path) -> Iterator[Path]:
    """A separate ``dask scheduler`` and ``dask worker`` on localhost; yields the scheduler file."""
    from distributed import Client

    scheduler_file = tmp_path / "scheduler.json"
    common = ["--no-dashboard", "--host", "127.0.0.1", "--scheduler-file", str(scheduler_file)]
    procs = [_start([sys.executable, "-m", "dask", "scheduler", "--port", "0", *common], tmp_path)]
    try:
        _wait_for(scheduler_file.exists, "the scheduler file")
        procs.append(_start([sys.executable, "-m", "dask", "worker", "--nworkers", "1", "--nthreads", "1",
                             "--local-directory", str(tmp_path / "worker"), *common], tmp_path))
        with Client(scheduler_file=str(scheduler_file), timeout=START_TIMEOUT_S) as client:
            client.wait_for_workers(1, timeout=START_TIMEOUT_S)
        yield scheduler_file
    finally:
        for proc in reversed(procs):
            _stop(proc)


@pytest.mark.slow
def test_the_same_sweep_runs_on_a_separately_started_scheduler_and_worker(
        external_scheduler: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--scheduler tcp://... (and a scheduler file) send the unchanged sweep to an existing cluster."""
    address = json.loads(external_scheduler.read_text())["address"]
    path = write_sweep(tmp_path, 'seed = 9\n[set]\nduration_s = 0.5\n[grid]\n"radio.loss_probability" = [0.0, 0.3]\n')
    code, report, err = sweep_cli(capsys, path, "--out", tmp_path / "a", "--scheduler", address)
    assert code == ExitCode.OK, err
    assert (report["n_complete"], report["n_ran"]) == (2, 2)
    code, report, err = sweep_cli(capsys, path, "--out", tmp_path / "b", "--scheduler", external_scheduler)
    assert code == ExitCode.OK and report["n_ran"] == 2, err
    tables = [read_table(tmp_path / out / "summary.h5") for out in ("a", "b")]
    assert [t["status"].values.tolist() for t in tables] == [["complete"] * 2] * 2
    assert tables[0]["n_frames"].equals(tables[1]["n_frames"])  # same seeds, same runs


def _start(cmd: list[str], cwd: Path) -> subprocess.Popen[bytes]:
    with open(cwd / f"{cmd[3]}.log", "wb") as log:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(cmd, cwd=cwd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM the process group we started, then SIGKILL it if it lingers."""
    for sig, wait_s in ((signal.SIGTERM, 15.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=wait_s)
            break
        except subprocess.TimeoutExpired:
            continue


def _wait_for(condition: Any, what: str) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} did not appear within {START_TIMEOUT_S} s")
        time.sleep(0.05)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_successful_sweep_writes_nothing_to_stderr(tmp_path: Path) -> None:
    """`cosim sweep` as a user runs it (its own LocalCluster): exit 0 and an empty stderr (no Dask chatter)."""
    cmd = [str(Path(sys.executable).parent / "cosim"), "sweep", str(SMOKE_SWEEP), "--out", str(tmp_path / "out"),
           "--workers", "1", "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, timeout=240, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr.decode()
    assert proc.stderr.decode() == ""
