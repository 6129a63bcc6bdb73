"""The plain, obviously correct medium, for the tests (and the benchmarks) to hold the fast one against.

:class:`PerReceiverMedium` is the naive SimPy design: one start and one end event
per frame and receiver (``2 (n_agents - 1)`` events per frame) with per-receiver
Python bookkeeping, written from the definitions and sharing no code with the
kernels (:mod:`cosim.radio.kernels`). It has the interface and the outcomes of the
physical media, including their tie rule and order of draws, and every fidelity
option of :mod:`cosim.radio.fidelity`, through the same per-link model functions
(:mod:`cosim.radio.links`) but its own loops for everything else.

Frame times come from :func:`cosim.radio.airtime.frame_times`, so that they are the
fast medium's to the bit. Without fidelity options, audibility is the literal
``received_power_dbm >= effective_sensitivity_dbm``, where the fast medium compares
squared distances with the squared range: the two agree except for a receiver
within rounding error of the range boundary.
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import simpy
from numpy.typing import NDArray

from cosim.config.models import RadioConfig
from cosim.core.state import Status, SwarmState
from cosim.radio.airtime import esb_airtime_s, frame_times
from cosim.radio.base import Frame, MediumBase, check_transmit
from cosim.radio.channel import received_power_dbm
from cosim.radio.fidelity import needs_fidelity
from cosim.radio.links import assign_channels, link_budget, shadowing_db, squared_lengths, substream
from cosim.radio.outcomes import Outcome

_FLYING = int(Status.FLYING)


def overlaps(a0: float, a1: float, b0: float, b1: float) -> bool:
    """Whether ``[a0, a1]`` and ``[b0, b1]`` overlap; touching ends do not."""
    return a0 < b1 and b0 < a1


class _Reception:
    """One frame as seen by one receiver."""

    __slots__ = ("audible", "busy", "collided", "frame", "interferers", "other_channel", "power_mw")

    def __init__(self, frame: Frame, audible: bool, power_mw: float, other_channel: bool) -> None:
        self.frame = frame
        self.audible = audible
        self.power_mw = power_mw
        self.other_channel = other_channel
        self.collided = False
        self.busy = False
        self.interferers: list[_Reception] = []  # audible receptions on air with this one


class _Pending:
    """A frame whose receivers have not all ended yet."""

    __slots__ = ("frame", "heard", "outcomes", "remaining", "u")

    def __init__(self, frame: Frame, n: int, heard: list[int]) -> None:
        self.frame = frame
        self.heard = heard  # receivers that hear it, ascending (the Gilbert-Elliott links it uses)
        self.outcomes = np.full(n, Outcome.DELIVERED, dtype=np.int8)
        self.outcomes[frame.sender] = Outcome.SENDER
        self.remaining = n - 1
        self.u: NDArray[np.float64] | None = None


class PerReceiverMedium(MediumBase):
    """Naive per-receiver SimPy medium with the outcomes of the physical media, fidelity options included.

    Per receiver ``r`` and frame ``f``: a start event at ``f.t_start`` (checks
    ``r``'s own deaf intervals and marks collisions against the receptions
    ``r`` has on air) and an end event at ``f.t_end`` (decides the outcome at
    ``r``). Transmitting makes the sender mark its overlapping receptions busy.
    All of a frame's end events are scheduled together at transmit time, so
    they run back to back; the first draws the frame's loss vector and the
    last advances its Gilbert-Elliott links and calls the listeners.

    Parameters
    ----------
    env, radio, state, rng : as for :class:`~cosim.radio.compiled.CompiledMedium`.
    """

    def __init__(self, env: simpy.Environment, radio: RadioConfig, state: SwarmState, rng: np.random.Generator):
        super().__init__(env, state)
        self._radio, self._rng, self._n = radio, rng, state.n_agents
        self._fidelity = needs_fidelity(radio)
        n = self._n
        self.channel = assign_channels(radio, n, substream(rng, "channels")) if self._fidelity else np.zeros(n, int)
        self._seed = int(substream(rng, "shadowing").integers(2**63)) if self._fidelity else 0
        thr = radio.capture_threshold_db
        self._capture = None if thr is None else 10.0 ** (thr / 10.0)
        self._ge_rng = substream(rng, "gilbert_elliott") if radio.gilbert_elliott is not None else None
        self._ge_links: dict[tuple[int, int], tuple[bool, float]] = {}  # (sender, receiver): (bad, last time)
        self._on_air: list[list[_Reception]] = [[] for _ in range(n)]
        self._deaf: list[list[tuple[float, float]]] = [[] for _ in range(n)]

    def _links(self, sender: int, now: float) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """Who hears ``sender`` now, and at what power (mW; zeros without fidelity options)."""
        position, radio = self._state.position, self._radio
        if not self._fidelity:
            power = received_power_dbm(position[sender], position, radio)
            return power >= radio.effective_sensitivity_dbm, np.zeros(self._n)
        everyone = np.arange(self._n)
        d2 = squared_lengths(position, sender, everyone)
        audible, mw = link_budget(d2, shadowing_db(self._seed, sender, everyone, now, radio), radio)
        audible &= (self.channel == self.channel[sender]) & (everyone != sender)
        return audible, mw

    def transmit(self, sender: int, payload: bytes) -> Frame:
        """Send ``payload`` from ``sender`` now (see :meth:`CompiledMedium.transmit`)."""
        sender, payload = check_transmit(self._state, sender, payload)
        now = self._env.now
        ramp = self._radio.ramp_up_s
        deaf = ramp + esb_airtime_s(len(payload), self._radio.data_rate)
        t_start, t_end = frame_times(now, len(payload), self._radio)
        frame = Frame(self._n_frames, sender, now, t_start, t_end, payload)
        self._n_frames += 1
        # Half duplex: receptions the sender already has on air are spoilt by its deafness.
        for reception in self._on_air[sender]:
            if overlaps(now, t_end, reception.frame.t_start, reception.frame.t_end):
                reception.busy = True
        self._deaf[sender].append((now, t_end))
        hears, power = self._links(sender, now)
        ch = self.channel
        receptions = [(r, _Reception(frame, bool(hears[r]), float(power[r]), bool(ch[r] != ch[sender])))
                      for r in range(self._n) if r != sender]
        pending = _Pending(frame, self._n, [r for r, x in receptions if x.audible])
        # Delays ramp and deaf land exactly on frame_times() (same float sums).
        for r, reception in receptions:
            self._env.timeout(ramp).callbacks.append(partial(self._start, r, reception))
        for r, reception in receptions:
            self._env.timeout(deaf).callbacks.append(partial(self._end, r, reception, pending))
        if not receptions:  # a lone agent: one event just to report the frame
            self._env.timeout(deaf).callbacks.append(partial(self._finish, pending))
        return frame

    def _start(self, r: int, x: _Reception, _event: object = None) -> None:
        """Frame ``x`` starts arriving at receiver ``r``."""
        f = x.frame
        self._deaf[r] = [(a0, a1) for a0, a1 in self._deaf[r] if a1 > f.t_start]  # the rest cannot overlap
        for a0, a1 in self._deaf[r]:
            if overlaps(a0, a1, f.t_start, f.t_end):
                x.busy = True
        for y in self._on_air[r]:
            if overlaps(y.frame.t_start, y.frame.t_end, f.t_start, f.t_end):
                if x.audible:
                    y.collided = True
                    y.interferers.append(x)
                if y.audible:
                    x.collided = True
                    x.interferers.append(y)
        self._on_air[r].append(x)

    def _captured(self, x: _Reception) -> bool:
        """Whether ``x`` beats the sum of its audible interferers' powers by the capture threshold."""
        if self._capture is None:
            return False
        total = 0.0
        for y in sorted(x.interferers, key=lambda y: y.frame.index):  # transmit order, as the fast medium adds
            total += y.power_mw
        return x.power_mw >= self._capture * total

    def _end(self, r: int, x: _Reception, pending: _Pending, _event: object = None) -> None:
        """Frame ``x`` has ended at receiver ``r``: decide its outcome there."""
        self._on_air[r].remove(x)
        p = self._radio.loss_probability
        if pending.u is None and p > 0:  # first receiver of this frame to end: the frame's draw
            pending.u = self._rng.random(size=self._n)
        if x.other_channel:
            code = Outcome.OTHER_CHANNEL
        elif self._state.status[r] != _FLYING:  # SwarmState.radio_up for one agent (an int: IntEnum compares slowly)
            code = Outcome.RECEIVER_DOWN
        elif not x.audible:  # never reaches this radio, whatever it does
            code = Outcome.BELOW_SENSITIVITY
        elif x.busy:
            code = Outcome.RECEIVER_BUSY
        elif x.collided and not self._captured(x):
            code = Outcome.COLLIDED
        elif pending.u is not None and pending.u[r] < p:
            code = Outcome.LOST
        else:
            code = Outcome.DELIVERED
        pending.outcomes[r] = code
        pending.remaining -= 1
        if pending.remaining == 0:
            self._finish(pending)

    def _finish(self, pending: _Pending, _event: object = None) -> None:
        """All receivers done: the frame's Gilbert-Elliott links, then report the frame."""
        if pending.u is None and self._radio.loss_probability > 0:  # lone agent: keep the draw order
            pending.u = self._rng.random(size=self._n)
        if self._ge_rng is not None:
            self._bursts(pending)
        self._report(pending.frame, pending.outcomes)

    def _bursts(self, pending: _Pending) -> None:
        """Advance each link of the frame's chain to its end, in receiver order: DELIVERED -> BURST_LOST where lost."""
        ge, rng = self._radio.gilbert_elliott, self._ge_rng
        assert ge is not None and rng is not None
        a, b = 1.0 / ge.mean_good_s, 1.0 / ge.mean_bad_s
        pi_b = a / (a + b)
        u, v = rng.random(len(pending.heard)), rng.random(len(pending.heard))
        sender, t = pending.frame.sender, pending.frame.t_end
        for k, r in enumerate(pending.heard):
            bad0, t0 = self._ge_links.get((sender, r), (False, -math.inf))
            bad = bool(u[k] < pi_b + (float(bad0) - pi_b) * math.exp(-(a + b) * (t - t0)))
            self._ge_links[(sender, r)] = (bad, t)
            if v[k] < (ge.loss_bad if bad else ge.loss_good) and pending.outcomes[r] == Outcome.DELIVERED:
                pending.outcomes[r] = Outcome.BURST_LOST
