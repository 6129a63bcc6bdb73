"""The physical media and the per-receiver reference agree outcome for outcome."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import simpy
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from cosim.config.loader import load_config
from cosim.config.models import DataRate, RadioConfig
from cosim.core import world as world_module
from cosim.core.state import Status, SwarmState
from cosim.radio.airtime import frame_times
from cosim.radio.compiled import CompiledMedium
from cosim.radio.medium import Frame
from cosim.radio.outcomes import Outcome
from cosim.radio.reference import PerReceiverMedium, overlaps

D, C, B, L, BUSY, DOWN, S = (int(o) for o in list(Outcome)[:7])


@dataclass(frozen=True)
class Scenario:
    """Everything one comparison run needs; all lists already in the order they are scheduled."""

    positions: list[list[float]]
    radio: RadioConfig
    sends: list[tuple[float, int, int]]  # (t_request, sender, payload bytes), sorted by time (stable)
    changes: list[tuple[float, int, bool]]  # (time, agent, radio up afterwards), sorted by time (stable)
    seed: int


@dataclass
class Run:
    """What one medium produced."""

    frames: list[Frame]
    outcomes: NDArray[np.int8]  # (n_frames, n) by frame index
    report_order: list[int]  # frame indices in listener-call order
    late_reports: int  # listener calls with env.now != frame.t_end
    scheduled: int  # kernel events scheduled in total


def simulate(kind: type, sc: Scenario) -> Run:
    """Drive medium ``kind`` through the scenario with timeout callbacks scheduled from time 0."""
    env = simpy.Environment()
    state = SwarmState.empty(len(sc.positions))
    state.position[:] = sc.positions
    state.status[:] = Status.FLYING
    medium = kind(env, sc.radio, state, np.random.default_rng(sc.seed))
    frames: list[Frame] = []
    reports: list[tuple[float, Frame, NDArray[np.int8]]] = []
    medium.subscribe(lambda f, o: reports.append((env.now, f, o.copy())))

    def send(sender: int, size: int, _event: object = None) -> None:
        if state.radio_up[sender]:  # a down drone does not try to send
            frames.append(medium.transmit(sender, bytes(size)))

    def change(agent: int, up: bool, _event: object = None) -> None:
        state.status[agent] = Status.FLYING if up else Status.FAILED

    for t, sender, size in sc.sends:
        env.timeout(t).callbacks.append(partial(send, sender, size))
    for t, agent, up in sc.changes:
        env.timeout(t).callbacks.append(partial(change, agent, up))
    env.run()
    out = np.full((len(frames), state.n_agents), -1, dtype=np.int8)
    for _, frame, o in reports:
        out[frame.index] = o
    late = sum(now != f.t_end for now, f, _ in reports)
    return Run(frames, out, [f.index for _, f, _ in reports], late, next(env._eid))  # ids handed out so far


def reference(sc: Scenario, fast: Run) -> NDArray[np.int8]:
    """The per-receiver reference's outcomes, after checking that it sent the fast medium's frames."""
    naive = simulate(PerReceiverMedium, sc)
    assert naive.frames == fast.frames and naive.late_reports == 0
    return naive.outcomes


@st.composite
def scenarios(draw: st.DrawFn) -> Scenario:
    """Few agents, some out of range; coarse-grid times with frequent exact ties and touching frames."""
    n = draw(st.integers(2, 8))
    coord = st.integers(0, 120).map(float)
    positions = [[draw(coord), draw(coord), draw(st.integers(0, 3).map(float))] for _ in range(n)]
    radio = RadioConfig(
        data_rate=draw(st.sampled_from(list(DataRate))),
        ramp_up_s=draw(st.sampled_from([0.0, 2.0**-13, 130e-6])),
        path_loss_exponent=3.0,
        loss_probability=draw(st.sampled_from([0.0, 0.0, 0.25, 1.0])),
    )
    grid = draw(st.sampled_from([2.0**-13, 2.0**-11]))
    sends: list[tuple[float, int, int]] = []
    for _ in range(draw(st.integers(1, 24))):
        sender, size = draw(st.integers(0, n - 1)), draw(st.sampled_from([0, 1, 12, 30, 32, 60]))
        how = draw(st.sampled_from(["grid", "grid", "touch_air", "touch_deaf", "overlap_1ns"])) if sends else "grid"
        if how == "grid":
            t = draw(st.integers(0, 24)) * grid
        else:  # relative to an earlier frame's end: exact ties and back-to-back frames
            t_prev, _, size_prev = sends[draw(st.integers(0, len(sends) - 1))]
            end = frame_times(t_prev, size_prev, radio)[1]
            on_air_at_end = end - radio.ramp_up_s
            t = {"touch_air": on_air_at_end, "touch_deaf": end, "overlap_1ns": on_air_at_end - 1e-9}[how]
        sends.append((t, sender, size))
    horizon = max(t for t, _, _ in sends) + 3e-3
    changes = [
        (draw(st.floats(0.0, horizon, allow_nan=False)), draw(st.integers(0, n - 1)), draw(st.booleans()))
        for _ in range(draw(st.integers(0, 4)))
    ]
    # Status changes at exactly a request or an end time would make the answer depend on event order.
    instants = {t for t, _, _ in sends} | {frame_times(t, size, radio)[1] for t, _, size in sends}
    assume(all(t not in instants for t, _, _ in changes))
    sends.sort(key=lambda s: s[0])  # stable: equal times keep their drawn order
    changes.sort(key=lambda c: c[0])
    return Scenario(positions, radio, sends, changes, draw(st.integers(0, 2**32 - 1)))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sc=scenarios())
def test_physical_medium_and_the_per_receiver_reference_agree(sc: Scenario) -> None:
    """CompiledMedium and PerReceiverMedium give identical outcome matrices; both report in (t_end, index) order."""
    fast = simulate(CompiledMedium, sc)
    naive = simulate(PerReceiverMedium, sc)
    assert fast.frames == naive.frames and fast.late_reports == naive.late_reports == 0
    np.testing.assert_array_equal(fast.outcomes, naive.outcomes)
    for run in (fast, naive):
        ends = [(run.frames[i].t_end, i) for i in run.report_order]
        assert ends == sorted(ends)  # end-time order, ties in transmit order


def test_property_scenarios_do_produce_ties_and_touching_frames() -> None:
    """The generator is not vacuous: some drawn scenarios have exact ties and back-to-back frames."""
    seen = {"tie": False, "touch": False, "collided": False}

    @settings(max_examples=200, deadline=None, database=None)
    @given(sc=scenarios())
    def probe(sc: Scenario) -> None:
        run = simulate(PerReceiverMedium, sc)
        ends = [f.t_end for f in run.frames]
        seen["tie"] |= len(set(ends)) < len(ends)
        seen["touch"] |= any(f.t_start == g.t_end for f in run.frames for g in run.frames)
        seen["collided"] |= bool((run.outcomes == C).any())

    probe()
    assert seen == {"tie": True, "touch": True, "collided": True}


@pytest.mark.parametrize("kind", [CompiledMedium, PerReceiverMedium])
def test_hand_case(kind: type) -> None:
    """Three frames at four agents, one far away and one down at the last frame's end, checked by hand."""
    radio = RadioConfig(ramp_up_s=0.0)
    _, end0 = frame_times(0.0, 30, radio)
    sends = [(0.0, 0, 30), (end0 - 1e-9, 1, 30), (1.0, 2, 0)]  # 0 and 1 overlap by 1 ns
    sc = Scenario([[0, 0, 0], [1, 0, 0], [0, 1, 0], [9000, 0, 0]], radio, sends, [(0.5, 1, False)], 0)
    assert simulate(kind, sc).outcomes.tolist() == [[S, BUSY, C, B], [BUSY, S, C, B], [D, DOWN, S, B]]


