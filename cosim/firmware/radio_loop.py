"""The swarm radio loop: every drone's transmit timers and frame ends in one compiled call per world event.

On the per-event path each transmission costs a chain of Python calls and
SimPy events (timer -> fire -> encode -> transmit -> end event -> outcomes ->
decode -> receive -> re-arm). Between two events of the rest of the world
(a dynamics step, a sample, a scenario event) nothing else reads or writes
the swarm: positions and status change only there, and the firmware's phases
are referenced to their own times. So the loop keeps the swarm's radio events
in a heap of its own (:mod:`cosim.firmware.loop_kernels`) and, woken at the
heap's earliest time, handles in one compiled call every event before the
next world event, with the same kernels and the same random numbers as the
per-event path: the numbers are those of the per-event path, bit for bit
(``tests/test_radio_loop.py``).

Radio events at the instant of a world event run before it (the wake-up has
SimPy priority URGENT): the tie rule of docs/architecture.md.

**Scope.** The loop serves the compiled physical medium
(:class:`~cosim.radio.compiled.CompiledMedium`, culled or not) with the
compiled firmware: every schedule, desync rule and user rule. (Under the slotted rule a timer that re-slots
instead of sending may still refresh the k-d tree or grow the medium's slot
table, a frame earlier than the per-event path would; the outcomes are the
same.) Frames go to the medium's block listeners, a block per call. Anything
else takes the per-event path (:func:`why_not` says why): interpreted runs,
the fidelity and ideal media, and a frame listener other than the
firmware's (a frame listener expects to run at the frame's end, inside the
kernel's time).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import simpy
from simpy.events import URGENT, Event

from cosim.core.kernel import event_at
from cosim.core.state import SwarmState
from cosim.firmware import loop_kernels as lk
from cosim.firmware.loop_state import loop_state
from cosim.radio.base import FrameBlock
from cosim.radio.compiled import CompiledMedium

if TYPE_CHECKING:
    from cosim.firmware.app import SwarmFirmware

SWARM, PER_EVENT = "swarm (compiled)", "per event"
"""The values of the ``radio_loop`` attribute."""
DITHER_BLOCK = 64  # post-fire delay uniforms drawn per drone at a time
BLOCK_FRAMES = 4096  # frames per output block, at most
BLOCK_CELLS = 1 << 18  # listed outcome cells per output block (at least 2 n: a frame lists n at most)
MAX_AGENTS = 65536  # the pulse's 16-bit sender id


def why_not(medium: object, firmware: SwarmFirmware) -> str | None:
    """Why the swarm loop cannot run this medium and firmware (None: it can)."""
    if type(medium) is not CompiledMedium:
        return f"the medium is {type(medium).__name__}, not the compiled physical medium"
    if not firmware.compiled:
        return "the firmware runs interpreted"
    if medium.frame_listeners != (firmware.on_frame,):
        return "a frame listener other than the firmware's is subscribed"
    if firmware.state.n_agents > MAX_AGENTS:
        return f"{firmware.state.n_agents} agents do not fit the pulse's 16-bit sender id"
    if firmware.armed:
        return "transmit timers were armed before the loop"
    return None


class RadioLoop:
    """The swarm's transmit timers and frame ends, run in compiled calls between world events.

    Parameters
    ----------
    env : the kernel.
    medium : the compiled medium; its frames go to its block listeners.
    firmware : the compiled firmware, whose timers the loop now holds (:meth:`push_timer`).
    state : the swarm state (positions and status are read, never written).
    """

    def __init__(self, env: simpy.Environment, medium: CompiledMedium, firmware: SwarmFirmware,
                 state: SwarmState) -> None:
        n = state.n_agents
        self._env, self._medium, self._fw, self._swarm = env, medium, firmware, state
        medium.hand_over("swarm radio loop")
        cap = 4 * n + 64
        L = self._L = np.zeros(lk.N_L, dtype=np.int64)
        L[lk.L_CULLED], L[lk.L_COUNT_OWN] = medium.culled, firmware.cfg.swarming.count_own_pulse
        L[lk.L_PAYLOAD], L[lk.L_N_FRAMES], L[lk.L_N_ENDED] = firmware.payload_bytes, medium.n_frames, medium.n_ended
        self._deaf_s = medium.deaf_s(firmware.payload_bytes)
        slots = medium.slot_arrays[2].shape[0]
        k, cells = BLOCK_FRAMES, max(BLOCK_CELLS, 2 * n)
        scratch = np.zeros((4, n), dtype=np.int64)  # delivered receivers, drones to rearm, dither cursors, down
        scratch[2] = DITHER_BLOCK
        self._lp = lk.Loop(np.zeros(cap), np.zeros((4, cap), dtype=np.int64), L, np.zeros(n + 1, dtype=np.int64),
                           np.zeros((0, n)), np.zeros((n, DITHER_BLOCK)), scratch, np.zeros((slots, 3)),
                           np.zeros((slots, 2), dtype=np.int64), np.zeros((3, k), dtype=np.int64), np.zeros((3, k)),
                           np.zeros(k + 1, dtype=np.int64), np.zeros(cells, dtype=np.int32),
                           np.zeros(cells, dtype=np.int8))
        self._blocks: dict[int, FrameBlock] = {}
        self._wake_at, self._wake_token = math.inf, 0
        self.n_calls = 0
        self._run = firmware.loop_kernel
        self._state = loop_state(self._lp, firmware.kernel_drones, firmware.params, firmware.kernel_slots)

    def _replace(self, **arrays: np.ndarray) -> None:
        """Swap some of the loop's arrays (grown or refilled ones)."""
        self._lp = self._lp._replace(**arrays)
        fw = self._fw
        self._state = loop_state(self._lp, fw.kernel_drones, fw.params, fw.kernel_slots)

    def push_timer(self, agent: int, token: int, t: float) -> None:
        """Arm ``agent``'s transmit timer for ``t`` (from a world event: start, join, set_frequency)."""
        if self._L[lk.L_SIZE] == len(self._lp.ht):
            self._grow_heap()
        lk.push(self._lp.ht, self._lp.hi, self._L, t, lk.TIMER, agent, token)
        if t < self._wake_at:
            self._schedule_wake(t)

    def _schedule_wake(self, t: float) -> None:
        """Wake up at exactly ``t`` (a wake-up an ulp early would spin at a world event of time ``t``)."""
        self._wake_at = t
        self._wake_token += 1
        event_at(self._env, t, self._wake_token, URGENT).callbacks.append(self._on_wake)

    def _on_wake(self, event: Event) -> None:
        if event.value != self._wake_token:  # superseded by an earlier wake-up
            return
        self._wake_at = math.inf
        self._advance(self._env.peek(), float(self._env.now))
        if self._L[lk.L_SIZE] > 0:
            self._schedule_wake(float(self._lp.ht[0]))

    def _advance(self, limit: float, now: float) -> None:
        """Handle every radio event before ``limit`` (and those at ``now``); ended frames wait for :meth:`flush`."""
        L, medium, fw = self._L, self._medium, self._fw
        L[lk.L_STALE] = medium.rebuild_pending()  # if so, the kernel asks for the table at its next transmit
        sent = L[lk.L_N_FRAMES]
        est = fw.position_estimate()
        while True:
            self.n_calls += 1
            F, I, R, C = medium.slot_arrays
            status = self._run(limit, now, self._deaf_s, self._state, F, I, R, C, self._swarm.position,
                               self._swarm.status, est)
            if status == lk.DONE:
                break
            self._provide(status)
        medium.count_ended_elsewhere(int(L[lk.L_N_FRAMES]), int(L[lk.L_N_ENDED]))
        if fw.slotted is not None:
            fw.slotted.n_reslots += int(L[lk.L_RESLOTS])
            L[lk.L_RESLOTS] = 0
        fw.n_sent += int(L[lk.L_N_FRAMES] - sent)

    def _provide(self, status: int) -> None:
        """What :func:`loop_kernels.run` asked for before it can go on."""
        if status == lk.BLOCK_FULL:
            self.flush()
        elif status == lk.NEED_LOSS:
            self._replace(loss=self._medium.loss_rows())
            self._L[lk.L_LOSS_CURSOR] = 0
        elif status == lk.NEED_DITHER:
            a = int(self._L[lk.L_AGENT])
            self._lp.dither[a] = self._fw.dither_rngs[a].random(DITHER_BLOCK)
            self._lp.scratch[2, a] = 0
        elif status == lk.NEED_TREE:
            self._replace(csr=np.concatenate(self._medium.candidate_table()).astype(np.int64, copy=False))
            self._L[lk.L_STALE] = 0
        elif status == lk.NEED_SLOTS:
            self._medium.grow_slots()
            slots = self._medium.slot_arrays[2].shape[0]
            self._replace(slot_f=_grown(self._lp.slot_f, slots), slot_i=_grown(self._lp.slot_i, slots))
        elif status == lk.NEED_RESLOT_DRAWS:
            sl = self._fw.slotted
            assert sl is not None
            sl.refill()
            self._L[lk.L_REFILL] = 0
        elif status == lk.NEED_HEAP:
            self._grow_heap()
        else:  # pragma: no cover - a status the kernel does not return
            raise RuntimeError(f"unknown swarm loop status {status}")

    def _grow_heap(self) -> None:
        cap = 2 * len(self._lp.ht)
        hi = np.zeros((4, cap), dtype=np.int64)
        hi[:, :self._lp.hi.shape[1]] = self._lp.hi
        self._replace(ht=_grown(self._lp.ht, cap), hi=hi)

    def flush(self) -> None:
        """Hand the frames ended since the last flush to the medium's block listeners.

        Called when the block is full and at the end of every :meth:`cosim.core.world.World.run`: the only
        block listener is the recorder, which needs every frame by the end of a run, not at each wake-up.
        """
        k = int(self._L[lk.L_BLOCK_K])
        if k == 0:
            return
        lp = self._lp
        block = self._blocks.get(k)
        if block is None:  # views of the output arrays, k frames long, made once per k
            oi, of = lp.out_i, lp.out_f
            block = FrameBlock(oi[0, :k], oi[1, :k], of[0, :k], of[1, :k], of[2, :k], oi[2, :k], lp.out_ptr[:k + 1],
                               lp.out_r, lp.out_c, len(lp.scratch[0]))
            self._blocks[k] = block
        cells = int(lp.out_ptr[k])
        block.receivers, block.codes = lp.out_r[:cells], lp.out_c[:cells]
        self._medium.report_block(block)
        self._L[lk.L_BLOCK_K] = 0


def _grown(a: np.ndarray, length: int) -> np.ndarray:
    """``a`` with its first axis zero-padded to ``length``."""
    out = np.zeros((length, *a.shape[1:]), dtype=a.dtype)
    out[:len(a)] = a
    return out
