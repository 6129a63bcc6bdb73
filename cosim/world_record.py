"""What a :class:`~cosim.world.World` records: the sampled drone variables, frames and events.

Kept apart from the world's build and scenario so that the recording path
(what is sampled, how it reaches the :class:`~cosim.recorder.Recorder`, the
check that nothing NaN is written) is one small module.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from cosim.radio.medium import Frame
from cosim.recorder import Recorder, Variable
from cosim.state import STATUS_MEANINGS, Status

if TYPE_CHECKING:
    from cosim.world import World

DRONE_VARIABLES = (
    Variable("position", ("agent", "axis"), "f8", "m", "true position, world frame"),
    Variable("velocity", ("agent", "axis"), "f8", "m s-1", "true velocity, world frame"),
    Variable("setpoint", ("agent", "axis"), "f8", "m s-1", "velocity command from the firmware"),
    Variable("phase", ("agent",), "f8", "rad", "primary phase theta"),
    Variable("hidden_phase", ("agent",), "f8", "rad", "phase that times transmissions"),
    Variable(
        "status", ("agent",), "i1", None, "agent status",
        {"flag_values": [int(s) for s in Status], "flag_meanings": STATUS_MEANINGS},
    ),
)


class NumericalError(ArithmeticError):
    """The simulated state became NaN or infinite: the run stops rather than write garbage."""


def sample(world: World, t: float) -> dict[str, np.ndarray]:
    """The recorded state at ``t``: one array (copy) per variable of ``world.variables()``."""
    s = world.state
    values = {
        "position": s.position.copy(), "velocity": s.velocity.copy(), "setpoint": world.command.copy(),
        "phase": world.firmware.theta(t), "hidden_phase": world.firmware.psi(t), "status": s.status.copy(),
    }
    for part in world.recorded_parts():
        values.update(part.record())
    check_finite(world.ids, t, values)
    return values


def check_finite(ids: list[str], t: float, values: dict[str, np.ndarray]) -> None:
    """Stop the run, instead of recording garbage, if any sampled value is NaN or infinite."""
    for name, array in values.items():
        if array.dtype.kind == "f" and not np.isfinite(array).all():
            agent = int(np.flatnonzero(~np.isfinite(array).reshape(len(ids), -1).all(axis=1))[0])
            raise NumericalError(f"t = {t:.6g} s: {name} of agent {ids[agent]} is not finite "
                                 f"({array[agent].tolist()})")


def attach_recorder(world: World, recorder: Recorder) -> None:
    """Record samples at ``record.sample_rate_hz``, every frame and every scenario event."""
    def on_frame(frame: Frame, outcomes: np.ndarray) -> None:
        recorder.frame(frame.t_start, frame.t_end, frame.sender, len(frame.payload), outcomes)

    world.medium.subscribe(on_frame)
    world.add_sampler(world.cfg.record.sample_rate_hz, recorder.sample)
    world.add_event_sink(recorder.event)
