"""Compiled core of the swarm radio loop (:mod:`cosim.firmware.radio_loop`): a heap of radio events.

The loop runs the whole per-frame chain of the per-event path (transmit timer
-> :func:`~cosim.firmware.kernels.fire` -> pulse ->
:func:`cosim.radio.kernels.transmit`; frame end -> :func:`cosim.radio.kernels.end`
-> :func:`~cosim.firmware.kernels.receive` -> :func:`~cosim.firmware.kernels.arm`)
in one compiled call, calling the kernels the per-event path calls.

Events live in a binary heap keyed ``(time, seq)``: ``seq`` grows with every
push, so events at the same time pop in push order, as SimPy's FIFO pops
equal-time events of one priority. Heap arrays: ``ht`` (cap,) times, s;
``hi`` (4, cap) int64 rows seq, kind (:data:`TIMER` / :data:`END`), argument
(agent / medium slot), token (a timer is stale unless it equals the drone's
token). Counters and flags travel in one int64 array ``L`` (indices ``L_*``).

:func:`run` returns a status: :data:`DONE`, or what the Python shell has to
provide before it calls again (more medium slots, loss or dither uniforms, a
fresh candidate table, heap room, an emptied output block, re-slot draws). It
checks what an event needs before it pops it, so a call can stop and resume anywhere.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import NDArray

from cosim.core.jit import internal, jit, unliteral
from cosim.core.state import Status
from cosim.firmware.kernels import arm, fire, own_pulse, pulse_phase, receive
from cosim.firmware.payload import PHASE_LSB_RAD, phase_quantum
from cosim.firmware.slotted import Slots
from cosim.firmware.state import HIDDEN_DESYNC, Drones, Params
from cosim.radio import kernels as rk
from cosim.radio.outcomes import Outcome

if TYPE_CHECKING:
    from cosim.firmware.loop_state import LoopState

TIMER, END = 0, 1
SEQ, KIND, ARG, TOKEN = 0, 1, 2, 3  # rows of hi
# L: heap size, next seq, frames sent, frames ended, frames in the output block, loss-block cursor,
# candidates stale (1: refresh before the next transmit), culled (0/1), agent whose dither ran out,
# own pulse counts (0/1), payload bytes, then the slotted rule's counters
L_SIZE, L_SEQ, L_N_FRAMES, L_N_ENDED, L_BLOCK_K, L_LOSS_CURSOR = 0, 1, 2, 3, 4, 5
L_STALE, L_CULLED, L_AGENT, L_COUNT_OWN, L_PAYLOAD = 6, 7, 8, 9, 10
L_RESLOTS, L_REFILL = 11, 12  # slotted rule: re-slots since the shell last counted them; re-slot draws to refill
N_L = 13
# statuses of run()
DONE, NEED_SLOTS, NEED_LOSS, NEED_DITHER, NEED_TREE, NEED_HEAP, BLOCK_FULL, NEED_RESLOT_DRAWS = 0, 1, 2, 3, 4, 5, 6, 7
# per-slot pulse fields: columns of slot_f theta as decoded, x, y through f32; of slot_i frame index, pred
S_THETA, S_X, S_Y = 0, 1, 2
S_INDEX, S_PRED = 0, 1
_FLYING = int(Status.FLYING)
_DELIVERED = int(Outcome.DELIVERED)
_phase_quantum = internal(phase_quantum)  # the payload's own source, compiled


class Loop(NamedTuple):
    """The loop's own arrays (see the module docstring and :func:`run`)."""

    ht: NDArray[np.float64]
    hi: NDArray[np.int64]
    L: NDArray[np.int64]
    csr: NDArray[np.int64]
    loss: NDArray[np.float64]
    dither: NDArray[np.float64]
    scratch: NDArray[np.int64]
    slot_f: NDArray[np.float64]
    slot_i: NDArray[np.int64]
    out_i: NDArray[np.int64]
    out_f: NDArray[np.float64]
    out_ptr: NDArray[np.int64]
    out_r: NDArray[np.int32]
    out_c: NDArray[np.int8]


@jit
def quantised_theta(theta: float) -> float:
    """``decode_pulse(encode_pulse(..., theta, ...)).theta_rad`` (:func:`~cosim.firmware.payload.phase_quantum`)."""
    return _phase_quantum(theta) * PHASE_LSB_RAD


@jit
def as_float32(x: float) -> float:
    """``x`` through the payload's f32 field (round to nearest even), back as a double."""
    return float(np.float32(x))


@unliteral
@internal
def _before(ht: NDArray[np.float64], hi: NDArray[np.int64], a: int, b: int) -> bool:
    return ht[a] < ht[b] or (ht[a] == ht[b] and hi[SEQ, a] < hi[SEQ, b])


