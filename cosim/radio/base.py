"""What every radio medium shares: the frame record, the listener interface, checks and the ideal medium.

The physical media (:mod:`cosim.radio.compiled`, :mod:`cosim.radio.fidelity`) and
the per-receiver reference build on :class:`MediumBase`; :class:`IdealMedium` is
complete here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, cast

import numpy as np
import simpy
from numpy.typing import NDArray
from simpy.events import Event, Timeout

from cosim.config.models import RadioConfig
from cosim.core.jit import code_name
from cosim.core.state import FloatArray, Status, SwarmState
from cosim.radio.airtime import P2P_MAX_DATA_BYTES, deaf_durations_s
from cosim.radio.channel import audible_range_m
from cosim.radio.culling import Neighbours, use_culling
from cosim.radio.outcomes import Outcome, dense_outcomes, sparse_outcomes

OutcomeArray = NDArray[np.int8]


@dataclass(slots=True)
class Frame:
    """One transmission. Treat as read-only (not frozen: that would cost 0.6 us per frame).

    Attributes
    ----------
    index : 0, 1, 2, ... in ``transmit()`` call order.
    sender : agent index of the sender.
    t_request : ``env.now`` of the transmit call (TX ramp-up starts), s.
    t_start : on-air start, ``t_request + ramp_up_s``, s.
    t_end : on-air end, ``t_request + (ramp_up_s + airtime)``, s.
    payload : the P2P data bytes (at most 60).
    """

    index: int
    sender: int
    t_request: float
    t_start: float
    t_end: float
    payload: bytes


FrameListener = Callable[[Frame, OutcomeArray], None]
"""Called once per frame at its end: ``(frame, outcomes)``, outcomes shape (n_agents,), int8 Outcome codes."""


@dataclass(slots=True)
class FrameBlock:
    """``k`` ended frames, in end order, as arrays: what block listeners receive.

    The arrays may be reused buffers: they are valid only during the
    listener call (copy what you keep). The outcomes are sparse, frame by frame
    (CSR): frame ``i`` lists the receivers ``receivers[row_ptr[i]:row_ptr[i + 1]]``
    with their codes, each receiver at most once, in no set order; every agent it
    does not list is BELOW_SENSITIVITY. A frame most agents hear lists them all, in
    agent order (its codes are its outcome row). :meth:`dense` gives the matrix.

    Attributes
    ----------
    index, sender, payload_bytes : shape (k,), int64 (see :class:`Frame`).
    t_request, t_start, t_end : shape (k,), s.
    row_ptr : shape (k + 1,), int64, from 0.
    receivers : shape (row_ptr[k],), int32 agent indices.
    codes : shape (row_ptr[k],), int8 Outcome codes.
    n_agents : agents in the swarm.
    """

    index: NDArray[np.int64]
    sender: NDArray[np.int64]
    t_request: FloatArray
    t_start: FloatArray
    t_end: FloatArray
    payload_bytes: NDArray[np.int64]
    row_ptr: NDArray[np.int64]
    receivers: NDArray[np.int32]
    codes: OutcomeArray
    n_agents: int

    def __len__(self) -> int:
        return len(self.index)

    def dense(self) -> OutcomeArray:
        """The outcome matrix, shape (k, n_agents), int8 Outcome codes (a new array)."""
        return dense_outcomes(self.row_ptr, self.receivers, self.codes, self.n_agents)


BlockListener = Callable[[FrameBlock], None]
"""Called with blocks of ended frames, in end order, every frame exactly once; a block may hold one frame."""


class Medium(Protocol):
    """What the rest of the simulator needs from a radio medium."""

    def subscribe(self, listener: FrameListener) -> None:
        """Add a listener; listeners are called in subscription order."""

    def subscribe_block(self, listener: BlockListener) -> None:
        """Add a block listener (after the frame listeners, in subscription order)."""

    def transmit(self, sender: int, payload: bytes) -> Frame:
        """Send ``payload`` from ``sender`` now."""

    @property
    def n_frames(self) -> int:
        """Frames transmitted so far."""


SENDER = np.int8(Outcome.SENDER)
FLYING = int(Status.FLYING)
# Status code -> RECEIVER_DOWN contribution: one take() per frame instead of compare + where.
DOWN_BY_STATUS = np.full(max(Status) + 1, Outcome.RECEIVER_DOWN, dtype=np.int8)
DOWN_BY_STATUS[Status.FLYING] = Outcome.DELIVERED


def check_transmit(state: SwarmState, sender: int, payload: bytes) -> tuple[int, bytes]:
    """Validate a transmit request eagerly; return it as ``(int sender, bytes payload)``.

    Raises
    ------
    ValueError
        If ``sender`` is not an agent index, its radio is not up, or the
        payload exceeds 60 bytes.
    """
    if type(payload) is not bytes:
        payload = bytes(payload)
    if len(payload) > P2P_MAX_DATA_BYTES:
        raise ValueError(f"payload of {len(payload)} bytes exceeds the P2P maximum of {P2P_MAX_DATA_BYTES}")
    n_agents = state.status.shape[0]
    if isinstance(sender, bool) or not isinstance(sender, (int, np.integer)) or not 0 <= sender < n_agents:
        raise ValueError(f"sender must be an agent index in [0, {n_agents}), got {sender!r}")
    if state.status[sender] != FLYING:
        raise ValueError(f"agent {sender} cannot transmit: its radio is not up (status {int(state.status[sender])})")
    return int(sender), payload


class LossDraws:
    """The random-loss uniforms, one ``(n_agents,)`` row per frame end, drawn a block at a time.

    ``rng.random((k, n))`` fills its rows with the doubles ``k`` calls of
    ``rng.random(n)`` would return, in the same order, so each frame sees the
    values the one-call-per-frame scheme gave it. The generator must be the
    medium's own: the block draws ahead of the frames that use it.
    """

    def __init__(self, rng: np.random.Generator, n_agents: int, block_values: int = 1 << 14) -> None:
        self._rng, self._n = rng, n_agents
        self._rows = max(1, block_values // n_agents)
        self._block: FloatArray = np.empty((0, n_agents))
        self._k = 0

    def next(self) -> FloatArray:
        """The uniforms of the next frame end, shape (n_agents,), in [0, 1)."""
        k = self._k
        if k == len(self._block):
            self._block, k = self._rng.random((self._rows, self._n)), 0
        self._k = k + 1
        row: FloatArray = self._block[k]
        return row

    def rest(self) -> FloatArray:
        """The rows :meth:`next` would return next, shape (k, n_agents), all at once (a new block if none is left).

        They count as taken: a caller that uses them in order sees what ``k`` calls of :meth:`next` would give.
        """
        if self._k == len(self._block):
            self._block, self._k = self._rng.random((self._rows, self._n)), 0
        rows: FloatArray = self._block[self._k:]
        self._k = len(self._block)
        return rows


class MediumBase:
    """What every medium shares: the kernel, the swarm state, the listeners and the frame count."""

    compiled = False
    """Whether the per-frame work ran compiled (recorded as ``medium_code``); the physical media set it."""

    def __init__(self, env: simpy.Environment, state: SwarmState) -> None:
        self._env = env
        self._state = state
        self._listeners: list[FrameListener] = []
        self._block_listeners: list[BlockListener] = []
        self._one = _one_frame_block(state.n_agents)
        self._n_frames = 0

    @property
    def n_frames(self) -> int:
        """Frames transmitted so far."""
        return self._n_frames

    def subscribe(self, listener: FrameListener) -> None:
        """Add a listener; listeners are called in subscription order at every frame end."""
        self._listeners.append(listener)

    @property
    def frame_listeners(self) -> tuple[FrameListener, ...]:
        """The frame listeners, in subscription order."""
        return tuple(self._listeners)

    def subscribe_block(self, listener: BlockListener) -> None:
        """Add a block listener; called after the frame listeners, in subscription order.

        Here every block holds one frame; a swarm-level fast path may hand over many at once.
        """
        self._block_listeners.append(listener)

    def transmit(self, sender: int, payload: bytes) -> Frame:
        """Start sending ``payload`` from ``sender`` now; the outcomes reach the listeners at the frame's end."""
        raise NotImplementedError

    def attrs(self) -> dict[str, Any]:
        """Which code ran the medium, for the result's root attributes."""
        return {"medium_code": code_name(self.compiled)}

    def report_block(self, block: FrameBlock) -> None:
        """Hand ``block`` (frames ended in end order, not reported before) to the block listeners.

        For a swarm-level fast path that ends frames itself (:mod:`cosim.firmware.radio_loop`);
        it runs only while the medium has no frame listener but the firmware's.
        """
        for block_listener in self._block_listeners:
            block_listener(block)

    def _report(self, frame: Frame, out: OutcomeArray) -> None:
        """Hand one frame's outcomes to every listener, in subscription order, then to the block listeners."""
        for listener in self._listeners:
            listener(frame, out)
        if self._block_listeners:
            _, receivers, codes = sparse_outcomes(out[None, :])
            self._report_block_of(frame, receivers, codes)

    def _report_cells(self, frame: Frame, receivers: NDArray[np.int32], codes: OutcomeArray, m: int,
                      row: OutcomeArray) -> None:
        """:meth:`_report` of a frame given by its first ``m`` cells (see :class:`FrameBlock`) and, if it has
        frame listeners, its outcome row too."""
        for listener in self._listeners:
            listener(frame, row)
        if self._block_listeners:
            self._report_block_of(frame, receivers[:m], codes[:m])

    def _report_block_of(self, frame: Frame, receivers: NDArray[np.int32], codes: OutcomeArray) -> None:
        one = self._one
        one.index[0], one.sender[0], one.payload_bytes[0] = frame.index, frame.sender, len(frame.payload)
        one.t_request[0], one.t_start[0], one.t_end[0] = frame.t_request, frame.t_start, frame.t_end
        one.row_ptr[1] = len(receivers)
        one.receivers, one.codes = receivers, codes
        for block_listener in self._block_listeners:
            block_listener(one)