@pytest.mark.parametrize("kind", [CompiledMedium, PerReceiverMedium])
def test_loss_draws_follow_end_order(kind: type) -> None:
    """Loss vectors are drawn per frame in (t_end, index) order, not in transmit order.

    Two pairs 1 km apart: the long frame of pair (0, 2) ends after the short one of pair (1, 3)
    (each sender is busy sending during the other's frame).
    """
    positions = [[0.0, 0, 0], [1000.0, 0, 0], [1.0, 0, 0], [1001.0, 0, 0]]
    sc = Scenario(positions, RadioConfig(loss_probability=0.5), [(0.0, 0, 60), (1e-4, 1, 0)], [], 3)
    run = simulate(kind, sc)
    assert run.report_order == [1, 0]
    rng = np.random.default_rng(3)
    draws = {f: rng.random(4) for f in run.report_order}
    hears = {0: 2, 1: 3}
    for f, frame in enumerate(run.frames):
        want = [B, B, B, B]  # each sender is deaf during the other's frame, which never reaches it
        want[frame.sender] = S
        want[hears[f]] = L if draws[f][hears[f]] < 0.5 else D
        assert run.outcomes[f].tolist() == want
    assert (draws[0][2] < 0.5) != (draws[1][2] < 0.5)  # the other order would change an outcome


