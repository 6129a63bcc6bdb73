"""Per-receiver outcome codes of a frame, stored as int8 with CF flag attributes."""

from __future__ import annotations

from enum import IntEnum


class Outcome(IntEnum):
    """What happened to one frame at one agent.

    When several causes apply, the first in this precedence wins:
    SENDER, OTHER_CHANNEL, RECEIVER_DOWN, RECEIVER_BUSY, BELOW_SENSITIVITY,
    COLLIDED, LOST, BURST_LOST, DELIVERED. (A receiver that was not listening
    cannot also have collided.) LOST is the independent random loss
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
