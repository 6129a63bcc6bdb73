"""The physical medium: SimPy shells over two kernel calls per frame.

:class:`CompiledMedium` runs the model of :mod:`cosim.radio.medium` (events, tie
rule, loss draws, outcomes): each transmit computes the sender's audible row and
marks the overlaps with the frames on air in one call of
:func:`cosim.radio.kernels.transmit`; each end event builds the outcome vector and
frees the frame's slot in one call of :func:`cosim.radio.kernels.end`. Rows are not
cached: the dynamics move the agents at every step, so a cached row would rarely be
reused. ``compiled=False`` runs the same kernels as plain Python.
"""

from __future__ import annotations

from typing import cast

import numpy as np
import simpy
from numpy.typing import NDArray
from simpy.events import Event, Timeout

from cosim.config.models import RadioConfig
from cosim.core.jit import kernel, use_compiled
from cosim.core.state import SwarmState
from cosim.radio import kernels
from cosim.radio.base import Frame, FrameListener, PhysicalBase
from cosim.radio.channel import squared_audible_range_m2

_EVERYONE = np.empty(0, dtype=np.int64)  # "no candidate list": the kernel tests every agent
NO_DRAWS = np.empty(0)
NO_ROW = np.empty(0, dtype=np.int8)  # no frame listener: the kernel writes no outcome row
INITIAL_SLOTS = 16


