"""The frame outcome, written once: the per-frame work of every physical medium.

:class:`~cosim.radio.compiled.CompiledMedium`, its fidelity options
(:mod:`cosim.radio.fidelity`) and the swarm radio loop
(:mod:`cosim.firmware.loop_kernels`) call these functions, receiver by receiver, in
two calls per frame, one at transmit and one at the end (the rule is stated in
:mod:`cosim.radio.medium`). Without numba, or with ``compiled=False``, the same
source runs as plain Python (:func:`cosim.core.jit.kernel`); the per-receiver medium
(:mod:`cosim.radio.reference`) is the independent reference they are tested against.

A call costs ~0.15 us per argument, so the state travels in four arrays
(``cap`` slots for frames on air, ``n`` agents):

* ``F`` float64 (cap + 1, 3): row ``s`` holds slot ``s``'s t_request,
  t_start, t_end (s); row ``cap`` the parameters (squared range m^2, ramp-up
  s, loss probability);
* ``I`` int64 (4, cap + 1): ``I[0, s]`` slot ``s``'s sender, ``I[1, s]``
  how many cells it lists, ``I[2, :on]`` the slots on air in transmit order,
  ``I[3, :free]`` the free slots (a stack); column ``cap`` holds the counts: ``on``,
  ``free``, overlapping pairs so far;
* ``R`` int8 (cap, n): ``R[s, r]`` slot ``s``'s state at receiver ``r``: :data:`HEARS`
  (8) where its frame is audible, plus its RECEIVER_BUSY or COLLIDED mark (the code,
  < 8), one byte so that a receiver costs one probe;
* ``C`` int32 (cap, n): ``C[s, :I[1, s]]`` the receivers that hear slot ``s``, ascending.

A receiver the frame does not reach is BELOW_SENSITIVITY whatever it does (only RECEIVER_DOWN
ranks above it), so only the receivers that hear a frame carry marks and are listed: a frame
costs its neighbours, not ``n``. The rows of a free slot are all zero, a transmit writes its
audible cells and marks, the end reads and clears them.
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
Int32Array = NDArray[np.int32]
Slots = tuple[FloatArray, Int64Array, Int8Array, Int32Array]

T_REQUEST, T_START, T_END = 0, 1, 2  # columns of F
P_RANGE2, P_RAMP, P_LOSS = 0, 1, 2  # columns of F[cap]
SENDER_ROW, CELLS_ROW, ON_AIR_ROW, FREE_ROW = 0, 1, 2, 3  # rows of I
N_ON_AIR, N_FREE, N_OVERLAPS = 0, 1, 2  # rows of I[:, cap]
_FLYING = int(Status.FLYING)
_DELIVERED, _COLLIDED, _BELOW = int(Outcome.DELIVERED), int(Outcome.COLLIDED), int(Outcome.BELOW_SENSITIVITY)
_LOST, _BUSY = int(Outcome.LOST), int(Outcome.RECEIVER_BUSY)
_DOWN, _SENDER = int(Outcome.RECEIVER_DOWN), int(Outcome.SENDER)
HEARS = 8
"""Bit of ``R`` that says a frame is audible at a receiver (above every mark's code)."""
_HEARS, _MARK = HEARS, HEARS - 1


def empty_slots(cap: int, n: int, range2_m2: float, ramp_s: float, loss: float) -> Slots:
    """``(F, I, R, C)`` with ``cap`` free slots for ``n`` agents and the given parameters."""
    F = np.zeros((cap + 1, 3))
    F[cap] = range2_m2, ramp_s, loss
    I = np.zeros((4, cap + 1), dtype=np.int64)
    I[FREE_ROW, :cap] = np.arange(cap - 1, -1, -1)  # popped from the end: slot 0 first
    I[N_FREE, cap] = cap
    return F, I, np.zeros((cap, n), dtype=np.int8), np.zeros((cap, n), dtype=np.int32)


def grown(F: FloatArray, I: Int64Array, R: Int8Array, C: Int32Array) -> Slots:
    """The slot arrays with twice the capacity, every slot kept where it is."""
    cap, n = R.shape
    F2, I2, R2, C2 = empty_slots(2 * cap, n, *F[cap])
    F2[:cap] = F[:cap]
    R2[:cap] = R
    C2[:cap] = C
    kept = [SENDER_ROW, CELLS_ROW, ON_AIR_ROW]
    I2[kept, :cap] = I[kept, :cap]
    free = int(I[N_FREE, cap])
    I2[FREE_ROW, :cap] = np.arange(2 * cap - 1, cap - 1, -1)  # the new slots, then the old free ones
    I2[FREE_ROW, cap:cap + free] = I[FREE_ROW, :free]
    I2[[N_ON_AIR, N_FREE, N_OVERLAPS], 2 * cap] = I[N_ON_AIR, cap], cap + free, I[N_OVERLAPS, cap]
    return F2, I2, R2, C2


def n_overlaps(I: Int64Array) -> int:
    """Overlapping pairs of frames so far."""
    return int(I[N_OVERLAPS, I.shape[1] - 1])


def n_free(I: Int64Array) -> int:
    """Free slots."""
    return int(I[N_FREE, I.shape[1] - 1])


@internal
def _audible_row(pos: FloatArray, sender: int, range2: float, cand: Int64Array, row: Int8Array,
                 cells: Int32Array) -> int:
    """``row[r] = HEARS`` and ``r`` listed in ``cells`` where ``(dx dx + dy dy) + dz dz <= range2``; how many.

    Over ``cand`` only, if it is not empty (``row`` is all zero on entry). Without ``cand``,
    a :func:`dense` frame is not listed.
    """
    xs, ys, zs = pos[sender, 0], pos[sender, 1], pos[sender, 2]
    m = 0
    if cand.shape[0] == 0:
        for r in range(row.shape[0]):  # branch-free, so that it vectorises
            dx, dy, dz = pos[r, 0] - xs, pos[r, 1] - ys, pos[r, 2] - zs
            heard = 1 if dx * dx + dy * dy + dz * dz <= range2 else 0
            row[r] = heard * _HEARS
            m += heard
        if not dense(m, row.shape[0]):  # a dense frame is read by whole rows: no listing
            k = 0
            for r in range(row.shape[0]):
                cells[k] = r
                k += 1 if row[r] != 0 else 0
        return m
    for k in range(cand.shape[0]):
        r = cand[k]
        dx, dy, dz = pos[r, 0] - xs, pos[r, 1] - ys, pos[r, 2] - zs
        heard = 1 if dx * dx + dy * dy + dz * dz <= range2 else 0
        row[r] = heard * _HEARS
        cells[m] = r
        m += heard
    return m


@internal
def dense(cells: int, n: int) -> bool:
    """Whether ``cells`` of ``n`` receivers are many enough to read whole rows (an eighth): a collision domain.

    The listings of a dense frame are not read (and, unculled, not written).
    """
    return 8 * cells > n


@internal
def _collide(I: Int64Array, R: Int8Array, C: Int32Array, f: int, g: int) -> None:
    """COLLIDED in the marks of ``f`` and ``g`` where both are audible: their ascending audible listings merged."""
    cells_f, cells_g = C[f], C[g]
    state_f, state_g = R[f], R[g]
    n_f, n_g = I[CELLS_ROW, f], I[CELLS_ROW, g]
    i = j = 0
    while i < n_f and j < n_g:  # sequential reads of two short lists, not probes into (n,) rows
        a, b = cells_f[i], cells_g[j]
        if a == b:  # rare: the only branch left (a branch on a < b mispredicts half the time)
            state_f[a] = max(state_f[a], _HEARS | _COLLIDED)  # BUSY (HEARS | 4) outranks it
            state_g[a] = max(state_g[a], _HEARS | _COLLIDED)
        i += 1 if a <= b else 0
        j += 1 if b <= a else 0


@internal
def _collide_rows(state_f: Int8Array, state_g: Int8Array) -> None:
    """:func:`_collide` over whole rows: COLLIDED wherever both have the HEARS bit."""
    for r in range(state_f.shape[0]):
        both = ((state_f[r] & state_g[r]) >> 3) * (_HEARS | _COLLIDED)  # states < 16: bit 3 is HEARS
        state_f[r] = max(state_f[r], both)
        state_g[r] = max(state_g[r], both)


@internal
def _mark_busy(R: Int8Array, f: int, agent: int) -> None:
    """RECEIVER_BUSY at ``agent`` in the marks of ``f`` if it hears ``f`` (BUSY outranks COLLIDED, the other mark)."""
    R[f, agent] = _HEARS | _BUSY if R[f, agent] != 0 else 0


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
    I[SENDER_ROW, g] = sender
    return g


@internal
def _go_on_air(F: FloatArray, I: Int64Array, R: Int8Array, C: Int32Array, g: int, n_heard: int) -> None:
    """Mark the overlaps of slot ``g`` (its ``n_heard`` audible cells listed) with every frame on air; put it on air."""
    cap, n = I.shape[1] - 1, R.shape[1]
    I[CELLS_ROW, g] = n_heard
    t_request, t_start, t_end, sender = F[g, T_REQUEST], F[g, T_START], F[g, T_END], I[SENDER_ROW, g]
    n_on = I[N_ON_AIR, cap]
    for k in range(n_on):
        f = I[ON_AIR_ROW, k]
        f_req, f_start, f_end = F[f, T_REQUEST], F[f, T_START], F[f, T_END]
        if f_end <= t_request:  # ended by now (its end event may be yet to run at this instant)
            continue
        if together(F, f, g):  # both collide
            I[N_OVERLAPS, cap] += 1
            if dense(I[CELLS_ROW, f] + n_heard, n):  # a collision domain: whole rows, which vectorises
                _collide_rows(R[f], R[g])
            else:
                _collide(I, R, C, f, g)
        if t_request < f_end and f_start < t_end:  # g's sender deaf during f
            _mark_busy(R, f, sender)
        if f_req < t_end and t_start < f_end:  # f's sender deaf during g
            _mark_busy(R, g, I[SENDER_ROW, f])
    I[ON_AIR_ROW, n_on] = g
    I[N_ON_AIR, cap] = n_on + 1


@jit
def transmit(
    pos: FloatArray, cand: Int64Array, F: FloatArray, I: Int64Array, R: Int8Array, C: Int32Array, sender: int,
    now: float, deaf: float,
) -> int:
    """Put a new frame on air: its audible row, and the overlap marks against every frame still on air.

    ``cand``: the receivers to test (empty: every agent). ``deaf``: ramp-up
    plus airtime, s. Returns the frame's slot, or -1 (and changes nothing) if no slot is free.
    """
    g = _take_slot(F, I, sender, now, deaf)
    if g >= 0:
        n_heard = _audible_row(pos, sender, F[R.shape[0], P_RANGE2], cand, R[g], C[g])
        _go_on_air(F, I, R, C, g, n_heard)
    return g


@jit
def transmit_heard(heard: Int64Array, F: FloatArray, I: Int64Array, R: Int8Array, C: Int32Array, sender: int,
                   now: float, deaf: float) -> int:
    """:func:`transmit` with the audible receivers given: ``heard`` (m,), ascending.

    For the fidelity medium, whose links (channels, shadowing) decide who hears.
    """
    g = _take_slot(F, I, sender, now, deaf)
    if g >= 0:
        row, cells = R[g], C[g]
        for k in range(heard.shape[0]):
            row[heard[k]] = _HEARS
            cells[k] = heard[k]
        _go_on_air(F, I, R, C, g, heard.shape[0])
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
def apply_loss(receivers: Int32Array, codes: Int8Array, u: FloatArray, p_loss: float) -> None:
    """The random loss: LOST where ``codes`` is DELIVERED and ``u[receivers] < p_loss`` (``u``: the frame's (n,))."""
    for k in range(codes.shape[0]):
        codes[k] = _LOST if codes[k] == _DELIVERED and u[receivers[k]] < p_loss else codes[k]


@jit
def end(
    status: Int8Array, down: Int64Array, u: FloatArray, F: FloatArray, I: Int64Array, R: Int8Array, C: Int32Array,
    g: int, receivers: Int32Array, codes: Int8Array,
) -> int:
    """Outcomes of the frame in slot ``g`` at its end, its slot freed; returns how many cells ``m`` it wrote.

    ``receivers[:m]``, ``codes[:m]`` (room for ``n`` needed), each receiver at most once: a
    :func:`dense` frame lists every agent in agent order, BELOW_SENSITIVITY included (``m = n``:
    ``codes`` is its outcome row); any other lists the receivers whose outcome is not
    BELOW_SENSITIVITY, the sender last. ``down``: the agents whose radio is not up, ascending
    (``status`` != FLYING). ``u``: the frame's loss uniforms, shape (n,), read only if the loss
    probability is > 0.
    """
    cap = R.shape[0]
    p_loss = F[cap, P_LOSS]
    sender = I[SENDER_ROW, g]
    row_form = dense(I[CELLS_ROW, g], R.shape[1])  # a collision domain: whole rows, which vectorise
    if row_form:
        m = _end_rows(status, R[g], receivers, codes)
    else:
        m = _end_cells(status, down, R[g], C[g], I[CELLS_ROW, g], sender, receivers, codes)
    if p_loss > 0.0:
        apply_loss(receivers[:m], codes[:m], u, p_loss)
    at = sender if row_form else m
    receivers[at], codes[at] = sender, _SENDER
    _free_slot(I, g)
    return m if row_form else m + 1


@jit
def end_row(
    status: Int8Array, u: FloatArray, F: FloatArray, I: Int64Array, R: Int8Array, C: Int32Array, g: int,
    receivers: Int32Array, codes: Int8Array, down: Int64Array, row: Int8Array,
) -> int:
    """:func:`end` for a per-event medium, which keeps no list of the agents down: it finds them here.

    ``down``: scratch room for ``n`` agents. ``row``: shape (n,), or empty: if not empty, the
    frame's outcomes are also written there as a row (BELOW_SENSITIVITY where not listed).
    """
    n_down = 0
    for r in range(status.shape[0]):
        if status[r] != _FLYING:
            down[n_down] = r
            n_down += 1
    m = end(status, down[:n_down], u, F, I, R, C, g, receivers, codes)
    if row.shape[0] > 0:
        row[:] = _BELOW
        for k in range(m):
            row[receivers[k]] = codes[k]
    return m


@internal
def _end_cells(status: Int8Array, down: Int64Array, state: Int8Array, cells: Int32Array, n_cells: int,
               sender: int, receivers: Int32Array, codes: Int8Array) -> int:
    """:func:`end`'s outcomes (the sender's left out) from the slot's listed cells, its row cleared; how many."""
    m = 0
    for k in range(n_cells):  # they hear the frame: DOWN > BUSY > COLLIDED > DELIVERED, the order of the codes
        r = cells[k]
        code = max(_DOWN if status[r] != _FLYING else _DELIVERED, state[r] & _MARK)
        if r != sender:
            receivers[m], codes[m] = r, code
            m += 1
    for k in range(down.shape[0]):  # the receivers down that the frame does not list
        r = down[k]
        if state[r] == 0 and r != sender:
            receivers[m], codes[m] = r, _DOWN
            m += 1
    for k in range(n_cells):  # the row of a free slot is zero
        state[cells[k]] = 0
    return m


@internal
def _end_rows(status: Int8Array, state: Int8Array, receivers: Int32Array, codes: Int8Array) -> int:
    """:func:`_end_cells` over the whole row, every agent listed in agent order (the dense-row form); returns ``n``."""
    for r in range(state.shape[0]):  # branch-free, so that it vectorises; marks only where it is heard
        st = state[r]
        receivers[r] = r
        codes[r] = max(max(_DOWN if status[r] != _FLYING else _DELIVERED, _BELOW if st < _HEARS else _DELIVERED),
                       st & _MARK)
        state[r] = 0
    return state.shape[0]


@internal
def _free_slot(I: Int64Array, g: int) -> None:
    """Take slot ``g`` off air (keeping the transmit order of the rest) and onto the free stack."""
    cap = I.shape[1] - 1
    n_on = I[N_ON_AIR, cap]
    k = 0
    while I[ON_AIR_ROW, k] != g:
        k += 1
    for j in range(k, n_on - 1):  # keep transmit order
        I[ON_AIR_ROW, j] = I[ON_AIR_ROW, j + 1]
    I[N_ON_AIR, cap] = n_on - 1
    I[FREE_ROW, I[N_FREE, cap]] = g
    I[N_FREE, cap] += 1
