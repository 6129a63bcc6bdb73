"""Block listeners: every medium hands each ended frame to them exactly once, after the frame listeners."""

from __future__ import annotations

import numpy as np
import pytest
import simpy

from cosim.config.models import RadioConfig
from cosim.core.state import Status, SwarmState
from cosim.radio.base import FrameBlock
from cosim.radio.factory import make_medium
from cosim.radio.medium import Frame
from cosim.radio.reference import PerReceiverMedium


def _swarm(n: int) -> SwarmState:
    state = SwarmState.empty(n)
    state.position[:] = np.arange(3 * n, dtype=float).reshape(n, 3)
    for i in range(n):
        state.set_status(i, Status.FLYING)
    return state


@pytest.mark.parametrize("kind", ["physical", "physical interpreted", "fidelity", "ideal", "reference"])
def test_block_listeners_see_every_frame_once_after_the_frame_listeners(kind: str) -> None:
    env, state = simpy.Environment(), _swarm(4)
    radio = RadioConfig(medium="ideal" if kind == "ideal" else "physical", loss_probability=0.3,
                        n_channels=2 if kind == "fidelity" else 1)
    rng = np.random.default_rng(1)
    if kind == "reference":
        medium = PerReceiverMedium(env, radio, state, rng)
    else:
        medium = make_medium(env, radio, state, rng, compiled=False if kind == "physical interpreted" else None)
    calls: list[tuple[str, int]] = []
    per_frame: list[tuple[Frame, np.ndarray]] = []
    rows: list[tuple[int, int, float, float, float, int, np.ndarray]] = []

    def on_frame(frame: Frame, out: np.ndarray) -> None:
        calls.append(("frame", frame.index))
        per_frame.append((frame, out.copy()))

    def on_block(block: FrameBlock) -> None:
        for k in range(len(block)):
            calls.append(("block", int(block.index[k])))
            rows.append((int(block.index[k]), int(block.sender[k]), float(block.t_request[k]),
                         float(block.t_start[k]), float(block.t_end[k]), int(block.payload_bytes[k]),
                         block.dense()[k]))

    medium.subscribe_block(on_block)
    medium.subscribe(on_frame)
    for t, sender, size in ((0.0, 0, 18), (1e-4, 1, 30), (5e-3, 2, 0), (5e-3, 3, 60)):
        env.timeout(t).callbacks.append(lambda _e, s=sender, b=size: medium.transmit(s, bytes(b)))
    env.run()
    assert [c for c in calls if c[0] == "block"] == [("block", f.index) for f, _ in per_frame]
    assert calls == [c for i in range(len(per_frame)) for c in (("frame", calls[2 * i][1]), ("block", calls[2 * i][1]))]
    for (frame, out), row in zip(per_frame, rows, strict=True):
        assert row[:6] == (frame.index, frame.sender, frame.t_request, frame.t_start, frame.t_end, len(frame.payload))
        np.testing.assert_array_equal(row[6], out)
    assert len(rows) == 4
