"""Safe flights: horizons that land a drone without its host, checks in flight, refusals, one-line errors.

The flight tests fly short plans against :class:`FakeCrazyflie` peers through
cflib's UDP driver, in real time; they judge states (where a fake is, what it
heard), with deadlines far above what the steps take, never timings.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cosim.cli import main as cosim_main
from cosim.cli.replay import EXIT_FLIGHT_ABORTED, EXIT_UNSAFE_PLAN
from cosim.hw.horizons import (
    BRAKE_S,
    GROUND_PRESS_M,
    REGION_BYTES,
    REGION_PIECES,
    HorizonSettings,
    check_horizon,
    make_horizons,
)
from cosim.hw.links import one_line
from cosim.hw.monitor import FlightMonitor, Health, preflight_problems
from cosim.hw.plan import read_plan
from cosim.hw.poly import DEGREE, Piece, evaluate, fit_plan, pack_pieces
from cosim.hw.safety import Envelope, check_takeoff
from tests.conftest import CONFIGS
from tests.fake_crazyflie import FakeCrazyflie, Packet
from tests.test_replay import FAST, fakes_for, high_level, quick_args, replay, uris_of

ROOT = Path(__file__).resolve().parents[1]
HORIZONS = ["--mode", "trajectory", "--horizon-s", "4", "--swap-lead-s", "0.5", "--descent-rate-m-s", "1.0"]
"""Four horizons of a 7.6 s plan (take-off 0.4 s + 0.4 s): pieces of 1.52 s, swaps 1.52 s apart."""


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 5 s and a 10 s run of three drones on a circle (plans of 2.6 s and 7.6 s)."""
    out = tmp_path_factory.mktemp("safety_results")
    for name, duration in (("c3", "5"), ("c3_long", "10")):
        assert cosim_main(["run", str(CONFIGS / "n5_quincunx.toml"), "--out", str(out), "--quiet",
                           "--duration", duration, "--set", f"name={name}", "--set", "formation.kind=circle",
                           "--set", "formation.count=3", "--set", "takeoff.landing_s=0.0"]) == 0
    return {name: out / f"{name}.h5" for name in ("c3", "c3_long")}


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    return quick_args(tmp_path_factory.mktemp("envelope"))


def _horizon_plan(plan: Any) -> Any:
    """The horizons that ``HORIZONS`` and ``quick`` make of ``plan`` (from the floor under each start)."""
    settings = HorizonSettings(horizon_s=4.0, swap_lead_s=0.5, descent_rate_m_s=1.0)
    fit = fit_plan(plan, tolerance_m=0.01, min_pieces=settings.min_pieces(plan.duration_s, 0.4), max_pieces=400)
    return make_horizons(fit, settings, plan.start_position * [1.0, 1.0, 0.0], 0.4)


def _state(piece: Piece, t: float) -> np.ndarray:
    """Position and its first three derivatives of ``piece`` at local time ``t``: shape (4, 3)."""
    c = piece.coefficients[:3]
    return np.array([[sum(math.perm(j, d) * c[a, j] * t ** (j - d) for j in range(d, DEGREE + 1))
                      for a in range(3)] for d in range(4)])


# -- horizons (pure) ---------------------------------------------------------------------------


