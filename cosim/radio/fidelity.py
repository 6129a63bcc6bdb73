"""The physical medium with its fidelity options: SINR capture, shadowing, bursty loss, channels.

:class:`FidelityMedium` is :class:`~cosim.radio.compiled.CompiledMedium` (the same
kernels, events, tie rule and precedence) with links that decide who hears a frame
and a longer end:

* **Channels** (``n_channels > 1``): a receiver on another channel gets
  OTHER_CHANNEL and is neither reached nor disturbed by the frame.
* **Shadowing** (``shadowing_sigma_db > 0``): audibility and power of each link
  include its shadowing (:func:`cosim.radio.links.shadowing_db`), evaluated at
  the frame's transmit time. Static shadowing keeps a per-sender row cache;
  varying shadowing recomputes the row at every frame.
* **Capture** (``capture_threshold_db`` set): a frame marked COLLIDED at a
  receiver is DELIVERED instead when its power there is at least
  ``10^(threshold / 10)`` times the sum, in mW, of the powers of the frames it
  overlapped on air that are audible there (interferers below sensitivity are
  taken as below the noise floor). Capture never changes another outcome, so
  it can only raise delivery; the random loss follows it.
* **Gilbert-Elliott** (``[radio.gilbert_elliott]``): at the frame's end, the
  chain of each link from the sender to a receiver that hears it is advanced
  to ``t_end`` (:class:`cosim.radio.links.GilbertElliottLinks`); a frame still
  DELIVERED after the random loss is BURST_LOST if its link loses it.

Streams: the loss generator handed in (``radio.loss``) draws the random loss
as before; channels, shadowing and the chains use its named children
(:func:`cosim.radio.links.substream`) ``channels``, ``shadowing`` and
``gilbert_elliott``. Draws depend only on audibility, never on culling.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import simpy
from numpy.typing import NDArray
from simpy.events import Event

from cosim.config.models import RadioConfig
from cosim.core.jit import kernel
from cosim.core.state import FloatArray, SwarmState
from cosim.radio import kernels
from cosim.radio.base import Frame
from cosim.radio.compiled import NO_DRAWS, CompiledMedium
from cosim.radio.culling import Neighbours
from cosim.radio.links import (
    GilbertElliottLinks,
    ShadowingCache,
    assign_channels,
    link_audible,
    link_power_mw,
    max_audible_range_m,
    squared_lengths,
    substream,
)
from cosim.radio.outcomes import Outcome

_DELIVERED, _COLLIDED = np.int8(Outcome.DELIVERED), np.int8(Outcome.COLLIDED)
_BURST, _OTHER = np.int8(Outcome.BURST_LOST), np.int8(Outcome.OTHER_CHANNEL)


def needs_fidelity(radio: RadioConfig) -> bool:
    """Whether any fidelity option is on (else the plain physical medium is used)."""
    return bool(radio.fidelity_options)


@dataclass(slots=True, frozen=True)
class LinkRow:
    """What a sender's frame does at each link.

    Attributes
    ----------
    heard : receivers that hear the frame (same channel, at or above sensitivity), ascending.
    power_mw : shape (n_agents,), received power where heard, else 0, mW; None without capture.
    """

    heard: NDArray[np.intp]
    power_mw: FloatArray | None


class FidelityMedium(CompiledMedium):
    """:class:`CompiledMedium` with capture, shadowing, Gilbert-Elliott loss and channels (module docstring)."""

    loss_in_kernel = False  # the random loss comes after capture

    def __init__(self, env: simpy.Environment, radio: RadioConfig, state: SwarmState, rng: np.random.Generator,
                 compiled: bool | None = None) -> None:
        super().__init__(env, radio, state, rng, compiled)
        n = self._n
        self._transmit_heard = kernel(kernels.transmit_heard, self.compiled)
        self._on_air_with = kernel(kernels.on_air_with, self.compiled)
        self._apply_loss = kernel(kernels.apply_loss, self.compiled)
        self.channel = assign_channels(radio, n, substream(rng, "channels"))
        self._elsewhere = [self.channel != c for c in range(radio.n_channels)]  # OTHER_CHANNEL masks
        self._shadowing = ShadowingCache(int(substream(rng, "shadowing").integers(2**63)), n, radio)
        ge = radio.gilbert_elliott
        self._ge = None if ge is None else GilbertElliottLinks(ge, n, substream(rng, "gilbert_elliott"))
        thr = radio.capture_threshold_db
        self._capture = None if thr is None else 10.0 ** (thr / 10.0)
        self._cache_rows = radio.shadowing_coherence_s is None or radio.shadowing_sigma_db == 0
        self._rows: dict[int, LinkRow] = {}
        self._everyone = np.arange(n, dtype=np.int32)
        self._peer_cache: dict[int, NDArray[np.intp]] = {}
        self._links: list[LinkRow | None] = [None] * len(self._frames)
        self._others: list[list[LinkRow]] = [[] for _ in self._frames]  # per slot: the frames it overlapped
        self._n_captured = self._n_rows = 0

    def _make_culling(self, radio: RadioConfig, range_m: float) -> Neighbours | None:
        """Cull at the range of the largest shadowing gain (nothing beyond it is ever heard)."""
        return super()._make_culling(radio, max_audible_range_m(radio))

    @property
    def n_captured(self) -> int:
        """Receptions that survived an overlap by capture."""
        return self._n_captured

    @property
    def n_row_updates(self) -> int:
        """Link rows computed (cache misses after a position change or a new sender)."""
        return self._n_rows

    def attrs(self) -> dict[str, Any]:
        """Which code ran the medium and each agent's radio channel, for the result's root attributes."""
        return {**super().attrs(), "radio_channel": self.channel.astype(np.int64)}

    def _on_air(self, frame: Frame, t: float, deaf: float) -> int:
        """Put ``frame`` on air with its links' audible row; note its overlaps for capture."""
        if kernels.n_free(self._I) == 0:
            self.grow_slots()
        link = self._link(frame.sender)
        slot = self._transmit_heard(link.heard, self._F, self._I, self._R, self._C, frame.sender, t, deaf)
        self._links[slot] = link
        others = self._others[slot] = []
        if self._capture is not None:
            with_ = np.empty(len(self._frames), dtype=np.int64)
            for f in with_[:self._on_air_with(self._F, self._I, slot, with_)]:  # transmit order
                others.append(cast(LinkRow, self._links[f]))
                self._others[f].append(link)
        return slot

    def grow_slots(self) -> None:
        """Twice the slots."""
        super().grow_slots()
        self._links.extend([None] * (len(self._frames) - len(self._links)))
        self._others.extend([] for _ in range(len(self._frames) - len(self._others)))

    def _link(self, sender: int) -> LinkRow:
        """The links of ``sender`` at this instant (cached per position version unless shadowing varies)."""
        if self._refresh():
            self._rows.clear()
        row = self._rows.get(sender)
        if row is not None:
            return row
        ch = self.channel
        if self._cull is None:
            same = self._peers(sender)
        else:
            cand = self._cull.candidates(sender)
            same = cand[(ch[cand] == ch[sender]) & (cand != sender)]
        d2 = squared_lengths(self._state.position, sender, same)
        shadow = self._shadowing.at(sender, same, self._env.now)
        audible = link_audible(d2, shadow, self._radio)
        heard = same[audible]
        power = None
        if self._capture is not None:
            power = np.zeros(self._n)
            power[heard] = link_power_mw(d2[audible], shadow[audible], self._radio)
        row = LinkRow(heard, power)
        if self._cache_rows:
            self._rows[sender] = row
        self._n_rows += 1
        return row

    def _peers(self, sender: int) -> NDArray[np.intp]:
        """Every other agent on ``sender``'s channel, ascending (cached: channels never change)."""
        got = self._peer_cache.get(sender)
        if got is None:
            got = self._peer_cache[sender] = np.flatnonzero((self.channel == self.channel[sender])
                                                            & (self._everyone != sender))
        return got

    def _end(self, event: Event) -> None:
        """End event: the kernel's outcomes, then other channels, capture, loss and the link chains."""
        slot = cast(int, event.value)
        frame, link, others = cast(Frame, self._frames[slot]), cast(LinkRow, self._links[slot]), self._others[slot]
        out = np.empty(self._n, dtype=np.int8)
        self._end_cells(slot, NO_DRAWS, out)
        out[self._elsewhere[self.channel[frame.sender]]] = _OTHER
        if self._capture is not None and others:
            self._resolve_capture(out, link, others)
        if self._loss > 0.0:
            self._apply_loss(self._everyone, out, self._draws.next(), self._loss)
        if self._ge is not None and link.heard.size:
            lost = link.heard[self._ge.advance(frame.sender, link.heard, frame.t_end)]
            out[lost[out[lost] == _DELIVERED]] = _BURST
        self._n_ended += 1
        self._report(frame, out)

    def _resolve_capture(self, out: NDArray[np.int8], link: LinkRow, others: list[LinkRow]) -> None:
        """COLLIDED -> DELIVERED where the frame beats the sum of its audible interferers by the threshold."""
        assert self._capture is not None and link.power_mw is not None
        interference = np.zeros(self._n)
        for other in others:  # transmit order: the reference sums in the same order
            interference += cast(FloatArray, other.power_mw)
        survive = (out == _COLLIDED) & (link.power_mw >= self._capture * interference)
        out[survive] = _DELIVERED
        self._n_captured += int(np.count_nonzero(survive))
