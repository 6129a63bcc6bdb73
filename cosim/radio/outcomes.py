"""Per-receiver outcome codes of a frame, stored as int8 with CF flag attributes; dense and sparse forms."""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from cosim.core.jit import jit


class Outcome(IntEnum):
    """What happened to one frame at one agent.

    When several causes apply, the first in this precedence wins:
    SENDER, OTHER_CHANNEL, RECEIVER_DOWN, BELOW_SENSITIVITY, RECEIVER_BUSY,
    COLLIDED, LOST, BURST_LOST, DELIVERED. (A frame too weak to reach a radio is
    never seen by it, whatever that radio does; a receiver that was not
    listening cannot also have collided.) LOST is the independent random loss
    (``radio.loss_probability``), BURST_LOST the Gilbert-Elliott loss of the
    link's current state; OTHER_CHANNEL marks a receiver tuned to another radio
    channel. The last two never occur unless those options are on; they come
    last so that the codes of the default medium keep their values.
    """

    DELIVERED = 0
    COLLIDED = 1
    BELOW_SENSITIVITY = 2
    LOST = 3
    RECEIVER_BUSY = 4
    RECEIVER_DOWN = 5
    SENDER = 6
    BURST_LOST = 7
    OTHER_CHANNEL = 8


HEARD = (Outcome.DELIVERED, Outcome.COLLIDED, Outcome.LOST, Outcome.BURST_LOST)
"""Outcomes of a frame that reached a listening receiver above sensitivity: the link exists."""

N_OUTCOMES = len(Outcome)
FLAG_MEANINGS = " ".join(o.name.lower() for o in Outcome)
_BELOW = np.int8(Outcome.BELOW_SENSITIVITY)
Cells = tuple[NDArray[np.int64], NDArray[np.int32], NDArray[np.int8]]
"""Frames' outcomes as CSR ``(row_ptr, receivers, codes)``: :class:`~cosim.radio.base.FrameBlock`'s."""


def dense_outcomes(row_ptr: NDArray[np.int64], receivers: NDArray[np.int32], codes: NDArray[np.integer],
                   n_agents: int) -> NDArray[np.int8]:
    """CSR outcomes (:class:`~cosim.radio.base.FrameBlock`) as the matrix, shape (len(row_ptr) - 1, n_agents), int8."""
    out = np.full((len(row_ptr) - 1, n_agents), _BELOW, dtype=np.int8)
    _scatter(row_ptr, receivers, codes, out)
    return out


@jit
def _scatter(row_ptr: NDArray[np.int64], receivers: NDArray[np.integer], codes: NDArray[np.integer],
             out: NDArray[np.int8]) -> None:
    """``out[f, receivers[j]] = codes[j]`` for each cell ``j`` of frame ``f``: one write per cell, compiled."""
    for f in range(out.shape[0]):
        row = out[f]
        for j in range(row_ptr[f], row_ptr[f + 1]):
            row[receivers[j]] = codes[j]


def sparse_outcomes(out: NDArray[np.integer]) -> Cells:
    """Outcome rows, shape (k, n_agents), as CSR ``(row_ptr, receivers, codes)``: the cells not BELOW_SENSITIVITY."""
    frame, receivers = np.nonzero(out != _BELOW)
    row_ptr = np.zeros(len(out) + 1, dtype=np.int64)
    np.cumsum(np.bincount(frame, minlength=len(out)), out=row_ptr[1:])
    return row_ptr, receivers.astype(np.int32), out[frame, receivers].astype(np.int8, copy=False)