def test_horizons_end_on_the_floor_and_swap_on_the_same_spline(results: dict[str, Path]) -> None:
    plan = read_plan(results["c3_long"])
    settings = HorizonSettings(horizon_s=4.0, swap_lead_s=0.5, descent_rate_m_s=1.0)
    fit = fit_plan(plan, min_pieces=settings.min_pieces(plan.duration_s, 0.4), max_pieces=400)
    ground = plan.start_position * [1.0, 1.0, 0.0]
    hp = make_horizons(fit, settings, ground, 0.4)
    assert len(hp.horizons) == 4 and hp.horizons[-1].end_piece == fit.n_pieces
    for h in hp.horizons:
        assert h.n_pieces <= REGION_PIECES and h.offset + h.n_pieces * 132 <= h.offset + REGION_BYTES
        assert h.descent_s - h.start_s <= settings.horizon_s + 1e-9
        for a, pieces in enumerate(h.pieces):
            end = evaluate(pieces, np.array([1e9]))[0]
            assert end[2] == pytest.approx(-GROUND_PRESS_M, abs=1e-9)  # every horizon ends on the floor
            np.testing.assert_allclose(_state(pieces[-1], pieces[-1].duration_s)[1:], 0.0, atol=1e-9)  # at rest
            # the plan's pieces, untouched, between the take-off (first horizon) and the brake
            head = 2 if h.index == 0 else 0
            assert pack_pieces(pieces[head:head + h.end_piece - h.first_piece]) == \
                pack_pieces(fit.pieces[a][h.first_piece:h.end_piece])
            for p, q in zip(pieces, pieces[1:]):  # every joint continuous up to jerk
                np.testing.assert_allclose(_state(p, p.duration_s), _state(q, 0.0), atol=1e-6)
    climb, move = hp.horizons[0].pieces[1][:2]  # drone 1: from the floor, up, then to its start
    np.testing.assert_allclose(_state(climb, 0.0)[0], ground[1], atol=1e-12)
    np.testing.assert_allclose(evaluate((climb, move), np.array([0.8]))[0], fit.sample(np.zeros(1))[0, 1],
                               atol=1e-9)
    assert climb.duration_s == move.duration_s == 0.4
    for prev, nxt in zip(hp.horizons, hp.horizons[1:]):
        assert prev.trajectory_id != nxt.trajectory_id and prev.offset != nxt.offset  # the other half
        assert nxt.start_s < prev.descent_s and prev.descent_s - nxt.start_s >= settings.swap_lead_s
    assert hp.worst_time_to_ground_s == pytest.approx(hp.horizon_length_s + hp.descent_duration_s)
    top = max(float(fit.sample(np.array([h.descent_s]))[0, :, 2].max()) for h in hp.horizons)
    assert hp.descent_duration_s == pytest.approx(BRAKE_S + (top + GROUND_PRESS_M) / 1.0, abs=0.1)  # at 1 m/s
    assert all(check_horizon(hp, k, Envelope(max_speed_m_s=8.0, max_acceleration_m_s2=80.0)) == []
               for k in range(len(hp.horizons)))
    with pytest.raises(ValueError, match="must be longer than the take-off"):
        HorizonSettings(horizon_s=0.7, swap_lead_s=0.2).min_pieces(7.6, 0.4)
    with pytest.raises(ValueError, match="swap_lead_s .* must be shorter"):
        HorizonSettings(horizon_s=1.0, swap_lead_s=1.0)


def test_a_descent_that_would_cross_another_drone_is_refused(results: dict[str, Path]) -> None:
    plan = read_plan(results["c3_long"])
    settings = HorizonSettings(horizon_s=4.0, swap_lead_s=0.5, descent_rate_m_s=1.0)
    fit = fit_plan(plan, min_pieces=settings.min_pieces(plan.duration_s, 0.4), max_pieces=400)
    hp = make_horizons(fit, settings, plan.start_position * [1.0, 1.0, 0.0], 0.4)
    tight = Envelope(max_speed_m_s=8.0, max_acceleration_m_s2=80.0, min_separation_m=1.5)
    found = check_horizon(hp, 1, tight)
    assert found and all(v.kind == "separation" for v in found)
    assert hp.horizons[1].start_s <= found[0].t_s <= hp.horizons[1].descent_s + hp.descent_duration_s


def test_the_stream_take_off_and_go_to_are_inside_the_separation_check() -> None:
    ground = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    crossing = np.array([[1.0, 0.1, 1.0], [0.0, -0.1, 1.0]])  # the go-tos cross each other
    (v,) = check_takeoff(ground, crossing, 2.5, ("cf1", "cf2"), Envelope())
    assert (v.kind, v.agents) == ("separation", ("cf1", "cf2"))
    # their offset runs straight from (-1, 0) to (1, 0.2): closest 0.2 / |(2, 0.2)| at u = 2 / 4.04 of the go-to
    assert v.value == pytest.approx(0.2 / math.sqrt(4.04)) and v.t_s == pytest.approx(2.5 + 2.5 * 2 / 4.04)
    assert check_takeoff(ground, ground + [0.0, 0.0, 1.0], 2.5, ("cf1", "cf2"), Envelope()) == []  # floor allowed


