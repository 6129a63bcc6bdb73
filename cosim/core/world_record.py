"""What a :class:`~cosim.core.world.World` records: the sampled drone variables, frames and events.

Kept apart from the world's build and scenario so that the recording path
(what is sampled, how it reaches the :class:`~cosim.io.recorder.Recorder`, the
check that nothing NaN is written) is one small module.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.core.state import STATUS_MEANINGS, Status
from cosim.io.recorder import Recorder, Variable
from cosim.radio.base import FrameBlock

if TYPE_CHECKING:
    from cosim.core.world import World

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
    """The recorded state at ``t``: one new array per variable of ``world.variables()``."""
    sizes = {"agent": len(world.ids), "axis": 3}
    values = {v.name: np.empty(tuple(sizes[d] for d in v.dims), dtype=v.dtype) for v in world.variables()}
    fill(world, world.recorded_parts(), t, values)
    check_finite(world.ids, t, values)
    return values


def fill(world: World, parts: Sequence[Any], t: float, row: Mapping[str, np.ndarray]) -> None:
    """Write the state at ``t`` into ``row``'s arrays in place, one per recorded variable.

    ``parts`` are ``world.recorded_parts()`` (their ``record()`` dicts are new arrays, copied in).
    """
    s = world.state
    np.copyto(row["position"], s.position)
    np.copyto(row["velocity"], s.velocity)
    np.copyto(row["setpoint"], world.command)
    world.firmware.theta(t, out=row["phase"])
    world.firmware.psi(t, out=row["hidden_phase"])
    np.copyto(row["status"], s.status)
    for part in parts:
        for name, values in part.record().items():
            np.copyto(row[name], values)


def check_finite(ids: list[str], t: float, values: Mapping[str, np.ndarray]) -> None:
    """Stop the run, instead of recording garbage, if any sampled value is NaN or infinite."""
    for name, array in values.items():
        if array.dtype.kind == "f" and not np.isfinite(array).all():
            agent = int(np.flatnonzero(~np.isfinite(array).reshape(len(ids), -1).all(axis=1))[0])
            raise NumericalError(f"t = {t:.6g} s: {name} of agent {ids[agent]} is not finite "
                                 f"({array[agent].tolist()})")


def attach_recorder(world: World, recorder: Recorder) -> None:
    """Record samples at ``record.sample_rate_hz``, every frame and every scenario event.

    Samples are written in place into the recorder's next row (:meth:`Recorder.next_row`) and
    checked with one finiteness test per row; frames arrive in blocks (``subscribe_block``).
    """
    parts = world.recorded_parts()

    def record_sample(t: float) -> None:
        row = recorder.next_row(t)
        fill(world, parts, t, row)
        if not recorder.row_is_finite():
            check_finite(world.ids, t, row)  # raises, naming the variable and the agent
        recorder.commit_row()

    def on_block(block: FrameBlock) -> None:
        recorder.frames(block.t_start, block.t_end, block.sender, block.payload_bytes,
                        (block.row_ptr, block.receivers, block.codes))

    world.medium.subscribe_block(on_block)
    world.call_every(1.0 / world.cfg.record.sample_rate_hz, record_sample)
    world.add_event_sink(recorder.event)