def _one_frame_block(n_agents: int) -> FrameBlock:
    """A reusable one-frame block (its cells are set per frame)."""
    ints, floats = (np.zeros(1, dtype=np.int64) for _ in range(3)), (np.zeros(1) for _ in range(3))
    index, sender, payload_bytes = ints
    t_request, t_start, t_end = floats
    return FrameBlock(index, sender, t_request, t_start, t_end, payload_bytes, np.zeros(2, dtype=np.int64),
                      np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int8), n_agents)


class PhysicalBase(MediumBase):
    """What the physical media share: frame timing, the transmit check, loss draws and culling.

    Subclasses define ``_end(event)``, the end event's callback.
    """

    def __init__(self, env: simpy.Environment, radio: RadioConfig, state: SwarmState, rng: np.random.Generator):
        super().__init__(env, state)
        self._radio = radio
        self._n = state.n_agents
        self._ramp = radio.ramp_up_s
        self._deaf = deaf_durations_s(radio)
        self._loss = radio.loss_probability
        self._draws = LossDraws(rng, self._n)
        self._end_cb = self._end  # bound once, appended to every end event
        self._n_ended = 0
        self._version = state.version - 1  # positions not seen yet
        self._cull = self._make_culling(radio, audible_range_m(radio))

    def _end(self, event: Event) -> None:
        raise NotImplementedError

    def _make_culling(self, radio: RadioConfig, range_m: float) -> Neighbours | None:
        """The k-d tree of candidate receivers, if ``radio.culling`` asks for one here."""
        if not use_culling(radio.culling, self._state.position, range_m):
            return None
        return Neighbours(range_m, radio.culling_margin_m)

    @property
    def culled(self) -> bool:
        """Whether rows are computed over k-d tree candidates only."""
        return self._cull is not None

    @property
    def n_tree_builds(self) -> int:
        """k-d tree (re)builds so far (0 without culling)."""
        return 0 if self._cull is None else self._cull.n_builds

    @property
    def n_ended(self) -> int:
        """Frames whose end event has run (and whose listeners were called)."""
        return self._n_ended

    def _new_frame(self, sender: int, payload: bytes) -> Frame:
        """The next frame, from ``sender`` now; the request is checked first (ValueError if bad)."""
        state = self._state
        # Fast acceptance of the common case; anything unusual gets the full check (and its message).
        if (
            type(sender) is not int
            or type(payload) is not bytes
            or not 0 <= sender < self._n
            or len(payload) > P2P_MAX_DATA_BYTES
            or state.status[sender] != FLYING
        ):
            sender, payload = check_transmit(state, sender, payload)
        now = self._env.now
        frame = Frame(self._n_frames, sender, now, now + self._ramp, now + self._deaf[len(payload)], payload)
        self._n_frames += 1
        return frame


