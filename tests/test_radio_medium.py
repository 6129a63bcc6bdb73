"""Path loss, and the semantics of the physical and ideal media on hand-built scenarios."""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial

import numpy as np
import pytest
import simpy
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from simpy.events import NORMAL, EventPriority

from cosim.config.models import DataRate, MediumKind, RadioConfig
from cosim.core import jit
from cosim.core.state import Status, SwarmState
from cosim.radio.airtime import frame_times
from cosim.radio.channel import audible, audible_range_m, path_loss_db, received_power_dbm
from cosim.radio.compiled import CompiledMedium
from cosim.radio.factory import make_medium
from cosim.radio.fidelity import FidelityMedium
from cosim.radio.medium import Frame, IdealMedium
from cosim.radio.outcomes import Outcome
from cosim.radio.reference import PerReceiverMedium

D, C, B, L, BUSY, DOWN, S = (int(o) for o in list(Outcome)[:7])  # DELIVERED ... SENDER, by code order
assert (D, C, B, L, BUSY, DOWN, S) == (0, 1, 2, 3, 4, 5, 6)

NEAR = [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 1.0]]
PHYSICAL = {"compiled": CompiledMedium, "interpreted": partial(CompiledMedium, compiled=False),
            "fidelity": FidelityMedium, "reference": PerReceiverMedium}
"""Every hand case runs on the physical medium, compiled and as plain Python, on the fidelity medium
with no option on, and on the per-receiver reference."""


@pytest.fixture(params=list(PHYSICAL.values()), ids=list(PHYSICAL))
def physical(request: pytest.FixtureRequest) -> type:
    """Each physical medium in turn."""
    return request.param  # type: ignore[no-any-return]


class Harness:
    """One environment, one medium, and a log of every listener call."""

    def __init__(self, positions: list[list[float]], radio: RadioConfig, kind: type = CompiledMedium) -> None:
        self.env = simpy.Environment()
        self.state = SwarmState.empty(len(positions))
        self.state.position[:] = positions
        self.state.status[:] = Status.FLYING
        self.medium = kind(self.env, radio, self.state, np.random.default_rng(7))
        self.log: list[tuple[float, Frame, NDArray[np.int8]]] = []
        self.medium.subscribe(lambda f, o: self.log.append((self.env.now, f, o.copy())))
        self.frames: list[Frame] = []

    def at(self, t: float, action: Callable[[], object]) -> None:
        """Run ``action`` at simulated time ``t`` (scheduled from time 0, so exactly at ``t``)."""

        def callback(_event: simpy.Event) -> None:
            action()

        self.env.timeout(t).callbacks.append(callback)

    def send_at(self, t: float, sender: int, n_bytes: int) -> None:
        """Transmit ``n_bytes`` from ``sender`` at time ``t``."""
        self.at(t, lambda: self.frames.append(self.medium.transmit(sender, bytes(n_bytes))))

    def outcomes(self) -> NDArray[np.int8]:
        """Run to the end; outcome matrix (n_frames, n_agents) by frame index."""
        self.env.run()
        out = np.full((len(self.frames), self.state.n_agents), -1, dtype=np.int8)
        for _, frame, o in self.log:
            out[frame.index] = o
        return out


# --- channel ---------------------------------------------------------------------------


def test_received_power_hand_values() -> None:
    """Log-distance power at 5 m (3-4-5 triangle), 10 m, and clamped below d0."""
    radio = RadioConfig(tx_power_dbm=0.0, reference_loss_db=40.05, path_loss_exponent=2.0)
    rx = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 10.0], [0.2, 0.0, 0.0], [0.0, 0.0, 0.0]])
    got = received_power_dbm([0.0, 0.0, 0.0], rx, radio)
    np.testing.assert_allclose(got, [-40.05 - 20 * math.log10(5), -60.05, -40.05, -40.05], rtol=0, atol=1e-12)