# -- the monitor and the messages (pure) --------------------------------------------------------


def test_preflight_refusals_and_in_flight_breaches_name_drone_quantity_value_and_time() -> None:
    env = Envelope()
    assert preflight_problems("cf1", Health(4.05, 0, 0x000E), env) == []
    low = preflight_problems("cf1", Health(3.61, 0, 0x000E), env)
    assert low == ["cf1: battery 3.61 V is below the take-off minimum 3.80 V (envelope min_takeoff_battery_v)"]
    assert "charging" in preflight_problems("cf1", Health(4.1, 1, 0x000E), env)[0]
    assert "tumbled" in preflight_problems("cf1", Health(4.1, 0, 0x002E), env)[0]
    assert "cannot fly" in preflight_problems("cf1", Health(4.1, 0, 0x0006), env)[0]  # not allowed to fly
    assert preflight_problems("cf1", Health(4.1, 0, None), env) == []  # old firmware: no supervisor.info
    m = FlightMonitor(("cf1", "cf2"), env, 20.0, sim_start_s=2.0)
    m.on_position(0, 10.0, np.array([2.5, 0.0, 1.0]))
    assert m.breach is None  # not active before the take-off
    m.origin, m.active = 10.0, True
    m.on_position(0, 10.5, np.array([0.0, 0.0, 0.05]))
    assert m.breach is None  # below the floor is allowed outside the plan (take-off, landing)
    m.in_plan = True
    m.on_position(1, 11.0, np.array([0.2, 0.0, 1.0]))
    m.on_position(0, 11.02, np.array([0.0, 0.0, 1.0]))
    assert m.breach == ("cf1-cf2: separation 0.200 m is below the limit 0.300 m by 0.100 m at t=1.02 s "
                        "(sim 3.02 s)")
    m2 = FlightMonitor(("cf1", "cf2"), env, 20.0)
    m2.origin, m2.active = 0.0, True
    m2.on_position(1, 3.0, np.array([1.9, 0.0, 1.0]))
    assert m2.breach is not None
    assert m2.breach.startswith("cf2: x 1.900 m is above the limit 1.800 m by 0.100 m at t=3.00")
    m3 = FlightMonitor(("cf1",), env, 20.0)
    m3.origin, m3.active = 0.0, True
    m3.on_health(0, 2.0, Health(3.25, 0, 0x001E))
    assert m3.breach is not None and "cf1: battery voltage 3.250 V is below the limit 3.300 V" in m3.breach


def test_one_line_keeps_the_whole_message_and_drops_the_traceback() -> None:
    long_path = "/very/long/" + "x" * 300 + "/file.h5"
    text = (f"Error communicating with the Crazyflie\nException:[Errno 111] Connection refused {long_path}\n\n"
            "Traceback (most recent call last):\n  File \"udpdriver.py\", line 290\nOSError: boom\n")
    line = one_line(text)
    assert line == f"Error communicating with the Crazyflie: Exception:[Errno 111] Connection refused {long_path}"
    assert "\n" not in line and "Traceback" not in line


# -- flights against the fakes -----------------------------------------------------------------


def _on_floor_from(fake: FakeCrazyflie) -> float:
    """The first time from which the fake stays on the floor (z below 1 cm) to the end of its track."""
    track = fake.track()
    up = np.flatnonzero(track[:, 3] > 0.01)
    assert up.size, "it never took off"
    assert up[-1] < len(track) - 1, "still in the air at the end"
    return float(track[up[-1] + 1, 0])


def _start_times(fake: FakeCrazyflie) -> list[float]:
    return [p.t for p in high_level(fake, 13)]


