"""Timing rules of cosim.kernel: periodic actions at exact multiples, FIFO ties, zero-length runs."""

from __future__ import annotations

import pytest
import simpy

from cosim.kernel import call_every, run_until


def test_call_every_runs_at_exact_multiples_of_the_period() -> None:
    """Times come from the step count: t_k == k * T bit for bit, however many steps."""
    env = simpy.Environment()
    times: list[float] = []
    call_every(env, 0.01, times.append)
    run_until(env, 10.0)
    assert len(times) == 1000
    assert times == [k * 0.01 for k in range(1000)]


def test_call_every_keeps_scheduling_order_between_periodic_actions() -> None:
    """Two periodic actions due at the same instants run in the order they were set up, at every instant."""
    env = simpy.Environment()
    log: list[tuple[float, str]] = []
    call_every(env, 0.25, lambda t: log.append((t, "a")))
    call_every(env, 0.5, lambda t: log.append((t, "b")))
    run_until(env, 2.0)
    shared = [name for t, name in log if t in (0.0, 0.5, 1.0, 1.5)]
    assert shared == ["a", "b"] * 4
    assert [t for t, name in log if name == "a"] == [k * 0.25 for k in range(8)]


def test_zero_length_run_still_runs_time_zero() -> None:
    """run_until(now) runs what is due now (the initial sample), nothing later."""
    env = simpy.Environment()
    times: list[float] = []
    call_every(env, 1.0, times.append)
    run_until(env, 0.0)
    assert times == [0.0]


def test_call_every_rejects_a_non_positive_period() -> None:
    with pytest.raises(ValueError, match="-1"):
        call_every(simpy.Environment(), -1.0, lambda t: None)
