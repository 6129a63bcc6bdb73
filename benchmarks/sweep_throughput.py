"""Sweep throughput: the same short n5 runs in one process, on a local cluster, and on a hand-started one.

    .venv/bin/python benchmarks/sweep_throughput.py [--runs 1000] [--duration 1.0] [--workers 2]

Three ways to make ``--runs`` results of ``configs/n5_quincunx.toml`` cut to
``--duration`` simulated seconds (replicates of one sweep point: distinct seeds):

* ``one process``: :func:`cosim.sweep.execute.execute_run` in a loop, after one
  warm-up run (kernels loaded): the per-run cost with no distribution at all;
* ``local cluster``: ``cosim sweep``'s own path (``run_sweep(workers=W)``), worker
  start-up and their kernel loads included, as a user pays them;
* ``hand-started``: ``dask scheduler`` and ``W`` single-threaded ``dask worker``
  processes started here as a user would on a cluster (with the bookkeeping
  intervals of ``cosim sweep``'s own cluster as environment variables, as
  ``cosim/sweep/README.md`` tells a user to), then ``run_sweep(scheduler=FILE)``.

Efficiency = runs per second / (W x the one-process rate); overhead per run =
W x wall / runs - the one-process time per run. CPU per run counts every
process of the mode (this one with its client, scheduler and nannies, and the
workers and hand-started processes once they have exited): on a machine that
other work shares, it shows the cost that the wall figures mix with the load.
Prints a table and appends one JSON line per mode to
``benchmarks/out/sweep_throughput.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from cosim.sweep import load_sweep, run_sweep
from cosim.sweep.execute import LOCAL_CLUSTER_CONFIG, RunTask, execute_run
from cosim.sweep.spec import Sweep

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out" / "sweep_throughput.jsonl"
START_TIMEOUT_S = 120.0


def make_sweep(where: Path, runs: int, duration_s: float) -> Sweep:
    """``runs`` replicates of the n5 quincunx cut to ``duration_s`` (no landing inside so short a run)."""
    spec = where / "throughput.toml"
    spec.write_text("\n".join([
        f"base = {json.dumps(str(ROOT / 'configs' / 'n5_quincunx.toml'))}", 'name = "throughput"', "seed = 1",
        f"replicates = {runs}", "[set]", f"duration_s = {duration_s}", "\"takeoff.landing_s\" = 0.0", ""]))
    return load_sweep(spec)


def cpu_s() -> float:
    """CPU seconds of this process and of its exited, waited-for descendants."""
    mine, theirs = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return mine.ru_utime + mine.ru_stime + theirs.ru_utime + theirs.ru_stime


def one_process(sweep: Sweep, out: Path) -> dict[str, Any]:
    """Every run through ``execute_run`` in this process, timed after one warm-up run."""
    tasks = [RunTask(r.index, r.name, sweep.base.text, str(sweep.base.path), r.overrides, str(out), ())
             for r in sweep.runs]
    out.mkdir(parents=True)
    execute_run(replace(tasks[0], name="warm_up"))  # loads the kernels
    wall0, cpu0 = time.perf_counter(), cpu_s()
    failed = sum(execute_run(task)["status"] != "complete" for task in tasks)
    return {"wall_s": time.perf_counter() - wall0, "cpu_s": cpu_s() - cpu0, "failed": failed}


def local_cluster(sweep: Sweep, out: Path, workers: int) -> dict[str, Any]:
    """``cosim sweep``'s path: a new LocalCluster of ``workers`` single-threaded processes."""
    wall0, cpu0 = time.perf_counter(), cpu_s()
    result = run_sweep(sweep, out, workers=workers, progress=False)
    return {"wall_s": time.perf_counter() - wall0, "cpu_s": cpu_s() - cpu0, "failed": result.n_failed}


def bookkeeping_env() -> dict[str, str]:
    """:data:`LOCAL_CLUSTER_CONFIG` as Dask's environment variables (``a.b-c`` -> ``DASK_A__B_C``)."""
    return {"DASK_" + key.replace(".", "__").replace("-", "_").upper(): value
            for key, value in LOCAL_CLUSTER_CONFIG.items()}


def hand_started(sweep: Sweep, out: Path, workers: int) -> dict[str, Any]:
    """A ``dask scheduler`` and ``workers`` ``dask worker`` processes started by hand, then the sweep on them."""
    from distributed import Client

    dask = str(Path(sys.executable).with_name("dask"))
    file = out.parent / f"{out.name}.scheduler.json"
    quiet: dict[str, Any] = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL,
                             "env": {**os.environ, **bookkeeping_env()}}
    cpu0 = cpu_s()
    procs = [subprocess.Popen([dask, "scheduler", "--scheduler-file", str(file), "--port", "0",
                               "--no-dashboard"], **quiet)]
    try:
        wall0 = time.perf_counter()
        while not file.exists():
            if time.perf_counter() - wall0 > START_TIMEOUT_S:
                raise TimeoutError(f"no scheduler file after {START_TIMEOUT_S} s")
            time.sleep(0.1)
        procs += [subprocess.Popen([dask, "worker", "--scheduler-file", str(file), "--nthreads", "1",
                                    "--no-dashboard"], **quiet) for _ in range(workers)]
        with Client(scheduler_file=str(file)) as client:
            client.wait_for_workers(workers, timeout=START_TIMEOUT_S)
        result = run_sweep(sweep, out, scheduler=str(file), progress=False)
        wall_s = time.perf_counter() - wall0
    finally:
        for proc in reversed(procs):
            proc.terminate()
            proc.wait(timeout=30)
    return {"wall_s": wall_s, "cpu_s": cpu_s() - cpu0, "failed": result.n_failed}


def main(argv: list[str] | None = None) -> int:
    """Measure the three modes one after the other and print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=1000)
    p.add_argument("--duration", type=float, default=1.0, help="simulated seconds per run")
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="cosim-throughput-") as tmp:
        where = Path(tmp)
        sweep = make_sweep(where, a.runs, a.duration)
        base = one_process(sweep, where / "one")
        modes = {"one process": base, "local cluster": local_cluster(sweep, where / "local", a.workers),
                 "hand-started": hand_started(sweep, where / "hand", a.workers)}
    per_run_s = base["wall_s"] / a.runs
    print(f"{a.runs} runs of n5_quincunx x {a.duration} s, {a.workers} workers; load "
          f"{Path('/proc/loadavg').read_text().split()[:3]}")
    print("| mode | wall s | runs/s | efficiency | overhead per run ms | CPU per run ms |\n"
          "|---|---:|---:|---:|---:|---:|")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    with OUT.open("a", encoding="utf-8") as log:
        for mode, got in modes.items():
            workers = 1 if mode == "one process" else a.workers
            rate = a.runs / got["wall_s"]
            efficiency = rate / (workers / per_run_s)
            overhead_ms = 1000 * (workers * got["wall_s"] / a.runs - per_run_s)
            print(f"| {mode} | {got['wall_s']:.1f} | {rate:.2f} | {efficiency:.2f} | {overhead_ms:.0f} | "
                  f"{1000 * got['cpu_s'] / a.runs:.0f} |")
            log.write(json.dumps({"mode": mode, "runs": a.runs, "duration_s": a.duration, "workers": workers,
                                  "efficiency": efficiency, "overhead_ms": overhead_ms, **got}) + "\n")
    failed = sum(got["failed"] for got in modes.values())
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
