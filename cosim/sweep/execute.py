"""Run a sweep's runs as Dask tasks, one HDF5 file each, resumably.

Layout of the output directory::

    DIR/runs/<run>.h5              one result per run (cosim.core.runner.run, in the worker)
    DIR/runs/<run>.summary.json    its summarize() metrics, keyed to the file's size and mtime
    DIR/summary.h5, DIR/summary.csv  the table (cosim.sweep.table)

A Dask task carries one or more runs (:mod:`cosim.sweep.chunks` sizes it) as
plain data only (config text, override strings, paths); the worker builds
each run's config, runs it, summarises the file it wrote and returns a small
dict per run. A run whose complete result exists is not run again; a run that
raises is recorded with its error; a task whose worker dies is rescheduled by
the Dask scheduler (``distributed.scheduler.allowed-failures`` times; then
each of its runs is tried in a task of its own, and a run whose task fails so
is recorded as failed with ``KilledWorker``).
"""

from __future__ import annotations

import importlib.util
import json
import logging
import os
import secrets
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from cosim.analysis.summary import summarize
from cosim.analysis.windows import tail_metrics
from cosim.core import interrupt
from cosim.core.runner import OutputError, check_output, run
from cosim.io.results import ResultError, check_result, open_radio, read_attrs, read_provenance
from cosim.sweep.chunks import TaskFeed
from cosim.sweep.spec import Sweep, SweepRun, build_config, flatten
from cosim.sweep.table import rows, write_table

if TYPE_CHECKING:
    from distributed import Client, Future

RUNS_DIR = "runs"
CONNECT_TIMEOUT_S = 30.0
MIN_IN_FLIGHT = 16
POLL_S = 0.1
"""Seconds between two looks at finished runs and at a recorded signal."""
LOCAL_CLUSTER_CONFIG = {
    "distributed.admin.tick.interval": "200ms",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.profile.interval": "100ms",
}
"""Dask settings of the local cluster: its periodic bookkeeping (event-loop ticks, system monitor,
the profiler's stack samples; defaults 20 ms, 0.5 s, 10 ms) took ~15 % of a core beside 2 busy workers."""
Outcome = dict[str, Any]


class SchedulerError(Exception):
    """The Dask scheduler given by ``--scheduler`` cannot be reached."""


@dataclass(frozen=True)
class RunTask:
    """What a worker needs to make one result: plain strings only."""

    index: int
    name: str
    config_text: str
    config_source: str
    overrides: tuple[str, ...]
    out_dir: str
    argv: tuple[str, ...]
    tail_s: float | None = None


@dataclass(frozen=True)
class SweepResult:
    """What a finished sweep did.

    ``rows`` is the table (:func:`cosim.sweep.table.rows`); ``n_skipped`` runs
    were complete before, ``n_ran`` completed now and ``n_failed`` failed now.
    """

    rows: list[dict[str, Any]]
    table_h5: Path
    table_csv: Path
    n_ran: int
    n_skipped: int
    n_failed: int
    wall_time_s: float

    @property
    def n_complete(self) -> int:
        """Runs whose complete result exists now."""
        return sum(row["status"] == "complete" for row in self.rows)


def execute_run(task: RunTask) -> Outcome:
    """Make (or find) one run's result and summarise it; never raises an ``Exception``.

    Runs inside a Dask worker. An existing complete result is kept (and its
    summary, if stored with this tail), so a task that the scheduler
    reschedules after its worker died finishes the job.
    """
    final = Path(task.out_dir) / f"{task.name}.h5"  # as cosim.core.runner.result_path names it
    try:
        if not _is_complete(final):
            loaded = build_config(task.config_text, task.config_source, task.overrides)
            run(loaded, Path(task.out_dir), force=final.exists(), progress=False, argv=task.argv)
        record = _read_sidecar(final, task.tail_s) or _write_sidecar(final, task.tail_s)
    except Exception as exc:  # a run that raises is a row of the table, not the end of the sweep
        return {"index": task.index, "status": "failed", "error": _error_text(exc)}
    return {"index": task.index, "status": "complete", "error": "", **record}


def execute_chunk(tasks: Sequence[RunTask]) -> tuple[list[Outcome], float]:
    """:func:`execute_run` of each task in turn (one Dask task); the outcomes and the wall seconds they took."""
    wall0 = time.perf_counter()
    outcomes = [execute_run(task) for task in tasks]
    return outcomes, time.perf_counter() - wall0