def test_received_power_other_parameters() -> None:
    """Exponent 3, d0 = 2 m and +4 dBm: 20 m is one decade past d0, i.e. 30 dB."""
    radio = RadioConfig(tx_power_dbm=4.0, reference_loss_db=45.0, reference_distance_m=2.0, path_loss_exponent=3.0)
    got = received_power_dbm([1.0, 1.0, 1.0], [[21.0, 1.0, 1.0], [2.0, 1.0, 1.0]], radio)
    np.testing.assert_allclose(got, [4.0 - 45.0 - 30.0, 4.0 - 45.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(path_loss_db([20.0], radio), [75.0], rtol=0, atol=1e-12)


def test_received_power_shape_errors() -> None:
    """Wrong shapes and negative distances raise ValueError."""
    radio = RadioConfig()
    with pytest.raises(ValueError, match=r"\(2,\)"):
        received_power_dbm([0.0, 0.0], [[1.0, 0.0, 0.0]], radio)
    with pytest.raises(ValueError, match=r"\(3,\)"):
        received_power_dbm([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], radio)
    with pytest.raises(ValueError, match="-1"):
        path_loss_db([-1.0], radio)


def test_audible_range_is_the_sensitivity_boundary() -> None:
    """Just inside the audible range is audible, just outside is not."""
    radio = RadioConfig(path_loss_exponent=3.0, data_rate=DataRate.R2M)
    r = audible_range_m(radio)
    assert r == pytest.approx(10 ** ((0 - 40.05 + 85) / 30))
    hears = audible([0.0, 0.0, 0.0], [[r * (1 - 1e-9), 0, 0], [r * (1 + 1e-9), 0, 0]], radio)
    assert hears.tolist() == [True, False]
    assert audible_range_m(RadioConfig(tx_power_dbm=-40.0, sensitivity_dbm=-50.0)) == 0.0


# --- collisions and half duplex ---------------------------------------------------------


def test_overlap_by_one_nanosecond_collides(physical: type) -> None:
    """A frame starting 1 ns before the previous one ends collides with it at a third agent."""
    radio = RadioConfig(ramp_up_s=0.0)
    h = Harness(NEAR[:3], radio, physical)
    _, t_end = frame_times(0.0, 30, radio)
    h.send_at(0.0, 0, 30)
    h.send_at(t_end - 1e-9, 1, 30)
    out = h.outcomes()
    assert out.tolist() == [[S, BUSY, C], [BUSY, S, C]]


def test_back_to_back_frames_do_not_collide(physical: type) -> None:
    """A frame starting exactly when the previous one ends is delivered, and so is the previous one."""
    radio = RadioConfig(ramp_up_s=0.0)
    h = Harness(NEAR[:3], radio, physical)
    _, t_end = frame_times(0.0, 30, radio)
    h.send_at(0.0, 0, 30)
    h.send_at(t_end, 1, 30)
    out = h.outcomes()
    assert h.frames[1].t_start == h.frames[0].t_end  # the floats touch exactly
    assert out.tolist() == [[S, D, D], [D, S, D]]


def test_deaf_interval_touching_a_frame_end_is_not_busy(physical: type) -> None:
    """With a ramp, requesting exactly at another frame's end leaves that frame delivered."""
    radio = RadioConfig(ramp_up_s=130e-6)
    h = Harness(NEAR[:3], radio, physical)
    _, t_end = frame_times(0.0, 12, radio)
    h.send_at(0.0, 0, 12)
    h.send_at(t_end, 1, 12)
    assert h.outcomes().tolist() == [[S, D, D], [D, S, D]]


def test_transmitting_receiver_is_busy(physical: type) -> None:
    """Two overlapping frames: each sender is busy for the other's, a third agent sees collisions."""
    h = Harness(NEAR[:3], RadioConfig(ramp_up_s=130e-6), physical)
    h.send_at(0.0, 0, 30)
    h.send_at(50e-6, 1, 30)
    assert h.outcomes().tolist() == [[S, BUSY, C], [BUSY, S, C]]


def test_ramp_up_alone_makes_receiver_busy(physical: type) -> None:
    """A drone ramping up during a frame's airtime misses it; nothing collides on air."""
    radio = RadioConfig(ramp_up_s=130e-6)
    h = Harness(NEAR[:3], radio, physical)
    _, t_end = frame_times(0.0, 30, radio)
    h.send_at(0.0, 0, 30)
    h.send_at(t_end - 65e-6, 1, 30)  # ramp straddles the end; its own airtime starts after it
    out = h.outcomes()
    assert h.frames[1].t_start > h.frames[0].t_end
    assert out.tolist() == [[S, BUSY, D], [D, S, D]]


def test_ramp_before_airtime_makes_receiver_busy(physical: type) -> None:
    """Requesting a frame just before another frame goes on air makes the requester miss it."""
    h = Harness(NEAR[:3], RadioConfig(ramp_up_s=130e-6), physical)
    h.send_at(0.0, 0, 0)  # on air [130, 174.5] us
    h.send_at(100e-6, 1, 0)  # deaf from 100 us, on air [230, 274.5] us
    assert h.outcomes().tolist() == [[S, BUSY, D], [D, S, D]]


def test_same_instant_frames_collide_everywhere(physical: type) -> None:
    """Three drones sending at once: every receiver is busy or collided."""
    h = Harness(NEAR, RadioConfig(), physical)
    for sender in (2, 0, 1):
        h.send_at(1e-3, sender, 10)
    out = h.outcomes()
    assert [f.sender for f in h.frames] == [2, 0, 1]
    assert out.tolist() == [[BUSY, BUSY, S, C], [S, BUSY, BUSY, C], [BUSY, S, BUSY, C]]


# --- sensitivity, status, loss --------------------------------------------------------------


def test_below_sensitivity_far_away_and_inaudible_frames_do_not_collide(physical: type) -> None:
    """A far drone neither hears nor is heard, and its frame does not spoil near receptions."""
    far = [5000.0, 0.0, 1.0]
    h = Harness([*NEAR[:3], far], RadioConfig(), physical)
    h.send_at(0.0, 0, 20)
    h.send_at(10e-6, 3, 20)  # overlaps frame 0 on air, but inaudible near the origin
    assert h.outcomes().tolist() == [[S, D, D, B], [B, B, B, S]]  # below-sensitivity outranks busy


def test_receiver_down_is_evaluated_at_the_end(physical: type) -> None:
    """Failing before the end gives RECEIVER_DOWN; failing and recovering before the end does not."""
    h = Harness(NEAR, RadioConfig(), physical)
    h.send_at(0.0, 0, 60)
    h.at(100e-6, lambda: h.state.status.__setitem__(1, Status.FAILED))
    h.at(100e-6, lambda: h.state.status.__setitem__(2, Status.ABSENT))
    h.at(200e-6, lambda: h.state.status.__setitem__(2, Status.FLYING))
    h.at(1.0, lambda: h.state.status.__setitem__(3, Status.FAILED))  # after the end: no effect
    h.at(150e-6, lambda: h.state.status.__setitem__(0, Status.FAILED))  # the sender stays SENDER
    assert h.outcomes().tolist() == [[S, DOWN, D, D]]


def test_down_sender_cannot_transmit(physical: type) -> None:
    """Transmitting from a failed or absent agent is a ValueError naming it."""
    h = Harness(NEAR[:2], RadioConfig(), physical)
    h.state.status[1] = Status.FAILED
    with pytest.raises(ValueError, match="agent 1"):
        h.medium.transmit(1, b"x")


@pytest.mark.parametrize("kind", [*PHYSICAL.values(), IdealMedium])
def test_bad_transmit_arguments_rejected(kind: type) -> None:
    """Oversized payloads and bad sender indices raise ValueError with the bad value."""
    h = Harness(NEAR[:2], RadioConfig(), kind)
    with pytest.raises(ValueError, match="61"):
        h.medium.transmit(0, bytes(61))
    for bad in (-1, 2, 1.0, True):
        with pytest.raises(ValueError, match=repr(bad)):
            h.medium.transmit(bad, b"")
    assert h.medium.n_frames == 0


def test_sender_index_may_be_numpy_int_and_payload_bytearray(physical: type) -> None:
    """numpy ints and bytes-like payloads are accepted and normalised."""
    h = Harness(NEAR[:2], RadioConfig(), physical)
    frame = h.medium.transmit(np.int64(1), bytearray(b"ab"))
    assert type(frame.sender) is int and frame.payload == b"ab"


def test_loss_probability_one_loses_every_audible_reception(physical: type) -> None:
    """With p = 1 every reception that would be delivered is LOST; other causes keep precedence."""
    far = [5000.0, 0.0, 1.0]
    h = Harness([*NEAR[:3], far], RadioConfig(loss_probability=1.0), physical)
    h.state.status[2] = Status.FAILED
    h.send_at(0.0, 0, 20)
    assert h.outcomes().tolist() == [[S, L, DOWN, B]]


def test_loss_probability_half_is_roughly_half(physical: type) -> None:
    """p = 0.5 over many separated frames loses about half the receptions."""
    h = Harness(NEAR, RadioConfig(loss_probability=0.5), physical)
    for k in range(500):
        h.send_at(k * 1e-2, k % 4, 8)
    out = h.outcomes()
    lost = np.mean(out[out != S] == L)
    assert 0.45 < lost < 0.55
    assert set(np.unique(out).tolist()) == {D, L, S}


def test_more_frames_on_air_than_initial_slots() -> None:
    """Two bursts of 40 frames within 50 us from 20 drones each (some receivers down at the end), then 40
    frames 1 ms apart:
    the physical medium equals the reference past its 16 initial slots."""
    positions = np.random.default_rng(11).uniform(0, 400, (40, 3)).tolist()  # some pairs beyond the 177 m range
    burst = np.random.default_rng(12).uniform(0, 50e-6, 40)
    runs = []
    for kind in (PerReceiverMedium, CompiledMedium):
        h = Harness(positions, RadioConfig(loss_probability=0.3), kind)
        for k in range(40):  # a burst from each half of the swarm, so that the other half listens
            h.send_at(float(burst[k]), k // 2, k % 61)
            h.send_at(0.01 + float(burst[k]), 20 + k // 2, (7 * k) % 61)
            h.send_at(0.02 + 1e-3 * k, k, 8)
        h.at(0.01006, lambda h=h: h.state.status.__setitem__(slice(0, 40, 3), Status.FAILED))
        h.at(0.0195, lambda h=h: h.state.status.__setitem__(slice(None), Status.FLYING))
        runs.append(h.outcomes())
    np.testing.assert_array_equal(runs[1], runs[0])
    assert {D, C, BUSY, B, L, DOWN} <= set(np.unique(runs[0]).tolist())


# --- timing of the listeners and kernel events --------------------------------------------------


def test_listeners_run_at_frame_end_in_end_time_order(physical: type) -> None:
    """Each listener call happens at env.now == t_end, sorted by end time, never earlier."""
    h = Harness(NEAR, RadioConfig(), physical)
    h.send_at(0.0, 0, 60)  # long frame, ends last
    h.send_at(1e-6, 1, 0)  # short frame sent later, ends first
    h.send_at(2e-3, 2, 5)
    h.outcomes()
    assert [f.index for _, f, _ in h.log] == [1, 0, 2]
    for now, frame, _ in h.log:
        assert now == frame.t_end
    ends = [f.t_end for _, f, _ in h.log]
    assert ends == sorted(ends)


def test_listeners_called_in_subscription_order_with_fresh_arrays(physical: type) -> None:
    """Several listeners see each frame in subscription order; arrays are new per frame."""
    h = Harness(NEAR[:2], RadioConfig(), physical)
    calls: list[tuple[str, int, NDArray[np.int8]]] = []
    h.medium.subscribe(lambda f, o: calls.append(("a", f.index, o)))
    h.medium.subscribe(lambda f, o: calls.append(("b", f.index, o)))
    h.send_at(0.0, 0, 1)
    h.send_at(1e-3, 1, 1)
    h.outcomes()
    assert [(name, i) for name, i, _ in calls] == [("a", 0), ("b", 0), ("a", 1), ("b", 1)]
    assert calls[0][2] is calls[1][2] and calls[0][2] is not calls[2][2]
    assert calls[0][2].dtype == np.int8 and calls[0][2].shape == (2,)


def _equal_end_pair(radio: RadioConfig) -> tuple[float, int, float, int]:
    """Two (t_request, size) with different requests whose frames end at the very same float."""
    for small in range(0, 30):
        for big in range(small + 1, 61):
            _, end_big = frame_times(0.0, big, radio)
            t_small = end_big - frame_times(0.0, small, radio)[1]
            if frame_times(t_small, small, radio)[1] == end_big:
                return 0.0, big, t_small, small
    raise AssertionError("no exactly tied pair found")


def test_tie_rule_equal_end_times_resolve_in_transmit_order(physical: type) -> None:
    """Frames ending at the same instant are reported in transmit() call order."""
    radio = RadioConfig(ramp_up_s=0.0, data_rate=DataRate.R1M)
    t_big, big, t_small, small = _equal_end_pair(radio)
    h = Harness(NEAR, radio, physical)
    h.send_at(t_big, 3, big)
    h.send_at(t_small, 1, small)
    h.send_at(2e-3, 2, 4)  # two at the same instant, called in the order 2 then 0
    h.send_at(2e-3, 0, 4)
    h.outcomes()
    assert h.frames[0].t_end == h.frames[1].t_end and h.frames[2].t_end == h.frames[3].t_end
    assert [f.index for _, f, _ in h.log] == [0, 1, 2, 3]
    assert [f.sender for _, f, _ in h.log] == [3, 1, 2, 0]


@pytest.mark.parametrize("kind", [*(k for name, k in PHYSICAL.items() if name != "reference"), IdealMedium])
def test_exactly_two_kernel_events_per_transmission(kind: type) -> None:
    """The caller's event plus one end event: transmit() schedules exactly one event."""
    h = Harness(NEAR, RadioConfig(), kind)
    scheduled: list[float] = []
    schedule = h.env.schedule

    def counting(event: simpy.Event, priority: EventPriority = NORMAL, delay: float = 0) -> None:
        scheduled.append(h.env.now + delay)
        schedule(event, priority, delay)

    h.env.schedule = counting  # type: ignore[method-assign]
    rng = np.random.default_rng(3)
    times = np.sort(rng.uniform(0, 0.05, 200))
    for k, t in enumerate(times):
        h.send_at(float(t), k % 4, int(rng.integers(0, 61)))
    assert len(scheduled) == 200  # the drivers' events
    h.outcomes()
    assert len(scheduled) == 2 * 200 == 2 * h.medium.n_frames
    assert h.medium.n_ended == 200


# --- position cache, ideal medium, factory --------------------------------------------------------


def test_moving_an_agent_updates_audibility_after_version_bump(physical: type) -> None:
    """Rows are cached while state.version is unchanged and recomputed after it changes."""
    h = Harness(NEAR[:3], RadioConfig(), physical)
    h.send_at(0.0, 0, 1)
    h.send_at(0.01, 0, 1)

    def move() -> None:
        h.state.position[2] = [9000.0, 0.0, 1.0]
        h.state.version += 1

    h.at(0.015, move)
    h.send_at(0.02, 0, 1)
    h.send_at(0.03, 2, 1)
    assert h.outcomes().tolist() == [[S, D, D], [S, D, D], [S, D, B], [B, B, S]]
    if not isinstance(h.medium, PerReceiverMedium):  # the fidelity medium caches rows, the plain one never
        assert h.medium.n_row_updates == (3 if isinstance(h.medium, FidelityMedium) else 4)


@settings(max_examples=60, deadline=None)
@given(
    coords=st.lists(st.tuples(*[st.integers(-300, 300)] * 3), min_size=2, max_size=9),
    exponent=st.sampled_from([2.0, 2.7, 3.0, 4.0]),
    rate=st.sampled_from(list(DataRate)),
)
def test_medium_audibility_matches_channel(coords: list[tuple[int, int, int]], exponent: float, rate: DataRate) -> None:
    """Every frame is BELOW_SENSITIVITY exactly where channel.audible and the dBm test say so."""
    radio = RadioConfig(path_loss_exponent=exponent, data_rate=rate)
    positions = [[float(c) for c in xyz] for xyz in coords]
    runs = []
    for kind in PHYSICAL.values():
        h = Harness(positions, radio, kind)
        for k in range(len(positions)):
            h.send_at(k * 0.01, k, 4)
        runs.append(h.outcomes())
    out = runs[0]
    pos = np.array(positions)
    for other in runs[1:]:
        np.testing.assert_array_equal(other, out)
    for k in range(len(positions)):
        hears = audible(pos[k], pos, radio)
        by_power = received_power_dbm(pos[k], pos, radio) >= radio.effective_sensitivity_dbm
        np.testing.assert_array_equal(hears, by_power)
        expect = np.where(hears, D, B)
        expect[k] = S
        np.testing.assert_array_equal(out[k], expect)


def test_nothing_audible_when_the_link_budget_is_negative(physical: type) -> None:
    """If even P_tx - PL0 is below sensitivity, co-located agents do not hear each other."""
    radio = RadioConfig(tx_power_dbm=-40.0, sensitivity_dbm=-60.0)
    h = Harness([[0.0, 0.0, 0.0]] * 3, radio, physical)
    h.send_at(0.0, 1, 0)
    assert h.outcomes().tolist() == [[B, S, B]]


def test_ideal_medium_is_instant_and_lossless() -> None:
    """Ideal: zero-length frames reported at t_request, DELIVERED even far away and together."""
    far = [5000.0, 0.0, 1.0]
    h = Harness([*NEAR[:3], far], RadioConfig(loss_probability=1.0), IdealMedium)
    h.state.status[2] = Status.FAILED
    h.send_at(0.5, 0, 60)
    h.send_at(0.5, 3, 60)
    out = h.outcomes()
    assert out.tolist() == [[S, D, DOWN, D], [D, D, DOWN, S]]
    for now, frame, _ in h.log:
        assert now == frame.t_request == frame.t_start == frame.t_end == 0.5


def test_make_medium_follows_config() -> None:
    """make_medium picks the medium class from radio.medium, and says which code ran."""
    env, state, rng = simpy.Environment(), SwarmState.empty(2), np.random.default_rng(0)
    assert isinstance(make_medium(env, RadioConfig(medium=MediumKind.IDEAL), state, rng), IdealMedium)
    plain = make_medium(env, RadioConfig(), state, rng, compiled=False)
    assert type(plain) is CompiledMedium and plain.attrs() == {"medium_code": "interpreted (python)"}
    if jit.AVAILABLE:
        for compiled in (None, True):
            medium = make_medium(env, RadioConfig(), state, rng, compiled=compiled)
            assert type(medium) is CompiledMedium and medium.attrs() == {"medium_code": "compiled (numba)"}
    else:
        with pytest.raises(ValueError, match="numba"):
            make_medium(env, RadioConfig(), state, rng, compiled=True)
