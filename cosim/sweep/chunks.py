"""How many runs one Dask task carries: few tasks for short runs, one run per task for long ones, a balanced tail.

Every Dask task costs the client, the scheduler and the worker's comms a
few tens of milliseconds of CPU, as much as a fifth of a one-second n5 run.
A task therefore carries as many runs as fit in :data:`TARGET_TASK_S` at the
per-run time of the recent tasks (their median: a worker's first task also
loads the kernels; one run per task until a task has come back), but never
more than a ``1 / (SPLIT x threads)`` share of the runs not submitted yet, so
the last tasks hold one run each and the workers finish together.
:class:`TaskFeed` hands the runs out so; the runs of a task that failed as a
whole (its worker killed too often) come back one per task, so that only the
run at fault is recorded as failed.
"""

from __future__ import annotations

import statistics
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

TARGET_TASK_S = 2.0
"""Worker wall seconds one task aims at: the per-task cost is then ~1 %, and a progress bar still moves."""
SPLIT = 4
"""A task takes at most 1 / (SPLIT x worker threads) of the runs still to submit."""
RECENT = 32
"""Finished tasks whose per-run time the estimate keeps."""
Run = TypeVar("Run")


@dataclass
class ChunkSizer:
    """Chooses each task's run count from the runs left and the time measured per run.

    ``threads`` is the total number of worker threads of the cluster.
    """

    threads: int
    per_run_s: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT))

    def __post_init__(self) -> None:
        if self.threads < 1:
            raise ValueError(f"a cluster needs at least one worker thread (got threads={self.threads})")

    def observe(self, n_runs: int, elapsed_s: float) -> None:
        """Count a finished task of ``n_runs`` runs that took ``elapsed_s`` wall seconds in its worker."""
        if n_runs < 1 or elapsed_s < 0:
            raise ValueError(f"a task has at least one run and a non-negative time (got {n_runs=}, {elapsed_s=})")
        self.per_run_s.append(elapsed_s / n_runs)

    def size(self, remaining: int) -> int:
        """Runs for the next task when ``remaining`` runs are not submitted yet (>= 1)."""
        if remaining < 1:
            raise ValueError(f"no run left to put in a task (got remaining={remaining})")
        if not self.per_run_s:
            return 1
        per_run_s = statistics.median(self.per_run_s)
        by_time = remaining if per_run_s == 0 else int(TARGET_TASK_S / per_run_s)
        by_tail = -(-remaining // (SPLIT * self.threads))
        return max(1, min(by_time, by_tail))


class TaskFeed(Generic[Run]):
    """The runs not submitted yet, handed out in tasks that a :class:`ChunkSizer` sizes."""

    def __init__(self, runs: Iterable[Run], threads: int) -> None:
        self.sizer = ChunkSizer(threads)
        self._queue = deque(runs)
        self._alone = deque[Run]()

    def __bool__(self) -> bool:
        return bool(self._queue or self._alone)

    def take(self) -> tuple[Run, ...]:
        """The next task's runs: a run to try alone first, else the next ``sizer.size`` runs in order."""
        if self._alone:
            return (self._alone.popleft(),)
        if not self._queue:
            raise ValueError("no run left to hand out (the feed is empty)")
        return tuple(self._queue.popleft() for _ in range(self.sizer.size(len(self._queue))))

    def done(self, task: tuple[Run, ...], elapsed_s: float) -> None:
        """A task that finished in ``elapsed_s`` worker seconds: its time per run sizes the next tasks."""
        self.sizer.observe(len(task), elapsed_s)

    def retry_alone(self, task: tuple[Run, ...]) -> bool:
        """Hand each run of a task that failed as a whole out again alone; False for a task of one run."""
        if len(task) == 1:
            return False
        self._alone.extend(task)
        return True
