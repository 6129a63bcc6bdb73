"""Timing rules every model shares on its SimPy clock.

Periodic actions run at exact multiples of their period from t = 0 (times
come from the step count, so they never drift), and a zero-length run still
runs what happens at t = 0, so that its file holds the initial state.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import simpy
from simpy.events import Event, Timeout


def call_every(env: simpy.Environment, period_s: float, action: Callable[[float], None]) -> None:
    """Run ``action(t)`` at t = 0, T, 2T, ... (times from the step count, so no drift).

    Raises
    ------
    ValueError
        If ``period_s`` is not positive.
    """
    if not period_s > 0:
        raise ValueError(f"period_s must be > 0, got {period_s!r}")

    def tick(event: Event) -> None:  # the event's value is the step count k: t = k T
        k = cast(int, event.value) + 1
        action(env.now)
        Timeout(env, k * period_s - env.now, k).callbacks.append(tick)

    Timeout(env, 0.0, 0).callbacks.append(tick)


def run_until(env: simpy.Environment, until_s: float) -> None:
    """Advance ``env`` to ``until_s`` (events at exactly ``until_s`` are not run).

    A zero-length run still runs what is scheduled at the current instant, so
    that a file holds the initial state.
    """
    if until_s > env.now:
        env.run(until=until_s)
        return
    while env.peek() <= env.now:
        env.step()
