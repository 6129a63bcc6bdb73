"""What the runner needs from a model: the seam between ``cosim run`` and the simulated worlds.

The drone co-simulation (:class:`cosim.core.world.World`) implements it, and so
does every reference model, so that all of them write the same HDF5 schema.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from cosim.io.recorder import Recorder, Variable


class RunModel(Protocol):
    """A simulation that can be recorded and run."""

    ids: list[str]

    def variables(self) -> list[Variable]:
        """Root variables sampled on the time axis, each shaped (time, agent[, axis])."""

    def attrs(self) -> dict[str, Any]:
        """Root attributes describing the model (parameters, per-agent constants)."""

    def expected_frames(self) -> float:
        """Radio frames the run will roughly send (0 without a radio), to size the outcome matrix."""

    def attach_recorder(self, recorder: Recorder) -> None:
        """Wire sampling, frames and events into ``recorder``."""

    def run(self, until_s: float) -> None:
        """Advance to ``until_s``."""

    def call_every(self, period_s: float, action: Callable[[float], None]) -> None:
        """Call ``action(t)`` every ``period_s`` of simulated time from t = 0 (e.g. a benchmark's probe)."""

    @property
    def n_frames(self) -> int:
        """Frames sent so far."""

    @property
    def now(self) -> float:
        """Current simulated time, s."""
