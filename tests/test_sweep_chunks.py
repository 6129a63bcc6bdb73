"""How a sweep cuts its runs into Dask tasks (:mod:`cosim.sweep.chunks`): sizes, tail and retries."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from cosim.sweep.chunks import RECENT, SPLIT, TARGET_TASK_S, ChunkSizer, TaskFeed


def drain(feed: TaskFeed[int], per_run_s: float) -> list[tuple[int, ...]]:
    """Every task the feed hands out, each reported done at ``per_run_s`` per run."""
    tasks = []
    while feed:
        task = feed.take()
        feed.done(task, per_run_s * len(task))
        tasks.append(task)
    return tasks


def test_one_run_per_task_until_a_task_has_come_back() -> None:
    sizer = ChunkSizer(threads=2)
    assert sizer.size(1000) == 1
    sizer.observe(1, 0.2)
    assert sizer.size(1000) == int(TARGET_TASK_S / 0.2)


def test_short_runs_fill_the_target_time_and_long_runs_go_alone() -> None:
    short, long = ChunkSizer(threads=2), ChunkSizer(threads=2)
    short.observe(4, 0.8)
    long.observe(1, 30.0)
    assert short.size(10_000) == 10 and long.size(10_000) == 1


def test_the_median_of_recent_tasks_ignores_a_worker_start() -> None:
    """A first task that also loaded the kernels (5 s for one run) does not shrink the later tasks."""
    sizer = ChunkSizer(threads=2)
    sizer.observe(1, 5.0)
    for _ in range(2):
        sizer.observe(1, 0.25)
    assert sizer.size(10_000) == 8
    for _ in range(RECENT):
        sizer.observe(2, 1.0)
    assert sizer.size(10_000) == 4  # the oldest times have left the estimate


def test_the_tail_shrinks_to_one_run_per_task() -> None:
    """No task takes more than 1 / (SPLIT x threads) of what is left; every run is handed out once, in order."""
    tasks = drain(TaskFeed(range(1000), threads=2), per_run_s=0.01)
    assert [run for task in tasks for run in task] == list(range(1000))
    sizes = [len(task) for task in tasks]
    left = 1000 - sizes[0]
    assert sizes[0] == 1 and sizes[1] == -(-left // (SPLIT * 2)) < int(TARGET_TASK_S / 0.01)
    for size in sizes[1:]:
        assert size == -(-left // (SPLIT * 2))
        left -= size
    assert sizes[1:] == sorted(sizes[1:], reverse=True) and sizes[-SPLIT:] == [1] * SPLIT


def test_a_task_that_failed_whole_comes_back_one_run_at_a_time() -> None:
    feed = TaskFeed(range(100), threads=1)
    first = feed.take()
    feed.done(first, 0.1)
    chunk = feed.take()
    assert len(chunk) > 1
    assert feed.retry_alone(chunk)
    assert [feed.take() for _ in chunk] == [(run,) for run in chunk]
    assert not feed.retry_alone((chunk[0],))  # a run that fails alone is recorded as failed
    assert feed.take()[0] == chunk[-1] + 1


@pytest.mark.parametrize(("call", "message"), [
    (lambda: ChunkSizer(threads=0), "threads=0"),
    (lambda: ChunkSizer(threads=1).size(0), "remaining=0"),
    (lambda: ChunkSizer(threads=1).observe(0, 1.0), "n_runs=0"),
    (lambda: ChunkSizer(threads=1).observe(1, -1.0), "elapsed_s=-1.0"),
    (lambda: TaskFeed([], threads=1).take(), "empty"),
])
def test_bad_values_are_refused(call: Callable[[], object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()