class CompiledMedium(PhysicalBase):
    """Pure-ALOHA half-duplex broadcast channel with path loss and random loss (see :mod:`cosim.radio.medium`).

    Parameters
    ----------
    env : the SimPy environment of the run.
    radio : channel configuration.
    state : shared swarm state (positions, status, version) read at transmit and end.
    rng : generator for the random loss draws (used only if loss_probability > 0).
    compiled : run the kernels compiled (default: when numba is installed) or as plain Python.
    """

    loss_in_kernel = True
    """Whether :func:`kernels.end` applies the random loss (the fidelity medium applies it after capture)."""

    def __init__(self, env: simpy.Environment, radio: RadioConfig, state: SwarmState, rng: np.random.Generator,
                 compiled: bool | None = None) -> None:
        super().__init__(env, radio, state, rng)
        self.compiled = use_compiled(compiled)
        self._transmit = kernel(kernels.transmit, self.compiled)
        self._end_kernel = kernel(kernels.end_row, self.compiled)
        self._F, self._I, self._R, self._C = kernels.empty_slots(
            INITIAL_SLOTS, self._n, squared_audible_range_m2(radio), self._ramp,
            self._loss if self.loss_in_kernel else 0.0)
        self._receivers = np.empty(self._n, dtype=np.int32)  # one frame's listed cells (see kernels.end)
        self._codes = np.empty(self._n, dtype=np.int8)
        self._down = np.empty(self._n, dtype=np.int64)
        self._frames: list[Frame | None] = [None] * INITIAL_SLOTS
        self._owner: str | None = None

    @property
    def n_overlaps(self) -> int:
        """Pairs of frames whose on-air intervals overlapped (each pair counted once)."""
        return kernels.n_overlaps(self._I)

    @property
    def n_row_updates(self) -> int:
        """Audibility rows computed: one per frame (rows are not cached)."""
        return self._n_frames

    def _candidates(self, sender: int) -> NDArray[np.int64]:
        """k-d tree candidates of ``sender`` (the tree refreshed after a position change)."""
        assert self._cull is not None
        self._refresh()
        return self._cull.candidates(sender)

    def _refresh(self) -> bool:
        """Let the tree (if any) see the positions, if they changed since it last did; whether they had."""
        state = self._state
        if state.version == self._version:
            return False
        self._version = state.version
        if self._cull is not None:
            self._cull.refresh(state.position)
        return True

    # -- for the swarm radio loop (cosim.firmware.radio_loop), which runs the per-frame work itself

    def rebuild_pending(self) -> bool:
        """Whether the next transmit would rebuild the tree (False without culling).

        If the positions changed but every agent is still within its margin, the tree takes
        note now, as :meth:`transmit` would (the same no-op refresh, on the same positions).
        """
        state = self._state
        if self._cull is None or state.version == self._version:
            return False
        if self._cull.stale(state.position):
            return True
        self._version = state.version
        return False

    def candidate_table(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Every sender's candidates as CSR ``(indptr, indices)``, after the tree saw the positions.

        Call it where :meth:`transmit` would refresh the tree (before a transmit, after a position
        change), so that it is rebuilt on the same positions.
        """
        assert self._cull is not None, "no culling"
        self._refresh()
        return self._cull.table()

    @property
    def slot_arrays(self) -> kernels.Slots:
        """The kernels' slot arrays ``(F, I, R, C)`` (see :mod:`cosim.radio.kernels`); new ones after a grow."""
        return self._F, self._I, self._R, self._C

    def deaf_s(self, payload_bytes: int) -> float:
        """Ramp-up plus airtime of a frame of ``payload_bytes``, s."""
        return float(self._deaf[payload_bytes])

    def loss_rows(self) -> NDArray[np.float64]:
        """The next loss uniforms, one row per frame end (see :meth:`LossDraws.rest`)."""
        return self._draws.rest()

    def count_ended_elsewhere(self, n_frames: int, n_ended: int) -> None:
        """Frames sent and ended by the swarm loop so far (the counters it took over)."""
        self._n_frames, self._n_ended = n_frames, n_ended

    def hand_over(self, owner: str) -> None:
        """From now on ``owner`` sends and ends every frame: :meth:`transmit` and :meth:`subscribe` refuse."""
        self._owner = owner

    def subscribe(self, listener: FrameListener) -> None:
        """Add a frame listener (see :meth:`MediumBase.subscribe`); ValueError once a swarm loop ends the frames."""
        if self._owner is not None:
            raise ValueError(f"frames are ended by the {self._owner}, which has no frame listeners: subscribe "
                             "before the first run (that keeps the per-event path) or use subscribe_block")
        super().subscribe(listener)

    def transmit(self, sender: int, payload: bytes) -> Frame:
        """Start sending ``payload`` from ``sender`` now; schedules the frame's end event.

        Parameters
        ----------
        sender : agent index; its radio must be up.
        payload : P2P data, at most 60 bytes.

        Returns
        -------
        Frame
            Its times; the outcomes follow at ``t_end`` through the listeners.
        """
        if self._owner is not None:
            raise ValueError(f"frames are sent by the {self._owner}: transmit() would bypass it")
        frame = self._new_frame(sender, payload)
        deaf = self._deaf[len(frame.payload)]
        slot = self._on_air(frame, float(frame.t_request), deaf)  # env.now is the int 0 until time first advances
        if slot < 0:  # no free slot: more frames on air at once than ever before
            self.grow_slots()
            slot = self._on_air(frame, float(frame.t_request), deaf)
        self._frames[slot] = frame
        Timeout(self._env, deaf, slot).callbacks.append(self._end_cb)
        return frame

    def _on_air(self, frame: Frame, t: float, deaf: float) -> int:
        """Put ``frame`` on air in one kernel call; its slot, or -1 if none is free."""
        cand = _EVERYONE if self._cull is None else self._candidates(frame.sender)
        return self._transmit(self._state.position, cand, self._F, self._I, self._R, self._C, frame.sender, t, deaf)

    def grow_slots(self) -> None:
        """Twice the slots."""
        self._F, self._I, self._R, self._C = kernels.grown(self._F, self._I, self._R, self._C)
        self._frames.extend([None] * len(self._frames))

    def _end(self, event: Event) -> None:
        """End event of one frame: its outcomes in one kernel call, then the listeners."""
        slot = cast(int, event.value)
        u = self._draws.next() if self._loss > 0.0 else NO_DRAWS
        row = np.empty(self._n, dtype=np.int8) if self._listeners else NO_ROW  # new for every frame
        m = self._end_cells(slot, u, row)
        self._n_ended += 1
        # the slot's frame stays until the slot is reused
        self._report_cells(cast(Frame, self._frames[slot]), self._receivers, self._codes, m, row)

    def _end_cells(self, slot: int, u: NDArray[np.float64], row: NDArray[np.int8]) -> int:
        """:func:`kernels.end_row` of ``slot`` into the cell buffers (and ``row``, if not empty); how many cells."""
        return self._end_kernel(self._state.status, u, self._F, self._I, self._R, self._C, slot, self._receivers,
                                self._codes, self._down, row)