@pytest.mark.slow
def test_a_drone_whose_link_drops_flies_its_horizon_and_lands_alone(
        results: dict[str, Path], quick: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["c3_long"])
    dropped: dict[str, float] = {}
    box: list[FakeCrazyflie] = []

    def on_packet(p: Packet) -> None:  # drop the link 0.3 s into horizon 1 (its second start command)
        if p.port == 8 and p.data[:1] == b"\x0d" and p.data[5] == 2 and not dropped:
            dropped["swap"] = p.t
            threading.Timer(0.3, lambda: (dropped.setdefault("t", time.monotonic()), box[0].drop_link())).start()

    with fakes_for(plan, {1: {"on_packet": on_packet}}) as fakes:
        box.append(fakes[1])
        rc = replay(str(results["c3_long"]), *uris_of(fakes), *HORIZONS, *quick)
        time.sleep(0.5)
    assert rc == EXIT_FLIGHT_ABORTED and "t" in dropped
    err = capsys.readouterr().err
    (line,) = [e for e in err.splitlines() if e.startswith("error:")]
    assert "link lost: no packet" in line and f"may still be airborne: cf2 ({fakes[1].uri}): link lost at t=" in line
    hp = _horizon_plan(plan)
    h1 = hp.horizons[1]
    down = h1.descent_s + hp.descent_duration_s
    assert f"it flies horizon 1 on its own and descends, on the floor by t={down:.2f} s" in line
    lost = fakes[1]
    track = lost.track()
    later = track[track[:, 0] > dropped["t"] + 0.5]
    assert later[0, 3] > 0.5  # it did not fall: it flew on without its host
    assert lost.running is not None and lost.running[1] == 2  # still on horizon 1, never swapped again
    end = lost.trajectory_end(2)  # read back from its memory: horizon 1 ends on the floor
    assert end[2] == pytest.approx(-GROUND_PRESS_M, abs=1e-5)
    worst = hp.worst_time_to_ground_s  # one horizon (the first, with its take-off) and a descent
    assert _on_floor_from(lost) < dropped["t"] + worst
    for fake in fakes:  # the others finished the horizon with it and were stopped on the floor
        assert _on_floor_from(fake) < dropped["t"] + worst + 3.0
    for fake in (fakes[0], fakes[2]):
        assert not [t for t in _start_times(fake) if t > dropped["swap"] + 1.6]  # no swap after the loss
        assert high_level(fake, 3)  # stopped
    print(f"\nlink drop at flight t={dropped['t'] - dropped['swap'] + 1.52:.2f} s: on the floor "
          f"{_on_floor_from(lost) - dropped['t']:.2f} s later (bound {worst:.2f} s)")


@pytest.mark.slow
def test_a_killed_host_leaves_every_drone_landing_on_its_own(results: dict[str, Path], quick: list[str]) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["c3_long"])
    with fakes_for(plan) as fakes:
        cmd = [sys.executable, "-m", "cosim.cli", "replay", str(results["c3_long"]), "--uris",
               *(f.uri for f in fakes), *HORIZONS, *quick]
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 90.0
            while not all(len(_start_times(f)) >= 2 for f in fakes):  # horizon 1 swapped in on every drone
                assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.stderr else ""
                time.sleep(0.05)
            time.sleep(0.2)
            killed = time.monotonic()
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
        worst = _horizon_plan(plan).worst_time_to_ground_s
        time.sleep(worst + 1.0)
    for fake in fakes:
        assert fake.running is not None
        tid = fake.running[1]
        assert fake.trajectory_end(tid)[2] == pytest.approx(-GROUND_PRESS_M, abs=1e-5)  # from its memory
        assert _on_floor_from(fake) < killed + worst
        assert not high_level(fake, 8)  # nobody told it to land
    print(f"\nSIGKILL: every drone on the floor {max(_on_floor_from(f) for f in fakes) - killed:.2f} s later "
          f"(bound {worst:.2f} s)")


