"""Slotted desynchronisation of the hidden phase: a self-organised TDMA ring.

The ``slotted`` rule of ``dual_phase`` (``firmware.desync_rule``). DESYNC's
midpoint rule (Degesys et al. 2007) leaves two drones that fire together stuck
together (their frames collide everywhere and each is deaf while sending, so
both see the same neighbours and move to the same midpoint), and its slowest
mode needs ~N^2 rounds. This rule keeps DESYNC's spreading but adds what a
self-organised TDMA (e.g. AIS SOTDMA, RR-ALOHA) has: a slot grid, a way to
learn that one's own pulse is not heard, and a re-slot into a free slot.

Every drone acts only on what it hears and on its own clock:

* **Grid.** A drone's frame occupies ``ramp + airtime`` (``slot_s``), so
  ``K = floor(T / slot_s)`` slots of ``G = T / K`` fit in its period ``T``
  (the TDMA limit, :func:`cosim.analysis.theory.tdma_slots`). A drone fires
  ``target`` grid steps after its last firing, and each pulse it hears from j
  re-anchors that time on j's grid: ``next = t_j + (target - u) G`` with
  ``u = round((t_j - t_last) / G)``. All drones thus share one grid (clock
  drift only acts over one gap), and frames in different slots never overlap.
* **Table.** Drone i keeps the send time of the last pulse it heard from each
  sender, ``heard[i, j]`` (an (n, n) array); a sender unheard for
  ``memory_periods`` periods is forgotten. Rounded to the grid, the table says
  which slots are taken.
* **Implicit acknowledgement.** Each pulse carries the id of the last sender
  its sender heard before firing (its predecessor). The first pulse a drone
  hears after its own firing should name it: if it names a drone that fires
  before it, it was not heard (a collision, or a loss); if it names one between
  the two that it missed itself, the round proves nothing. After
  ``nack_rounds`` unacknowledged rounds in a row it re-slots: it picks, at
  random, one of the slots its table shows free or its own (so that of two
  drones sharing a slot with one free slot left, one stays with probability 1/2).
* **Spreading.** A drone that was acknowledged moves towards the midpoint of
  the nearest taken slots before and after it (DESYNC on the grid): by
  ``max(1, trunc(alpha |d|))`` steps with ``d`` half the difference of the two
  gaps, and only if ``|d| >= 1``. A move never reaches the midpoint, so two
  neighbours that move in the same round (each from the other's old slot)
  never meet or cross; rings settle with neighbouring gaps within one step.
* **Listen before talk.** A drone switched on listens for one period before
  its first pulse. A drone whose slot its table shows taken at firing time
  (it joined, or skipped a round) does not fire but re-slots. A round in
  which it heard no one counts as unacknowledged (drones that all fire at the
  same instant hear nothing at all).

A healthy ring therefore has no random element at all: once every drone is
acknowledged and spread, nothing moves and nothing collides.

Limits (measured by ``configs/sweeps/desync_*.toml``): the grid and the
acknowledgements assume one collision domain. In a range-limited swarm two
drones out of each other's range can hold one slot and collide at a drone
between them, and a successor that cannot hear the partner still
acknowledges; there it is no better than the midpoint rule. A drone reads
slots with its own clock, so crystals must agree to well within
``1 / (K memory_periods)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from cosim.core.jit import internal, jit, unliteral
from cosim.core.state import BoolArray, FloatArray

NO_SENDER = 0xFFFF
"""The predecessor field of a drone that has heard no one (fits the payload's u16)."""
POOL = 2  # at most two re-slots per drone and event: a "not heard" one, then a slot conflict
NEAR_SLOTS = 2
REARM_NEAR_S = 1e-9  # below: float noise of the re-anchoring
REARM_FAR_S = 1e-7  # far below the slack of a slot at the TDMA limit (0.4 us at 2 Mbit/s)

IntArray = NDArray[np.int64]


class Slots(NamedTuple):
    """The rule's state of every drone, shapes ``(n,)`` unless noted (empty arrays when the rule is off).

    ``heard`` (n, n): send time of the last pulse drone i heard from j, s. ``uniform``
    (n, POOL): each drone's next re-slot draws, ``n_used`` of them spent (refilled by
    :meth:`SlottedDesync.refill` from the drone's stream). ``occupied`` (n_slots,): scratch.
    """

    heard: FloatArray
    period_s: FloatArray
    last_fire: FloatArray
    target: IntArray
    next_fire: FloatArray
    awaiting: BoolArray
    nacks: IntArray
    uniform: FloatArray
    n_used: IntArray
    occupied: BoolArray
    n_slots: int
    nack_rounds: int
    memory_periods: float
    alpha: float


def empty_slots() -> Slots:
    """The state of a run without the slotted rule (the kernels' types stay the same)."""
    f, i, b = np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.bool_)
    return Slots(np.zeros((0, 0)), f, f, i, f, b, i, np.zeros((0, POOL)), i, b, 1, 1, 1.0, 1.0)