def test_per_receiver_medium_uses_two_events_per_receiver() -> None:
    """The naive design schedules a start and an end event per frame and receiver."""
    sc = Scenario([[0.0, 0, 0]] * 5, RadioConfig(), [(k * 1e-3, k % 5, 10) for k in range(20)], [], 0)
    run = simulate(PerReceiverMedium, sc)
    assert run.scheduled == 20 + 20 * 2 * 4  # driver events + 2 (N - 1) per frame
    assert simulate(CompiledMedium, sc).scheduled == 2 * 20


def test_overlaps_is_strict() -> None:
    """Touching intervals do not overlap; any positive overlap does."""
    assert not overlaps(0.0, 1.0, 1.0, 2.0)
    assert not overlaps(1.0, 2.0, 0.0, 1.0)
    assert overlaps(0.0, 1.0, 1.0 - 1e-9, 2.0)
    assert overlaps(0.0, 2.0, 0.5, 1.0)


def test_lone_agent_gets_its_frames_reported() -> None:
    """With a single agent every medium still reports each frame (SENDER) and draws its loss vector."""
    sc = Scenario([[0.0, 0, 0]], RadioConfig(loss_probability=0.5), [(0.0, 0, 3), (1e-3, 0, 3)], [], 1)
    for kind in (CompiledMedium, PerReceiverMedium):
        run = simulate(kind, sc)
        assert run.outcomes.tolist() == [[S], [S]] and run.late_reports == 0


def test_a_world_run_is_the_same_on_the_per_receiver_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    """n5_quincunx (moving drones, random loss, a failure) on the physical medium or on the per-receiver
    reference, everything else alike: the same frames with the same outcome vectors, bit for bit."""
    cfg = load_config(Path(__file__).parents[1] / "configs" / "n5_quincunx.toml",
                      ["duration_s=6.0", "radio.loss_probability=0.2",
                       'events=[{at_s = 3.0, kind = "fail", drone = "cf2"}]']).config
    runs = []
    for reference_medium in (False, True):
        if reference_medium:
            monkeypatch.setattr(world_module, "make_medium", lambda *args: PerReceiverMedium(*args[:4]))
        world = world_module.World(cfg, 5)
        assert isinstance(world.medium, PerReceiverMedium if reference_medium else CompiledMedium)
        log: list[tuple[int, float, bytes]] = []
        world.medium.subscribe(lambda f, o, log=log: log.append((f.sender, f.t_end, o.tobytes())))
        world.run(cfg.duration_s)
        runs.append(log)
    assert len(runs[0]) > 100 and runs[0] == runs[1]
    codes = {c for _, _, o in runs[0] for c in o}
    assert {D, L, DOWN, S} <= codes
