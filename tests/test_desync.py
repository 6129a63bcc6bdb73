"""The slotted desync rule of dual_phase: collision-free up to the TDMA limit, re-slots, fail and join.

Short runs in one collision domain; at 250 kbit/s an 18-byte pulse is
1.062 ms on air with its ramp, so only 94 slots fit in the 0.1 s period and
a swarm of 50 to 90 drones is near saturation at once. The long measurements
(every N up to the limit, loss, drift, range-limited) are the sweeps
``configs/sweeps/desync_*.toml``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.analysis.metrics import overlapping_frames
from cosim.analysis.theory import tdma_slots
from cosim.config import load_config
from cosim.config.models import DataRate
from cosim.core.world import World
from cosim.firmware.payload import PULSE_BYTES
from cosim.firmware.slotted import grid_slot, spread_move
from cosim.radio.airtime import esb_airtime_s
from cosim.radio.base import FrameBlock
from cosim.radio.outcomes import Outcome
from tests.conftest import CONFIGS

SLOTS_250K = tdma_slots(0.1, esb_airtime_s(PULSE_BYTES, DataRate.R250K), 130e-6)


@dataclass
class Log:
    """Every frame of a run: on-air times, sender, and how many receivers it reached or collided at."""

    start: np.ndarray
    end: np.ndarray
    sender: np.ndarray
    delivered: np.ndarray
    collided: np.ndarray

    def last_collision_s(self) -> float:
        hit = self.collided > 0
        return float(self.start[hit].max()) if hit.any() else -np.inf


def one_domain(n: int, overrides: list[str] = ()) -> World:  # type: ignore[assignment]
    cfg = load_config(CONFIGS / "n5_quincunx.toml", [
        "formation.kind=grid", f"formation.count={n}", "formation.spacing_m=1.0", "radio.loss_probability=0.0",
        "takeoff.landing_s=0.0", "radio.data_rate=250K", "firmware.desync_rule=slotted", *overrides]).config
    return World(cfg, 5)


def logged(world: World) -> tuple[World, list[tuple[float, float, int, int, int]]]:
    rows: list[tuple[float, float, int, int, int]] = []
    def on_block(b: FrameBlock) -> None:
        outcomes = b.dense()
        rows.extend(zip(b.t_start.tolist(), b.t_end.tolist(), b.sender.tolist(),
                        (outcomes == Outcome.DELIVERED).sum(axis=1).tolist(),
                        (outcomes == Outcome.COLLIDED).sum(axis=1).tolist(), strict=True))

    world.medium.subscribe_block(on_block)  # a block listener: the run takes the default path (the swarm loop)
    return world, rows


def as_log(rows: list[tuple[float, float, int, int, int]]) -> Log:
    start, end, sender, delivered, collided = (np.array(c) for c in zip(*rows))
    return Log(start, end, sender.astype(int), delivered.astype(int), collided.astype(int))


def test_slot_count_is_the_tdma_limit_of_the_pulse() -> None:
    assert SLOTS_250K == 94
    world = one_domain(2, ["duration_s=0.1"])
    assert world.firmware.slotted is not None and world.firmware.slotted.n_slots == SLOTS_250K
    padded = one_domain(2, ["duration_s=0.1", "firmware.payload_bytes=60"])
    assert padded.firmware.slotted is not None
    assert padded.firmware.slotted.n_slots == tdma_slots(0.1, esb_airtime_s(60, DataRate.R250K), 130e-6) == 41


@pytest.mark.parametrize("n", [50, 90])
def test_near_the_tdma_limit_collisions_stop_within_seconds(n: int) -> None:
    """N = 50 and 90 of 94 slots: after the start-up no frame overlaps another, and every frame reaches
    every drone that is not itself transmitting (the midpoint rule still loses most frames here)."""
    world, rows = logged(one_domain(n, ["duration_s=6.0"]))
    world.run(6.0)
    log = as_log(rows)
    assert log.collided[:n].sum() > 0 or n < 60  # the random start does collide when near saturation
    assert log.last_collision_s() < 3.0
    late = log.start > 3.0
    assert late.sum() == pytest.approx(n * 30, abs=n // 10)  # one frame per drone per round
    assert not overlapping_frames(log.start[late], log.end[late]).any()
    assert (log.delivered[late] == n - 1).all()


def test_the_midpoint_rule_is_kept_and_collides_near_saturation() -> None:
    world, rows = logged(one_domain(50, ["duration_s=4.0", "firmware.desync_rule=midpoint"]))
    world.run(4.0)
    log = as_log(rows)
    assert world.firmware.slotted is None and world.attrs()["desync_rule"] == "midpoint"
    assert (log.collided[log.start > 2.0] > 0).mean() > 0.3


def test_two_drones_forced_into_one_slot_collide_until_one_re_slots() -> None:
    """Both jump to the same free slot, unaware of each other: their frames collide at every receiver,
    each learns from its successor's predecessor field that it was not heard, and after
    ``desync_nack_rounds`` rounds they re-slot. Here the two first draw the same free slot again
    (1 in 56), and one then lands where a neighbour spreading into the gap they left moves in the same
    round; the disturbance stays with these few drones and is over within a second."""
    n = 40
    world, rows = logged(one_domain(n, ["duration_s=6.0"]))
    world.run(3.0)
    fw, sl = world.firmware, world.firmware.slotted
    assert sl is not None
    s = sl.state
    before = len(rows)
    assert as_log(rows).collided[-n:].sum() == 0
    a, b = 3, 17
    taken = [grid_slot(h, s.last_fire[a], sl.grid_s(a), sl.n_slots) for h in s.heard[a][np.isfinite(s.heard[a])]]
    free = np.setdiff1d(np.arange(1, sl.n_slots), taken)
    t_free = s.last_fire[a] + sl.n_slots * sl.grid_s(a) + free[len(free) // 2] * sl.grid_s(a)
    reslots = sl.n_reslots
    for drone in (a, b):
        s.target[drone] = int(round((t_free - s.last_fire[drone]) / sl.grid_s(drone)))
        s.next_fire[drone] = t_free
        fw._arm(drone)
    world.run(6.0)
    log = as_log(rows[before:])
    hit = log.collided > 0
    colliders = set(log.sender[hit].tolist())
    assert {a, b} <= colliders and len(colliders) <= 3
    assert hit.sum() >= 2 * world.cfg.firmware.desync_nack_rounds  # the pair until it learns it is not heard
    assert log.last_collision_s() < 4.0 and sl.n_reslots > reslots
    assert not overlapping_frames(log.start[log.start > 4.0], log.end[log.start > 4.0]).any()


def test_a_drone_that_fails_frees_its_slot_and_a_newcomer_listens_before_it_talks() -> None:
    """After the start-up: cf5 fails (its slot is forgotten after desync_memory_periods), cf51 joins
    with a random hidden phase; it fires only into a slot it has heard free, so no frame collides."""
    events = ('events=[{at_s = 3.0, kind = "fail", drone = "cf5", mode = "fall"}, '
              '{at_s = 3.5, kind = "join", drone = "cf51", phase_rad = 1.0}]')
    world, rows = logged(one_domain(50, ["duration_s=6.0", events]))
    world.run(6.0)
    log = as_log(rows)
    late = log.start > 2.5
    assert log.collided[late].sum() == 0
    failed, newcomer = world.ids.index("cf5"), world.ids.index("cf51")
    assert not (log.sender[log.start > 3.0] == failed).any()
    joined = log.sender == newcomer
    assert joined.sum() >= 20 and (log.delivered[joined] == 49).all()  # heard by the 49 others still flying
    fresh = world.firmware.slotted.state.heard[0] > 6.0 - 0.5  # type: ignore[union-attr]
    assert not fresh[failed] and fresh[newcomer]


def test_clock_drift_and_random_loss_leave_a_settled_ring_collision_free() -> None:
    """20 ppm crystals and 10 % random loss: lost pulses make false 'not heard' rounds, but a drone
    re-slots only into slots it has heard free, so the ring stays collision-free."""
    world, rows = logged(one_domain(80, ["duration_s=8.0", "oscillator.clock_drift_ppm=20.0",
                                         "radio.loss_probability=0.1"]))
    world.run(8.0)
    log = as_log(rows)
    assert log.last_collision_s() < 4.0
    late = log.start > 4.0
    assert not overlapping_frames(log.start[late], log.end[late]).any()


@settings(deadline=None)  # the first example compiles spread_move
@given(st.integers(1, 400), st.integers(1, 400), st.integers(1, 400), st.sampled_from([0.25, 0.5, 1.0]))
def test_neighbours_spreading_in_the_same_round_never_meet(g_pp: int, g_p: int, g_n: int, alpha: float) -> None:
    """p (with gaps g_pp before, g_p after) and i (g_p before, g_n after) both move from the other's old
    slot: i ends strictly after p, and neither passes its midpoint."""
    move_p = spread_move(g_pp, g_p, alpha)
    move_i = spread_move(g_p, g_n, alpha)
    assert g_p + move_i - move_p >= 1
    assert abs(move_p) <= abs(g_p - g_pp) / 2 and abs(move_i) <= abs(g_n - g_p) / 2


def test_spread_move_settles_within_one_step() -> None:
    assert spread_move(80, 81, 0.5) == 0 and spread_move(80, 82, 0.5) == 1 and spread_move(90, 70, 0.5) == -5


def test_grid_slot_rounds_to_the_nearest_step_around_the_period() -> None:
    """Slot k of a grid of step G from t_ref holds the pulses sent within G / 2 of t_ref + k G, modulo K."""
    times = (1.0, 1.0049, 1.0051, 1.094, 1.096, 0.996, 0.9)
    assert [grid_slot(t, 1.0, 0.01, 10) for t in times] == [0, 0, 1, 9, 0, 0, 0]


def test_payload_bytes_pads_the_frame_and_is_checked() -> None:
    world, rows = logged(one_domain(3, ["duration_s=0.5", "firmware.payload_bytes=40"]))
    world.run(0.5)
    log = as_log(rows)
    np.testing.assert_allclose(log.end - log.start, esb_airtime_s(40, DataRate.R250K))
    with pytest.raises(Exception, match=r"firmware\.payload_bytes"):
        one_domain(3, ["firmware.payload_bytes=61"])
    with pytest.raises(Exception, match=r"firmware\.payload_bytes"):
        one_domain(3, [f"firmware.payload_bytes={PULSE_BYTES - 1}"])