class SlottedDesync:
    """The slotted rule's state (:class:`Slots`) with each drone's stream of re-slot draws.

    Parameters
    ----------
    period_s : ndarray, shape (n,), each drone's transmit period on its own clock, s.
    n_slots : grid slots per period ``K`` (>= 1).
    nack_rounds : unacknowledged rounds in a row before a re-slot (>= 1).
    memory_periods : periods after which an unheard sender is forgotten (> 0).
    alpha : spreading step, as DESYNC's ``alpha``, in (0, 1].
    rngs : one generator per drone, for its re-slot draws.
    """

    def __init__(self, period_s: FloatArray, n_slots: int, nack_rounds: int, memory_periods: float,
                 alpha: float, rngs: list[np.random.Generator]) -> None:
        n = period_s.size
        if n_slots < 1 or nack_rounds < 1 or memory_periods <= 0 or len(rngs) != n:
            raise ValueError(f"need n_slots >= 1, nack_rounds >= 1, memory_periods > 0 and one rng per drone, "
                             f"got {n_slots}, {nack_rounds}, {memory_periods}, {len(rngs)} rngs for {n} drones")
        self._rngs = rngs
        self.n_reslots = 0
        uniform = np.array([rng.random(POOL) for rng in rngs]).reshape(n, POOL)
        self.state = Slots(np.full((n, n), -np.inf), period_s.astype(float), np.full(n, -np.inf),
                           np.full(n, n_slots, dtype=np.int64), np.full(n, np.inf), np.zeros(n, dtype=bool),
                           np.zeros(n, dtype=np.int64), uniform, np.zeros(n, dtype=np.int64),
                           np.zeros(n_slots, dtype=np.bool_), n_slots, nack_rounds, float(memory_periods),
                           float(alpha))

    @property
    def n_slots(self) -> int:
        """Grid slots per period."""
        return self.state.n_slots

    def grid_s(self, agent: int) -> float:
        """Grid step of drone ``agent``, s."""
        return float(self.state.period_s[agent] / self.state.n_slots)

    def start(self, agent: int, first_fire: float, period_s: float) -> None:
        """Drone ``agent`` switches on with an empty table; it will fire at ``first_fire``."""
        s = self.state
        s.period_s[agent] = period_s
        s.heard[agent] = -np.inf
        s.last_fire[agent] = first_fire - period_s  # as if it had fired one period earlier
        s.target[agent] = s.n_slots
        s.next_fire[agent] = first_fire
        s.awaiting[agent] = False
        s.nacks[agent] = 0

    def refill(self) -> None:
        """Replace every spent draw from its drone's stream, oldest unspent first (drones in ascending order)."""
        s = self.state
        for i in np.flatnonzero(s.n_used).tolist():
            spent = int(s.n_used[i])
            s.uniform[i] = np.concatenate((s.uniform[i, spent:], self._rngs[i].random(spent)))
            s.n_used[i] = 0


@jit
def grid_slot(t_heard: float, t_ref: float, grid_s: float, n_slots: int) -> int:
    """The grid slot (0 .. n_slots - 1, relative to ``t_ref``) of a pulse sent at ``t_heard``."""
    return int(np.rint((t_heard - t_ref) / grid_s)) % n_slots


@unliteral
@jit
def spread_move(gap_before: int, gap_after: int, alpha: float) -> int:
    """DESYNC on the grid: slots to move (positive = later) between neighbours ``gap_*`` slots away (>= 1).

    The midpoint lies ``d = (gap_after - gap_before) / 2`` slots away; the move
    is ``sign(d) max(1, trunc(alpha |d|))`` when ``|d| >= 1``, else 0, so it
    never passes the midpoint.
    """
    half = (gap_after - gap_before) / 2.0
    if abs(half) < 1.0:
        return 0
    step = max(1, int(alpha * abs(half)))
    return step if half > 0 else -step


@internal
def _occupy(i: int, t: float, t_ref: float, s: Slots) -> None:
    """``s.occupied[k]``: someone drone i heard within its memory holds slot k (relative to ``t_ref``)."""
    occupied, heard, n_slots = s.occupied, s.heard, s.n_slots
    occupied[:] = False
    grid = s.period_s[i] / n_slots
    oldest = t - s.memory_periods * s.period_s[i]
    for j in range(heard.shape[1]):
        h = heard[i, j]
        if h > oldest:
            occupied[grid_slot(h, t_ref, grid, n_slots)] = True


@unliteral
@internal
def _reslot(i: int, earliest: int, stay: bool, s: Slots) -> None:
    """Move drone i to a random slot free in ``s.occupied`` (or, if ``stay``, possibly its own, slot 0).

    Slots count from its last (possibly virtual) firing; ``earliest`` is the
    first slot of this round still ahead: earlier ones are taken in the next round.
    """
    n_slots, occupied = s.n_slots, s.occupied
    size = 0
    for k in range(n_slots):
        if not occupied[k]:
            size += 1
    with_own = (stay or size == 0) and occupied[0]
    size += 1 if with_own else 0
    draw = s.uniform[i, s.n_used[i]]
    s.n_used[i] += 1
    rank = min(int(draw * size), size - 1)
    pick = 0
    for k in range(n_slots):
        if not occupied[k] or (k == 0 and with_own):
            if rank == 0:
                pick = k
                break
            rank -= 1
    s.target[i] = pick if pick >= earliest else pick + n_slots
    s.next_fire[i] = s.last_fire[i] + s.target[i] * (s.period_s[i] / n_slots)
    s.nacks[i] = 0