def run_sweep(sweep: Sweep, out_dir: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, argv: Sequence[str] = (), max_in_flight: int | None = None) -> SweepResult:
    """Run every run of ``sweep`` that has no complete result yet, then write the table.

    Parameters
    ----------
    sweep : from :func:`cosim.sweep.spec.load_sweep`.
    out_dir : results go to ``out_dir/runs``, the table to ``out_dir/summary.{h5,csv}``.
    workers : local worker processes (default: one per core); not with ``scheduler``.
    scheduler : address of a running Dask scheduler (``tcp://host:port``), or
        a path ending in ``.json``: its ``--scheduler-file``. The workers must
        see ``out_dir`` at the same path.
    progress : tqdm bar over runs on stderr (off by itself when stderr is not a TTY).
    argv : command line recorded in every result's provenance.
    max_in_flight : futures submitted at once (default: 4 per worker thread, at least 16).

    Raises
    ------
    OutputError
        Before anything runs, if ``out_dir`` is not writable or holds a result
        of another config under a run's name.
    """
    if workers is not None and (scheduler is not None or workers < 1):
        raise ValueError(f"workers must be >= 1 and is for the local cluster only (got {workers=}, {scheduler=})")
    if max_in_flight is not None and max_in_flight < 1:
        raise ValueError(f"max_in_flight must be >= 1, got {max_in_flight}")
    wall0 = time.perf_counter()
    runs_dir = Path(out_dir).absolute() / RUNS_DIR
    check_output(runs_dir / "probe.h5", force=True)
    outcomes = _resume(sweep.runs, runs_dir, sweep.spec.tail_s)
    n_skipped = len(outcomes)
    tasks = [_task(run_, sweep, runs_dir, argv) for run_ in sweep.runs if run_.index not in outcomes]
    with _dask_client(workers, scheduler, progress) if tasks else nullcontext() as client:
        try:
            if client is not None:
                _collect(client, tasks, outcomes, max_in_flight, _progress(sweep, len(outcomes), progress))
        finally:  # also when interrupted: the table then shows the runs still pending
            table = rows(sweep, outcomes, runs_dir)
            table_h5, table_csv = write_table(sweep, table, Path(out_dir))
    n_failed = sum(o["status"] == "failed" for o in outcomes.values())
    n_ran = len(outcomes) - n_skipped - n_failed
    return SweepResult(table, table_h5, table_csv, n_ran, n_skipped, n_failed, time.perf_counter() - wall0)


def _task(run_: SweepRun, sweep: Sweep, runs_dir: Path, argv: Sequence[str]) -> RunTask:
    return RunTask(run_.index, run_.name, sweep.base.text, str(sweep.base.path), run_.overrides,
                   str(runs_dir), tuple(argv), sweep.spec.tail_s)


def _resume(runs: Iterable[SweepRun], runs_dir: Path, tail_s: float | None) -> dict[int, Outcome]:
    """Outcomes of runs already complete and summarised; refuses results of another config.

    A summary that belongs to the file as it is now vouches for it (it was
    written after the file's check), so only a file without one is checked
    whole. A complete result whose stored summary is stale (another
    ``tail_s``) is summarised again by its task, not run again.
    """
    done, conflicts = {}, []
    for run_ in runs:
        final = runs_dir / run_.file_name
        record = _stored_summary(final)
        try:
            stored = read_provenance(final, check=record is None).get("config_resolved_json")
        except ResultError:
            continue  # missing, .part or damaged: (re)run it
        if not _same_config(stored, run_.resolved_json):
            conflicts.append(f"{final}: holds a result of another config than run {run_.index} of this sweep "
                             "(delete it or use another --out)")
            continue
        kept = _with_tail(record, tail_s)
        if kept is not None:
            done[run_.index] = {"index": run_.index, "status": "complete", "error": "", **kept}
    if conflicts:
        raise OutputError("\n".join(conflicts))
    return done


def _same_config(stored: str | None, expected: str) -> bool:
    """Whether a stored resolved config agrees with the expected one on every key both have.

    Keys only one side has (a config field added or removed by another cosim
    version, with its default) do not count; any differing value does.
    """
    if stored is None:
        return False
    ours, theirs = flatten(json.loads(stored)), flatten(json.loads(expected))
    return all(ours[key] == theirs[key] for key in ours.keys() & theirs.keys())


def _is_complete(final: Path) -> bool:
    try:
        check_result(final)
    except ResultError:
        return False
    return True


def _sidecar(final: Path) -> Path:
    return final.with_name(final.name.removesuffix(".h5") + ".summary.json")


def _write_sidecar(final: Path, tail_s: float | None) -> dict[str, Any]:
    """Summarise ``final`` (and its last ``tail_s``) into its sidecar, atomically; return the record."""
    stat = final.stat()
    attrs = read_attrs(final)
    radio = open_radio(final)  # read once for both summaries
    metrics = summarize(final, radio)
    if tail_s is not None:
        metrics.update(tail_metrics(radio, float(attrs["duration_s"]), tail_s))
    record = {
        "result_size": stat.st_size,
        "result_mtime_ns": stat.st_mtime_ns,
        "tail_s": tail_s,
        "wall_time_s": float(attrs["wall_time_s"]),
        "metrics": metrics,
    }
    part = _sidecar(final).with_suffix(".json.part")
    part.write_text(json.dumps(record), encoding="utf-8")
    os.replace(part, _sidecar(final))
    return _kept(record)


def _read_sidecar(final: Path, tail_s: float | None) -> dict[str, Any] | None:
    """The stored summary, if it belongs to the file as it is now and has the same tail."""
    return _with_tail(_stored_summary(final), tail_s)


