"""Scenario events: the event model, the swarm timeline they must follow, and the end-of-run rule.

The end-of-run rule: every event of a config must happen within the run, i.e. before the
instant ``duration_s`` at which the run stops (a zero-length run runs its instant 0). A
run shortened on purpose (``--duration``, ``--set duration_s=...``, a sweep axis) keeps
the events the file places between its new end and the end the file writes: they never
happen, and :func:`events_after_end` names them for the result.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

from pydantic import Field, ValidationError, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from cosim.config.base import AgentId, Cfg, Lax, NonNegFloat, PositiveFloat, Vec3
from cosim.config.variants import EventKind, FailMode

WRITTEN_DURATION = "written_duration_s"
"""Validation-context key: the ``duration_s`` a file writes, given by the loader when overrides shorten the run."""


class EventConfig(Cfg):
    """A timed scenario event."""

    at_s: NonNegFloat
    kind: Lax[EventKind]
    drone: AgentId
    mode: Lax[FailMode] = FailMode.LAND
    position_m: Vec3 | None = None
    phase_rad: Annotated[float, Field(ge=0, lt=6.283185307179586)] | None = None
    frequency_hz: PositiveFloat | None = None

    @model_validator(mode="after")
    def _check(self) -> EventConfig:
        if self.kind == EventKind.SET_FREQUENCY and self.frequency_hz is None:
            raise ValueError("a set_frequency event needs frequency_hz")
        if self.kind != EventKind.SET_FREQUENCY and self.frequency_hz is not None:
            raise ValueError(f"frequency_hz is only used by set_frequency events (kind is {self.kind.value!r})")
        if self.kind != EventKind.JOIN and (self.position_m is not None or self.phase_rad is not None):
            raise ValueError(f"position_m and phase_rad are only used by join events (kind is {self.kind.value!r})")
        return self

    def happens_by(self, end_s: float) -> bool:
        """Whether a run that stops at ``end_s`` runs this event (events at the end instant do not run)."""
        return self.at_s < end_s or self.at_s == end_s == 0.0

    def describe(self, index: int) -> str:
        """``events.N (kind drone at T s)``, as messages and the result name it."""
        return f"events.{index} ({self.kind.value} {self.drone} at {self.at_s:g} s)"


def check_timeline(events: Sequence[EventConfig], initial_ids: Sequence[str]) -> None:
    """ValueError unless, in time order, every event finds its drone where it must be (joiners new)."""
    present = dict.fromkeys(initial_ids, True)
    for event in sorted(events, key=lambda e: e.at_s):
        known = event.drone in present
        if event.kind == EventKind.JOIN:
            if known and present[event.drone]:
                raise ValueError(f"event join at {event.at_s} s: drone {event.drone!r} is already in the swarm")
            present[event.drone] = True
        elif not known:
            raise ValueError(f"event {event.kind.value} at {event.at_s} s: unknown drone {event.drone!r}")
        elif not present[event.drone]:
            raise ValueError(f"event {event.kind.value} at {event.at_s} s: "
                             f"drone {event.drone!r} is not in the swarm then")
        elif event.kind in (EventKind.FAIL, EventKind.LEAVE):
            present[event.drone] = False


def check_inside(events: Sequence[EventConfig], duration_s: float, written_s: float | None) -> None:
    """The end-of-run rule: ValidationError at ``events.N.at_s`` for each event that never happens.

    ``written_s`` is the duration the file writes when the run is shortened on purpose
    (None otherwise): events up to that end are allowed and never happen.
    """
    end_s = duration_s if written_s is None else max(duration_s, written_s)
    message = _late(end_s, end_s > duration_s)
    late = [InitErrorDetails(type=PydanticCustomError("after_end", "{message}", {"message": message}),
                             loc=("events", i, "at_s"), input=event.at_s)
            for i, event in enumerate(events) if not event.happens_by(end_s)]
    if late:
        raise ValidationError.from_exception_data("SimConfig", late)


def _late(end_s: float, shortened: bool) -> str:
    written = ", as the file writes it" if shortened else ""
    return f"not before the end of the run (duration_s = {end_s:g} s{written}): the event would never happen"


def events_after_end(events: Sequence[EventConfig], duration_s: float) -> list[str]:
    """The events a shortened run keeps but never runs, each as :meth:`EventConfig.describe` names it."""
    return [event.describe(i) for i, event in enumerate(events) if not event.happens_by(duration_s)]