@unliteral
@internal
def _swap(ht: NDArray[np.float64], hi: NDArray[np.int64], a: int, b: int) -> None:
    ht[a], ht[b] = ht[b], ht[a]
    for r in range(4):
        hi[r, a], hi[r, b] = hi[r, b], hi[r, a]


@unliteral
@jit
def push(ht: NDArray[np.float64], hi: NDArray[np.int64], L: NDArray[np.int64], t: float, kind: int, arg: int,
         token: int) -> None:
    """Add an event at ``t`` (the caller makes sure there is room: ``L[L_SIZE] < cap``)."""
    k = L[L_SIZE]
    ht[k] = t
    hi[SEQ, k], hi[KIND, k], hi[ARG, k], hi[TOKEN, k] = L[L_SEQ], kind, arg, token
    L[L_SEQ] += 1
    L[L_SIZE] = k + 1
    while k > 0:
        parent = (k - 1) // 2
        if not _before(ht, hi, k, parent):
            break
        _swap(ht, hi, k, parent)
        k = parent


@internal
def _pop(ht: NDArray[np.float64], hi: NDArray[np.int64], L: NDArray[np.int64]) -> None:
    """Remove the earliest event."""
    size = L[L_SIZE] - 1
    L[L_SIZE] = size
    if size == 0:
        return
    _swap(ht, hi, 0, size)
    k = 0
    while True:
        child = 2 * k + 1
        if child >= size:
            break
        if child + 1 < size and _before(ht, hi, child + 1, child):
            child += 1
        if not _before(ht, hi, child, k):
            break
        _swap(ht, hi, k, child)
        k = child


@internal
def _arm(a: int, t: float, ht: NDArray[np.float64], hi: NDArray[np.int64], L: NDArray[np.int64], d: Drones,
         p: Params, s: Slots) -> None:
    """:func:`~cosim.firmware.kernels.arm` drone a at ``t``, its timer pushed onto the heap."""
    delay = arm(a, t, d, p, s)
    push(ht, hi, L, t + delay, TIMER, a, d.token[a])