def _with_tail(record: dict[str, Any] | None, tail_s: float | None) -> dict[str, Any] | None:
    """What an outcome keeps of ``record``, if there is one and it was made with ``tail_s``."""
    return None if record is None or record.get("tail_s") != tail_s else _kept(record)


def _stored_summary(final: Path) -> dict[str, Any] | None:
    """The sidecar's record, if it belongs to the file as it is now (same size and mtime)."""
    try:
        record = json.loads(_sidecar(final).read_text(encoding="utf-8"))
        stat = final.stat()
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict):
        return None
    if (record.get("result_size"), record.get("result_mtime_ns")) != (stat.st_size, stat.st_mtime_ns):
        return None
    return record


def _kept(record: dict[str, Any]) -> dict[str, Any]:
    """What an outcome keeps of a sidecar record."""
    return {k: record[k] for k in ("wall_time_s", "metrics")}


def _submit_all(client: Client, tasks: Sequence[RunTask], max_in_flight: int | None) -> Iterator[Outcome]:
    """Yield each run's outcome as its task completes, with at most ``max_in_flight`` tasks out.

    The runs of a task that failed as a whole (``KilledWorker``) go again in a
    task each, so that only the run that kills its worker is recorded as failed.
    """
    from distributed import as_completed

    threads = sum(client.nthreads().values())
    limit = max_in_flight or max(MIN_IN_FLIGHT, 4 * threads)
    feed = TaskFeed(tasks, max(threads, 1))  # a cluster that grows later: TARGET_TASK_S still bounds the tail
    pending: dict[Any, tuple[RunTask, ...]] = {}
    futures = as_completed()

    def refill() -> None:
        while feed and len(pending) < limit:
            chunk = feed.take()
            key = f"cosim-run-{chunk[0].name}-{len(chunk)}-{secrets.token_hex(4)}"
            future = client.submit(execute_chunk, chunk, key=key, pure=False)
            pending[future.key] = chunk
            futures.add(future)

    refill()
    while pending:
        interrupt.check()  # a SIGINT / SIGTERM the command line recorded: stop between tasks
        if not futures.has_ready():
            time.sleep(POLL_S)
            continue
        for future in futures.next_batch(block=False):
            chunk = pending.pop(future.key)
            if future.status == "finished":
                outcomes, elapsed_s = future.result()
                feed.done(chunk, elapsed_s)
                yield from outcomes
            elif not feed.retry_alone(chunk):
                yield _failure(chunk[0], future)
            future.release()
        refill()


def _failure(task: RunTask, future: Future[Any]) -> Outcome:
    """The failure record of a run whose task could not finish (e.g. KilledWorker)."""
    error = future.exception() if future.status == "error" else RuntimeError(f"task {future.status}")
    return {"index": task.index, "status": "failed", "error": _error_text(error)}


@contextmanager
def _dask_client(workers: int | None, scheduler: str | None, verbose: bool) -> Iterator[Client]:
    """A client of the given scheduler, or of a new LocalCluster of single-threaded processes."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        kwargs = {"scheduler_file": scheduler} if scheduler.endswith(".json") else {"address": scheduler}
        try:
            client = Client(timeout=CONNECT_TIMEOUT_S, **kwargs)
        except (OSError, TimeoutError) as exc:
            raise SchedulerError(f"cannot reach the Dask scheduler {scheduler}: {_error_text(exc)}") from None
        with client:
            yield client
        return
    import dask

    dashboard = importlib.util.find_spec("bokeh") is not None  # distributed serves it only with bokeh
    with dask.config.set(LOCAL_CLUSTER_CONFIG), \
            LocalCluster(n_workers=workers or _cores(), threads_per_worker=1, processes=True,
                         dashboard_address="127.0.0.1:0",  # a free port: the default 8787 warns when taken
                         silence_logs=logging.WARNING if verbose else logging.ERROR) as cluster, \
            Client(cluster) as client:
        if verbose:
            print(f"Dask dashboard: {client.dashboard_link}" if dashboard else
                  "Dask dashboard: off (it needs bokeh: pip install -e '.[sweep]')", file=sys.stderr, flush=True)
        yield client


def _collect(client: Client, tasks: Sequence[RunTask], outcomes: dict[int, Outcome], max_in_flight: int | None,
             bar: tqdm) -> None:
    """Run ``tasks``, adding each outcome to ``outcomes`` as it arrives, with a progress bar."""
    failed = 0
    try:
        for outcome in _submit_all(client, tasks, max_in_flight):
            outcomes[outcome["index"]] = outcome
            failed += outcome["status"] == "failed"
            if failed:
                bar.set_postfix(failed=failed, refresh=False)
            bar.update(1)
    finally:
        bar.close()


def _progress(sweep: Sweep, done: int, enabled: bool) -> tqdm:
    """A bar over runs on stderr, switched off when stderr is not a terminal."""
    return tqdm(total=len(sweep.runs), initial=done, unit="run", desc=sweep.name,
                disable=None if enabled else True, file=sys.stderr)


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:1000]
