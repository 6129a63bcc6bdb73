"""The frame outcome, written once: the per-frame work of every physical medium.

:class:`~cosim.radio.compiled.CompiledMedium`, its fidelity options
(:mod:`cosim.radio.fidelity`) and the swarm radio loop
(:mod:`cosim.firmware.loop_kernels`) call these functions, receiver by receiver, in
two calls per frame, one at transmit and one at the end (the rule is stated in
:mod:`cosim.radio.medium`). Without numba, or with ``compiled=False``, the same
source runs as plain Python (:func:`cosim.core.jit.kernel`); the per-receiver medium
(:mod:`cosim.radio.reference`) is the independent reference they are tested against.

A call costs ~0.15 us per argument, so the state travels in three arrays
(``cap`` slots for frames on air, ``n`` agents):

* ``F`` float64 (cap + 1, 3): row ``s`` holds slot ``s``'s t_request,
  t_start, t_end (s); row ``cap`` the parameters (squared range m^2, ramp-up
  s, loss probability);
* ``I`` int64 (4, cap + 1): ``I[0, s]`` slot ``s``'s sender, ``I[1, s]``
  whether it has overlap marks (0/1), ``I[2, :on]`` the slots on air in
  transmit order, ``I[3, :free]`` the free slots (a stack); column ``cap``
  holds the counts: ``on``, ``free``, overlapping pairs so far;
* ``R`` int8 (2, cap, n): ``R[0, s]`` 1 where slot ``s``'s frame is audible
  (what it does to others), ``R[1, s]`` its RECEIVER_BUSY / COLLIDED marks.

A slot is taken at transmit and given back by its end event; the caller grows
the arrays (:func:`grown`) when no slot is free.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cosim.core.jit import internal, jit
from cosim.core.state import Status
from cosim.radio.outcomes import Outcome

Int8Array = NDArray[np.int8]
Int64Array = NDArray[np.int64]
FloatArray = NDArray[np.float64]
Slots = tuple[FloatArray, Int64Array, Int8Array]

T_REQUEST, T_START, T_END = 0, 1, 2  # columns of F
P_RANGE2, P_RAMP, P_LOSS = 0, 1, 2  # columns of F[cap]
SENDER_ROW, MARKED_ROW, ON_AIR_ROW, FREE_ROW = 0, 1, 2, 3  # rows of I
N_ON_AIR, N_FREE, N_OVERLAPS = 0, 1, 2  # rows of I[:, cap]
_FLYING = int(Status.FLYING)
_DELIVERED, _BELOW, _LOST = int(Outcome.DELIVERED), int(Outcome.BELOW_SENSITIVITY), int(Outcome.LOST)
_BUSY, _DOWN, _SENDER = int(Outcome.RECEIVER_BUSY), int(Outcome.RECEIVER_DOWN), int(Outcome.SENDER)


def empty_slots(cap: int, n: int, range2_m2: float, ramp_s: float, loss: float) -> Slots:
    """``(F, I, R)`` with ``cap`` free slots for ``n`` agents and the given parameters."""
    F = np.zeros((cap + 1, 3))
    F[cap] = range2_m2, ramp_s, loss
    I = np.zeros((4, cap + 1), dtype=np.int64)
    I[FREE_ROW, :cap] = np.arange(cap - 1, -1, -1)  # popped from the end: slot 0 first
    I[N_FREE, cap] = cap
    return F, I, np.zeros((2, cap, n), dtype=np.int8)


def grown(F: FloatArray, I: Int64Array, R: Int8Array) -> Slots:
    """The slot arrays with twice the capacity, every slot kept where it is."""
    cap, n = R.shape[1], R.shape[2]
    F2, I2, R2 = empty_slots(2 * cap, n, *F[cap])
    F2[:cap] = F[:cap]
    R2[:, :cap] = R
    I2[[SENDER_ROW, MARKED_ROW, ON_AIR_ROW], :cap] = I[[SENDER_ROW, MARKED_ROW, ON_AIR_ROW], :cap]
    free = int(I[N_FREE, cap])
    I2[FREE_ROW, :cap] = np.arange(2 * cap - 1, cap - 1, -1)  # the new slots, then the old free ones
    I2[FREE_ROW, cap:cap + free] = I[FREE_ROW, :free]
    I2[[N_ON_AIR, N_FREE, N_OVERLAPS], 2 * cap] = I[N_ON_AIR, cap], cap + free, I[N_OVERLAPS, cap]
    return F2, I2, R2


def n_overlaps(I: Int64Array) -> int:
    """Overlapping pairs of frames so far."""
    return int(I[N_OVERLAPS, I.shape[1] - 1])


def n_free(I: Int64Array) -> int:
    """Free slots."""
    return int(I[N_FREE, I.shape[1] - 1])


@internal
def _audible_row(pos: FloatArray, sender: int, range2: float, cand: Int64Array, row: Int8Array) -> None:
    """``row[r] = 1`` where ``(dx dx + dy dy) + dz dz <= range2`` (over ``cand`` only, if it is not empty)."""
    xs, ys, zs = pos[sender, 0], pos[sender, 1], pos[sender, 2]
    if cand.shape[0] == 0:
        for r in range(row.shape[0]):
            dx, dy, dz = pos[r, 0] - xs, pos[r, 1] - ys, pos[r, 2] - zs
            row[r] = 1 if dx * dx + dy * dy + dz * dz <= range2 else 0
        return
    row[:] = 0
    for k in range(cand.shape[0]):
        r = cand[k]
        dx, dy, dz = pos[r, 0] - xs, pos[r, 1] - ys, pos[r, 2] - zs
        row[r] = 1 if dx * dx + dy * dy + dz * dz <= range2 else 0


@internal
def _merge(I: Int64Array, R: Int8Array, f: int, marks: Int8Array) -> None:
    """Marks of ``f`` = max(its marks, ``marks``), starting from ``marks`` if it has none yet."""
    row = R[1, f]
    if I[MARKED_ROW, f] == 0:
        for r in range(row.shape[0]):  # an element loop: an array copy compiles numba's shape-error path (~6 s)
            row[r] = marks[r]
        I[MARKED_ROW, f] = 1
        return
    for r in range(row.shape[0]):
        row[r] = max(row[r], marks[r])  # unconditional stores vectorise; a conditional one does not


@internal
def _mark_busy(I: Int64Array, R: Int8Array, f: int, agent: int) -> None:
    """RECEIVER_BUSY at ``agent`` in the marks of ``f`` (BUSY outranks the only other mark, COLLIDED)."""
    if I[MARKED_ROW, f] == 0:
        R[1, f, :] = 0
        I[MARKED_ROW, f] = 1
    R[1, f, agent] = _BUSY


@internal
def together(F: FloatArray, f: int, g: int) -> bool:
    """Whether the frames in slots ``f`` and ``g`` are on air together (strict: touching ends do not overlap)."""
    return F[f, T_START] < F[g, T_END] and F[g, T_START] < F[f, T_END]


@internal
def _take_slot(F: FloatArray, I: Int64Array, sender: int, now: float, deaf: float) -> int:
    """A free slot for a frame of ``sender`` sent now (its times set), or -1 if none is free."""
    cap = I.shape[1] - 1
    free = I[N_FREE, cap] - 1
    if free < 0:
        return -1
    g = I[FREE_ROW, free]
    I[N_FREE, cap] = free
    F[g, T_REQUEST], F[g, T_START], F[g, T_END] = now, now + F[cap, P_RAMP], now + deaf  # the Frame's own float sums
    I[SENDER_ROW, g], I[MARKED_ROW, g] = sender, 0
    return g


@internal
def _go_on_air(F: FloatArray, I: Int64Array, R: Int8Array, g: int) -> None:
    """Mark the overlaps of slot ``g`` (its audible row set) with every frame still on air; put it on air."""
    cap = I.shape[1] - 1
    t_request, t_start, t_end, sender = F[g, T_REQUEST], F[g, T_START], F[g, T_END], I[SENDER_ROW, g]
    n_on = I[N_ON_AIR, cap]
    for k in range(n_on):
        f = I[ON_AIR_ROW, k]
        f_req, f_start, f_end = F[f, T_REQUEST], F[f, T_START], F[f, T_END]
        if f_end <= t_request:  # ended by now (its end event may be yet to run at this instant)
            continue
        if together(F, f, g):  # both collide
            I[N_OVERLAPS, cap] += 1
            _merge(I, R, f, R[0, g])
            _merge(I, R, g, R[0, f])
        if t_request < f_end and f_start < t_end:  # g's sender deaf during f
            _mark_busy(I, R, f, sender)
        if f_req < t_end and t_start < f_end:  # f's sender deaf during g
            _mark_busy(I, R, g, I[SENDER_ROW, f])
    I[ON_AIR_ROW, n_on] = g
    I[N_ON_AIR, cap] = n_on + 1


@jit
def transmit(
    pos: FloatArray, cand: Int64Array, F: FloatArray, I: Int64Array, R: Int8Array, sender: int, now: float,
    deaf: float,
) -> int:
    """Put a new frame on air: its audible row, and the overlap marks against every frame still on air.

    ``cand``: the receivers to test (empty: every agent). ``deaf``: ramp-up
    plus airtime, s. Returns the frame's slot, or -1 (and changes nothing) if no slot is free.
    """
    g = _take_slot(F, I, sender, now, deaf)
    if g >= 0:
        _audible_row(pos, sender, F[R.shape[1], P_RANGE2], cand, R[0, g])
        _go_on_air(F, I, R, g)
    return g


@jit
def transmit_heard(heard: Int8Array, F: FloatArray, I: Int64Array, R: Int8Array, sender: int, now: float,
                   deaf: float) -> int:
    """:func:`transmit` with the audible row given: ``heard`` (n,) is 1 where the frame is heard.

    For the fidelity medium, whose links (channels, shadowing) decide who hears.
    """
    g = _take_slot(F, I, sender, now, deaf)
    if g >= 0:
        R[0, g] = heard
        _go_on_air(F, I, R, g)
    return g


@jit
def on_air_with(F: FloatArray, I: Int64Array, g: int, out: Int64Array) -> int:
    """The slots on air together with slot ``g`` into ``out`` (transmit order, ``g`` left out); returns how many."""
    cap = I.shape[1] - 1
    k = 0
    for j in range(I[N_ON_AIR, cap]):
        f = I[ON_AIR_ROW, j]
        if f != g and together(F, f, g):
            out[k] = f
            k += 1
    return k


@jit
def apply_loss(out: Int8Array, u: FloatArray, p_loss: float) -> None:
    """The random loss: LOST where ``out`` is DELIVERED and ``u < p_loss`` (``u``: the frame's uniforms, (n,))."""
    for r in range(out.shape[0]):
        out[r] = _LOST if out[r] == _DELIVERED and u[r] < p_loss else out[r]


@jit
def end(
    status: Int8Array, u: FloatArray, F: FloatArray, I: Int64Array, R: Int8Array, g: int, out: Int8Array
) -> None:
    """Outcomes of the frame in slot ``g`` at its end into ``out`` (shape (n,)), and its slot freed.

    ``u``: the frame's loss uniforms, shape (n,), read only if the loss probability is > 0.
    (``out`` comes from the caller: returning a new array would cost more than the call.)
    """
    cap, n = R.shape[1], R.shape[2]
    p_loss = F[cap, P_LOSS]
    row, marks = R[0, g], R[1, g]
    # precedence is the order of the codes (DOWN > BUSY > BELOW > COLLIDED > DELIVERED): branch-free
    # maxima, one loop per case, so that they vectorise (a data-dependent branch per receiver is ~20x slower)
    down, below, none = np.int8(_DOWN), np.int8(_BELOW), np.int8(_DELIVERED)
    if I[MARKED_ROW, g] != 0:
        for r in range(n):
            out[r] = max(max(down if status[r] != _FLYING else none, below if row[r] == 0 else none), marks[r])
    else:
        for r in range(n):
            out[r] = max(down if status[r] != _FLYING else none, below if row[r] == 0 else none)
    if p_loss > 0.0:
        apply_loss(out, u, p_loss)
    out[I[SENDER_ROW, g]] = _SENDER
    n_on = I[N_ON_AIR, cap]
    k = 0
    while I[ON_AIR_ROW, k] != g:
        k += 1
    for j in range(k, n_on - 1):  # keep transmit order
        I[ON_AIR_ROW, j] = I[ON_AIR_ROW, j + 1]
    I[N_ON_AIR, cap] = n_on - 1
    I[FREE_ROW, I[N_FREE, cap]] = g
    I[N_FREE, cap] += 1