@jit
def run(limit: float, t_wake: float, deaf_s: float, state: LoopState, F: NDArray[np.float64], I: NDArray[np.int64],
        R: NDArray[np.int8], C: NDArray[np.int32], pos: NDArray[np.float64], status: NDArray[np.int8],
        est: NDArray[np.float64]) -> int:
    """Handle the heap's events while their time is ``< limit`` or ``== t_wake``; return a status.

    ``limit``: the time of the next event of the rest of the world, s; nothing
    else touches the swarm before it. ``deaf_s``: ramp-up + airtime of a pulse, s.
    ``state``: the :class:`Loop`, :class:`~cosim.firmware.state.Drones`,
    :class:`~cosim.firmware.state.Params` and :class:`~cosim.firmware.slotted.Slots`
    in one :func:`~cosim.firmware.loop_state.loop_state`.
    ``F``, ``I``, ``R``, ``C``: the medium's slot arrays; ``est``: the drones' position estimates.
    ``csr``: every sender's candidate receivers, ``indptr`` (n + 1) then
    ``indices`` (read only if ``L[L_CULLED]``). ``dither`` (n, m): post-fire
    delay uniforms; ``scratch`` (4, n) rows: delivered receivers, drones to
    rearm, dither cursors, drones down. Frames that end go to the output block (``out_i``
    rows index, sender, payload bytes; ``out_f`` rows t_request, t_start, t_end;
    their outcomes as CSR, :class:`~cosim.radio.base.FrameBlock`'s ``out_ptr`` (k + 1),
    ``out_r`` receivers, ``out_c`` codes) at ``L[L_BLOCK_K]``. A re-slot spends pre-drawn
    uniforms, and the call returns for a refill before the next event, as the
    per-event path refills after each.
    """
    lp, d, p, s = state.loop, state.drones, state.params, state.slots
    # tuple fields bound once: reading one inside the loop costs a reference count per access
    ht, hi, L, dither, slot_f, slot_i = lp.ht, lp.hi, lp.L, lp.dither, lp.slot_f, lp.slot_i
    out_i, out_f, out_ptr, out_r, out_c = lp.out_i, lp.out_f, lp.out_ptr, lp.out_r, lp.out_c
    token, swarm_from, last_sender = d.token, d.swarm_from, d.last_sender
    n = status.shape[0]
    idx, rearm, dcur, down_all = lp.scratch[0], lp.scratch[1], lp.scratch[2], lp.scratch[3]
    n_down = 0  # the status changes only between calls
    for r in range(n):
        if status[r] != _FLYING:
            down_all[n_down] = r
            n_down += 1
    down = down_all[:n_down]
    indptr, indices = lp.csr[:n + 1], lp.csr[n + 1:]
    cap = R.shape[0]
    empty = np.empty(0, dtype=np.int64)
    no_draws = np.empty(0)
    p_loss = F[cap, rk.P_LOSS]
    while L[L_SIZE] > 0:
        if L[L_REFILL] != 0:
            return NEED_RESLOT_DRAWS
        t = ht[0]
        if not (t < limit or t == t_wake):
            return DONE
        a = hi[ARG, 0]
        if L[L_SIZE] + n + 2 > ht.shape[0]:  # an event pushes at most n + 2
            return NEED_HEAP
        if hi[KIND, 0] == TIMER:
            if hi[TOKEN, 0] != token[a] or status[a] != _FLYING:  # stale, or the drone is down
                _pop(ht, hi, L)
                continue
            if I[rk.N_FREE, cap] == 0:
                return NEED_SLOTS
            if L[L_STALE] != 0:
                return NEED_TREE
            u = 0.0
            if p.schedule == HIDDEN_DESYNC:
                if dcur[a] == dither.shape[1]:
                    L[L_AGENT] = a
                    return NEED_DITHER
                u = dither[a, dcur[a]]
                dcur[a] += 1
            _pop(ht, hi, L)
            if not fire(a, t, u, d, p, s):  # it re-slotted instead of sending
                L[L_RESLOTS] += 1
                L[L_REFILL] = 1
                _arm(a, t, ht, hi, L, d, p, s)
                continue
            # the pulse, as the receivers decode it (encode_pulse, decode_pulse)
            cand = empty if L[L_CULLED] == 0 else indices[indptr[a]:indptr[a + 1]]
            g = rk.transmit(pos, cand, F, I, R, C, a, t, deaf_s)
            slot_f[g, S_THETA] = quantised_theta(pulse_phase(a, t, d))
            slot_f[g, S_X], slot_f[g, S_Y] = as_float32(est[a, 0]), as_float32(est[a, 1])
            slot_i[g, S_INDEX], slot_i[g, S_PRED] = L[L_N_FRAMES], last_sender[a]
            L[L_N_FRAMES] += 1
            push(ht, hi, L, t + deaf_s, END, g, 0)
            if L[L_COUNT_OWN] != 0 and swarm_from[a] <= t:
                own_pulse(a, est, d, p)
            _arm(a, t, ht, hi, L, d, p, s)
            continue
        # a frame ends (CompiledMedium._end, SwarmFirmware.on_frame)
        if p_loss > 0.0 and L[L_LOSS_CURSOR] == lp.loss.shape[0]:
            return NEED_LOSS
        k = L[L_BLOCK_K]
        c0 = out_ptr[k]
        if k == out_i.shape[1] or c0 + n > out_r.shape[0]:  # room for a frame's cells: n at most
            return BLOCK_FULL
        _pop(ht, hi, L)
        g = a
        sender = I[rk.SENDER_ROW, g]
        t_sent = F[g, rk.T_REQUEST]
        out_i[0, k], out_i[1, k], out_i[2, k] = slot_i[g, S_INDEX], sender, L[L_PAYLOAD]
        out_f[0, k], out_f[1, k], out_f[2, k] = t_sent, F[g, rk.T_START], F[g, rk.T_END]
        draws = no_draws
        if p_loss > 0.0:
            draws = lp.loss[L[L_LOSS_CURSOR]]
            L[L_LOSS_CURSOR] += 1
        cells, codes = out_r[c0:], out_c[c0:]
        n_cells = rk.end(status, down, draws, F, I, R, C, g, cells, codes)
        out_ptr[k + 1] = c0 + n_cells
        L[L_N_ENDED] += 1
        L[L_BLOCK_K] = k + 1
        m = 0
        for j in range(n_cells):  # ascending: the delivered are among the listed audible cells, in candidate order
            if codes[j] == _DELIVERED:
                idx[m] = cells[j]
                m += 1
        if m == 0:
            continue
        n_rearm, reslots = receive(idx[:m], t, t_sent, slot_f[g, S_THETA], slot_f[g, S_X], slot_f[g, S_Y], sender,
                                   slot_i[g, S_PRED], est, d, p, s, rearm)
        if reslots:
            L[L_RESLOTS] += reslots
            L[L_REFILL] = 1
        for j in range(n_rearm):
            _arm(rearm[j], t, ht, hi, L, d, p, s)
    return DONE