@pytest.mark.parametrize("knob, message", [
    ({"drift_m_s": (3.0, 0.0, 0.0)}, "envelope breach in flight: cf2: x "),
    ({"battery_v": 3.9, "battery_sag_v": 0.7}, "envelope breach in flight: cf2: battery voltage 3.200 V is below "
                                               "the limit 3.300 V"),
], ids=["drift out of the geofence", "battery low under load"])
@pytest.mark.slow
def test_a_breach_in_flight_lands_every_drone(results: dict[str, Path], quick: list[str], knob: dict[str, Any],
                                              message: str, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["c3"])
    with fakes_for(plan, {1: knob}) as fakes:
        assert replay(str(results["c3"]), *uris_of(fakes), *quick) == EXIT_FLIGHT_ABORTED
    err = capsys.readouterr().err
    (line,) = [e for e in err.splitlines() if e.startswith("error:")]
    assert message in line and " at t=" in line
    starts = [high_level(f, 13)[0].t for f in fakes]
    for fake in fakes:
        land = high_level(fake, 8)
        assert land and land[-1].t > max(starts)  # landed, the drifting one too
        assert high_level(fake, 3)  # and stopped on the floor
        track = fake.track()
        assert np.all(track[track[:, 0] > land[-1].t + 2.0, 3:] == 0.0)  # on the floor, motors off


@pytest.mark.parametrize("knob, message", [
    ({"battery_v": 3.6}, "cf2 ({uri}): battery 3.60 V is below the take-off minimum 3.80 V"),
    ({"pm_state": 1}, "cf2 ({uri}): power state 1 (charging), not on battery"),
    ({"supervisor_faults": 0x20}, "cf2 ({uri}): the supervisor says it cannot fly: supervisor.info 0x002e"),
], ids=["low battery", "on the charger", "tumbled"])
def test_a_drone_that_must_not_fly_is_refused_before_take_off(
        results: dict[str, Path], quick: list[str], knob: dict[str, Any], message: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["c3"])
    faults = knob.pop("supervisor_faults", 0)
    with fakes_for(plan, {1: knob}) as fakes:
        fakes[1].supervisor_faults = faults
        assert replay(str(results["c3"]), *uris_of(fakes), *quick) == EXIT_UNSAFE_PLAN
    err = capsys.readouterr().err
    (line,) = [e for e in err.splitlines() if e.startswith("error:")]
    assert message.format(uri=fakes[1].uri) in line and line.endswith("nothing flew")
    for fake in fakes:  # nothing was started, nothing written to a trajectory memory
        assert not [p for p in fake.packets(8, 0) if p.data[0] in (5, 7, 13)] and not fake.packets(4, 2)


def test_cflib_link_errors_are_one_line(results: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["c3"])
    with fakes_for(plan) as fakes:
        uris = [fakes[0].uri, fakes[1].uri, "udp://127.0.0.1:1"]  # nobody listens on port 1: refused
        rc = replay(str(results["c3"]), "--uris", *uris, "--mode", "stream", *FAST)
    assert rc == EXIT_FLIGHT_ABORTED
    err = capsys.readouterr().err
    assert "Traceback" not in err and "File \"" not in err
    (line,) = [e for e in err.splitlines() if e.startswith("error:")]
    assert "cf3 (udp://127.0.0.1:1)" in line


@pytest.mark.slow
def test_ctrl_c_during_start_up_is_one_line_and_130(results: dict[str, Path]) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["c3"])
    with fakes_for(plan, {i: {"answer": False} for i in range(3)}) as fakes:
        cmd = [sys.executable, "-m", "cosim.cli", "replay", str(results["c3"]), "--uris", *(f.uri for f in fakes),
               "--connect-timeout-s", "60", "--mode", "stream"]
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60.0
        while not all(f.received for f in fakes):  # connecting: every fake heard the handshake
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130
    lines = [e for e in err.splitlines() if e.strip()]
    assert "Traceback" not in err
    assert lines[-1] == "error: interrupted (SIGINT) before take-off; nothing flew"
    assert len([e for e in lines if e.startswith("error:")]) == 1
