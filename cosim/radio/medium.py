"""The shared P2P channel as SimPy shells over array work: two kernel events per frame.

Model (no carrier sense, no ACK, every frame broadcast to every agent):

* ``transmit(sender, payload)`` is called at ``t_request = env.now``, the
  instant the sender decides to send. The TX ramp-up then takes
  ``radio.ramp_up_s``; the frame is on air during ``[t_start, t_end]`` with
  ``t_start = t_request + ramp_up_s`` and ``t_end = t_request + (ramp_up_s +
  airtime)`` (see :func:`cosim.radio.airtime.frame_times`). The sender is deaf
  during ``[t_request, t_end]``.
* Audibility of a frame at each agent is fixed at transmit time from the
  sender's and receivers' ``state.position``: squared distance (written out
  element-wise, :func:`cosim.radio.base.squared_distances`) at most the
  squared audible range. Rows are cached per sender while ``state.version``
  is unchanged: whoever moves the agents must bump it.
* Outcome of frame ``f`` at agent ``r``, first match wins (see
  :class:`~cosim.radio.outcomes.Outcome`): SENDER; RECEIVER_DOWN if ``r``'s
  radio is not up when ``f``'s end event runs; BELOW_SENSITIVITY if ``f`` is not
  audible at ``r``; RECEIVER_BUSY if a deaf interval of ``r`` overlaps ``f``'s
  on-air interval; COLLIDED if another frame audible at ``r`` overlaps ``f`` on air; LOST with
  probability ``radio.loss_probability``; else DELIVERED.
* Intervals overlap strictly: ``[a0, a1]`` and ``[b0, b1]`` overlap iff
  ``a0 < b1 and b0 < a1``; back-to-back frames do not collide.

Kernel events: the transmit call runs inside the caller's event (the start;
every interval is known then, so the overlap bookkeeping against the frames
still on air is done right there) and schedules exactly ONE end event at
``t_end``. The end event builds the ``(n_agents,)`` int8 outcome vector and
passes it to every listener, in subscription order. Hence no reception is
reported before its frame has ended, and receptions are reported in end-time
order.

**Tie rule.** Frames that end at the same instant are resolved and reported
in ``transmit()`` call order: every end event is scheduled with the same
priority, and SimPy processes equal-time, equal-priority events first in,
first out. The loss draws (one ``rng.random(n_agents)`` per frame, only when
``loss_probability > 0``; taken a block at a time, :class:`~cosim.radio.base.LossDraws`,
which gives the same numbers) are therefore made in ``(t_end, index)`` order.
Other events scheduled for exactly ``t_end`` (status changes, dynamics steps)
run before or after the end event in the order they were scheduled; the
RECEIVER_DOWN test sees the status as it is when the end event runs. (When
the World runs the swarm radio loop, :mod:`cosim.firmware.radio_loop`, the
swarm's frame ends and transmit timers run before the other events of their
instant, and frames reach the block listeners a block at a time.)

The outcome array is new for every frame and passed to all of that frame's
listeners: a listener may keep it, but must not modify it (copy it first). Block
listeners get the same outcomes sparse: the cells that are not BELOW_SENSITIVITY
(:class:`~cosim.radio.base.FrameBlock`), which is all the compiled kernels compute.

**Culling.** With ``radio.culling`` on (or "auto" for wide swarms of 1000 and
more) a sender's row is computed over the candidates of a k-d tree
(:mod:`cosim.radio.culling`), the same arithmetic on fewer receivers: the
outcomes are those of the unculled medium. The medium fidelity options
(capture, shadowing, bursty loss, channels) live in :mod:`cosim.radio.fidelity`.

**Code.** The rule is written once, in :mod:`cosim.radio.kernels` (two calls per
frame), run by :class:`~cosim.radio.compiled.CompiledMedium` and, with its options,
:class:`~cosim.radio.fidelity.FidelityMedium`; :func:`cosim.radio.factory.make_medium`
picks one. The per-receiver medium (:class:`~cosim.radio.reference.PerReceiverMedium`)
is the independent reference, tested equal outcome for outcome.
"""

from __future__ import annotations

from cosim.radio.base import Frame, FrameListener, IdealMedium, Medium, MediumBase, OutcomeArray, check_transmit

__all__ = ["Frame", "FrameListener", "IdealMedium", "Medium", "MediumBase", "OutcomeArray", "check_transmit"]