class IdealMedium(MediumBase):
    """Instant, lossless broadcast: every agent whose radio is up gets every frame.

    Same interface as :class:`~cosim.radio.compiled.CompiledMedium`;
    ``t_start = t_end = t_request`` and the end event is scheduled with delay
    0, so listeners run after the events already scheduled for the same
    instant. Outcomes are SENDER, RECEIVER_DOWN or DELIVERED. ``radio`` and
    ``rng`` are accepted for the common signature and not used.
    """

    def __init__(self, env: simpy.Environment, radio: RadioConfig, state: SwarmState, rng: np.random.Generator):
        super().__init__(env, state)
        self._end_cb = self._end
        self._n_ended = 0

    @property
    def n_ended(self) -> int:
        """Frames whose end event has run."""
        return self._n_ended

    def transmit(self, sender: int, payload: bytes) -> Frame:
        """Send ``payload`` from ``sender`` now (see :meth:`CompiledMedium.transmit`)."""
        sender, payload = check_transmit(self._state, sender, payload)
        now = self._env.now
        frame = Frame(self._n_frames, sender, now, now, now, payload)
        self._n_frames += 1
        Timeout(self._env, 0.0, frame).callbacks.append(self._end_cb)
        return frame

    def _end(self, event: Event) -> None:
        """Outcomes at delay 0: DELIVERED where up, RECEIVER_DOWN elsewhere, SENDER at the sender."""
        frame = cast(Frame, event.value)
        out = DOWN_BY_STATUS.take(self._state.status)
        out[frame.sender] = SENDER
        self._n_ended += 1
        self._report(frame, out)