@jit
def fire(i: int, t: float, s: Slots) -> bool:
    """Drone i's timer is due at ``t``: True if it transmits, False if it re-slotted instead."""
    _occupy(i, t, t, s)
    s.last_fire[i] = t
    if s.awaiting[i]:  # a whole round without hearing anyone: as unacknowledged
        s.nacks[i] += 1
    conflict = s.occupied[0]
    if conflict or s.nacks[i] >= s.nack_rounds:
        # someone it heard holds this slot (listen before talk), or it has not been heard for long
        _reslot(i, 1, not conflict, s)
        s.awaiting[i] = False
        return False
    s.target[i] = s.n_slots
    s.next_fire[i] = t + s.period_s[i]
    s.awaiting[i] = True
    return True


@internal
def _acknowledge(i: int, pred: int, u: int, t: float, s: Slots) -> int:
    """The first pulse drone i hears after firing, ``u`` slots later, names ``pred``; 1 if i re-slotted."""
    n_slots = s.n_slots
    s.awaiting[i] = False
    _occupy(i, t, s.last_fire[i], s)
    if pred == i:  # acknowledged: spread towards the midpoint of the nearest taken slots
        s.nacks[i] = 0
        first, last = -1, -1
        occupied = s.occupied
        for k in range(1, n_slots):
            if occupied[k]:
                last = k
                if first < 0:
                    first = k
        if first > 0:
            s.target[i] = n_slots + spread_move(n_slots - last, first, s.alpha)
        return 0
    if pred != NO_SENDER:
        h = s.heard[i, pred]
        if not np.isfinite(h):
            return 0  # a sender this drone never heard: it may fire between the two
        slot = grid_slot(h, s.last_fire[i], s.period_s[i] / n_slots, n_slots)
        if 0 < slot < u:  # it fires between the two and this drone missed it: no evidence
            return 0
    s.nacks[i] += 1
    if s.nacks[i] >= s.nack_rounds:
        _reslot(i, u + 2, True, s)
        return 1
    return 0


@jit
def hear(idx: NDArray[np.int64], sender: int, t_sent: float, pred: int, t: float, s: Slots,
         rearm: NDArray[np.int64]) -> tuple[int, int]:
    """Receivers ``idx`` (ascending) heard ``sender``'s pulse sent at ``t_sent`` naming ``pred``.

    Writes the receivers whose next firing changed enough to rearm for to
    ``rearm[:count]`` (ascending); returns ``(count, re-slots)``.
    """
    n_slots, heard, last_fire, period_s, next_fire, target = (s.n_slots, s.heard, s.last_fire, s.period_s,
                                                              s.next_fire, s.target)
    m = idx.size
    u = np.empty(m, dtype=np.int64)
    after = np.empty(m, dtype=np.bool_)
    before = np.empty(m)
    reslots = 0
    for k in range(m):
        i = idx[k]
        heard[i, sender] = t_sent
        after[k] = t_sent > last_fire[i]  # a pulse sent before a virtual firing says nothing of it
        u[k] = np.int64(np.rint((t_sent - last_fire[i]) / (period_s[i] / n_slots)))
        before[k] = next_fire[i]
    awaiting = s.awaiting
    for k in range(m):
        if awaiting[idx[k]] and after[k]:
            reslots += _acknowledge(idx[k], pred, u[k], t, s)
    near = np.empty(m, dtype=np.bool_)
    for k in range(m):  # re-anchor on the sender's grid
        i = idx[k]
        near[k] = target[i] - u[k] <= NEAR_SLOTS
        if after[k] and u[k] < target[i]:
            next_fire[i] = t_sent + (target[i] - u[k]) * (period_s[i] / n_slots)
    for k in range(m):
        # It holds the slot this drone is heading for, or sits in this drone's own slot (sent within
        # half a step after it; it was deaf to this drone's frame, so only this drone knows).
        i = idx[k]
        if after[k] and (u[k] == target[i] or u[k] == 0):
            _occupy(i, t, last_fire[i], s)
            _reslot(i, u[k] + 2, False, s)
            reslots += 1
    count = 0
    for k in range(m):
        # A far pulse corrects the firing time only by clock drift over its distance: rearm for it only
        # when that adds up (each timer is a kernel event); the nearest ones set it exactly.
        change = abs(next_fire[idx[k]] - before[k])
        if change > REARM_FAR_S or (near[k] and change > REARM_NEAR_S):
            rearm[count] = idx[k]
            count += 1
    return count, reslots
