"""``cosim replay``: the plan, the envelope, the Poly4D fit, and flights against loopback Crazyflies.

The flight tests go through cflib's own UDP driver to :class:`FakeCrazyflie`
peers on 127.0.0.1 and decode what the fakes received. A test that hangs
ends the run after HANG_S with every thread's stack (faulthandler); the
adapter's own deadlines are shortened where the test needs it.
"""

from __future__ import annotations

import argparse
import faulthandler
import itertools
import math
import os
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from cosim.cli import main as cosim_main
from cosim.cli.replay import EXIT_FLIGHT_ABORTED, EXIT_NO_CFLIB, EXIT_UNSAFE_PLAN, add_commands
from cosim.core.state import Status
from cosim.hw.plan import FlightPlan, PlanError, make_plan, read_plan
from cosim.hw.poly import MAX_PIECES, PIECE_BYTES, TRAJECTORY_MEMORY_BYTES, fit_plan, pack_pieces
from cosim.hw.replay import SCHEDULE_MESSAGE, schedule_message, stream_setpoints
from cosim.hw.safety import Envelope, check_plan, load_envelope
from cosim.io.results import open_dataset
from tests.conftest import CONFIGS
from tests.fake_crazyflie import FakeCrazyflie, Packet

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--takeoff-s", "0.4", "--land-s", "0.4", "--connect-timeout-s", "3"]
STREAM = ["--mode", "stream", *FAST]
HANG_S = 120.0


# -- fixtures and helpers -------------------------------------------------------------------


@pytest.fixture(autouse=True)
def _hang_guard() -> Iterator[None]:
    """A test that hangs dumps every thread's stack and ends the run instead of blocking CI."""
    faulthandler.dump_traceback_later(HANG_S, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Simulated results: the full n5_quincunx run, a 60 s and a 6 s one, and a 5 s run of 3 drones on a circle.

    The full 90 s run moves too much for 31 Poly4D pieces at 1 cm (trajectory
    mode refuses it and names --mode stream); the 60 s one fits.
    """
    out = tmp_path_factory.mktemp("replay_results")
    runs = {
        "n5": ["--set", "name=n5"],
        "n5_60": ["--duration", "60", "--set", "name=n5_60"],
        "n5_short": ["--duration", "6", "--set", "name=n5_short", "--set", "takeoff.landing_s=0.0"],
        "c3": ["--duration", "5", "--set", "name=c3", "--set", "formation.kind=circle",
               "--set", "formation.count=3", "--set", "takeoff.landing_s=0.0"],
    }
    for extra in runs.values():
        assert cosim_main(["run", str(CONFIGS / "n5_quincunx.toml"), "--out", str(out), "--quiet", *extra]) == 0
    return {name: out / f"{name}.h5" for name in runs}


def quick_args(directory: Path) -> list[str]:
    """``FAST`` and an ``--envelope`` for its short take-offs: a 0.4 s climb to 1.1 m peaks at 6 m/s, 51 m/s^2."""
    path = directory / "quick.toml"
    path.write_text("max_speed_m_s = 8.0\nmax_acceleration_m_s2 = 80.0\n")
    return ["--envelope", str(path), *FAST]


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    return quick_args(tmp_path_factory.mktemp("envelope"))


def replay(*argv: str) -> int:
    """``cosim replay ARGV`` in-process (the subcommand as cosim.cli registers it)."""
    parser = argparse.ArgumentParser(prog="cosim")
    add_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["replay", *argv])
    return int(args.handler(args, ["cosim", "replay", *argv]))


@contextmanager
def fakes_for(plan: FlightPlan, knobs: dict[int, dict[str, Any]] | None = None) -> Iterator[list[FakeCrazyflie]]:
    """One fake per plan drone, standing under its start; ``knobs[i]`` are extra arguments of fake i."""
    with ExitStack() as stack:
        yield [stack.enter_context(FakeCrazyflie(_free_port(19850 + i),
                                                 **{"position": (p[0], p[1], 0.0), **(knobs or {}).get(i, {})}))
               for i, p in enumerate(plan.start_position)]


def _free_port(preferred: int) -> int:
    """The CrazySim-style port if it is free (other test runs may hold it), else any free port."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", preferred))
        except OSError:
            return 0
    return preferred


def uris_of(fakes: list[FakeCrazyflie]) -> list[str]:
    return ["--uris", *(f.uri for f in fakes)]


def setpoints(fake: FakeCrazyflie) -> tuple[np.ndarray, np.ndarray]:
    """Arrival times (s) and positions (m) of the position setpoints (port 7 channel 0, type 7)."""
    packets = [p for p in fake.packets(7, 0) if p.data[0] == 7]
    return (np.array([p.t for p in packets]),
            np.array([struct.unpack("<ffff", p.data[1:17])[:3] for p in packets]).reshape(-1, 3))


def high_level(fake: FakeCrazyflie, command: int) -> list[Packet]:
    return [p for p in fake.packets(8, 0) if p.data[0] == command]


def close_time(fake: FakeCrazyflie) -> float:
    """Arrival of the zero setpoint that ``Crazyflie.close_link`` sends (legacy commander, port 3)."""
    closing = fake.packets(3)
    assert closing and closing[-1].data == bytes(14), "the link was not closed through close_link"
    return closing[-1].t


def assert_landed_before_close(fakes: list[FakeCrazyflie]) -> None:
    for fake in fakes:
        lands, stops = high_level(fake, 8), high_level(fake, 3)
        assert lands and stops, f"{fake.uri}: no land / stop command"
        assert lands[-1].t < stops[-1].t < close_time(fake)
        assert struct.unpack("<BBff?f", lands[-1].data)[1:3] == (0, 0.0)  # all groups, to the ground


# -- the plan and the envelope (pure) --------------------------------------------------------


def test_plan_starts_after_the_simulated_takeoff(results: dict[str, Path]) -> None:
    ds = open_dataset(results["n5_short"])
    plan = read_plan(results["n5_short"])
    k0 = int(np.searchsorted(ds["time"].values, plan.sim_start_s))
    assert plan.agent_ids == ("cf1", "cf2", "cf3", "cf4", "cf5") and plan.excluded == ()
    assert np.all(ds["position"].values[k0 - 1, :, 2] < plan.position[0, :, 2])  # still climbing before
    np.testing.assert_array_equal(plan.position, ds["position"].values[k0:])
    np.testing.assert_allclose(plan.time_s, ds["time"].values[k0:] - plan.sim_start_s)
    slow = read_plan(results["n5_short"], time_scale=2.0, start_s=3.0)
    assert slow.sim_start_s == pytest.approx(3.0) and slow.duration_s == pytest.approx(2 * (5.95 - 3.0))
    assert slow.schedule.coupling_k == 0.05 and np.all(slow.schedule.tx_offset_s <= slow.schedule.tx_period_s)
    for bad, match in (({"time_scale": 0.0}, "time_scale .* got 0.0"), ({"start_s": 99.0}, "start_s .* got 99.0")):
        with pytest.raises(ValueError, match=match):
            read_plan(results["n5_short"], **bad)  # type: ignore[arg-type]


def test_plan_ends_where_the_simulated_landing_starts(results: dict[str, Path]) -> None:
    """The main experiment lands in its last 3 s; replay lands the drones itself, so the plan stops there."""
    plan = read_plan(results["n5"])
    with h5py.File(results["n5"]) as f:
        run_s, landing_start_s = float(f.attrs["duration_s"]), float(f.attrs["landing_start_s"])
    assert landing_start_s == pytest.approx(run_s - 3.0)
    assert plan.sim_start_s + plan.duration_s == pytest.approx(landing_start_s, abs=0.051)
    assert plan.position[-1, :, 2].min() > 0.9


def test_stopped_drones_hover_and_absent_ones_are_not_flown() -> None:
    t = np.arange(5) * 0.5
    pos = np.zeros((5, 3, 3))
    pos[:, :, 0] = [0.0, 1.0, 2.0]
    pos[:, :, 2] = 1.0
    pos[:, 1, 1] = np.arange(5) * 0.1  # cf2 moves, then fails at t=1.5 and falls
    pos[3:, 1, 2] = 0.0
    status = np.full((5, 3), Status.FLYING, dtype=np.int8)
    status[3:, 1] = Status.FAILED
    status[:2, 2] = Status.ABSENT  # cf3 joins later: not flown
    plan = make_plan("x.h5", ["cf1", "cf2", "cf3"], t, pos, status, start_s=0.0)
    assert plan.agent_ids == ("cf1", "cf2") and plan.excluded == ("cf3",)
    np.testing.assert_allclose(plan.position[3:, 1], [[1.0, 0.2, 1.0]] * 2)  # held at its last flying sample
    with pytest.raises(PlanError, match="no sample where every flying drone is above 0.2 m"):
        make_plan("x.h5", ["cf1", "cf2", "cf3"], t, pos * [1, 1, 0], status)  # never airborne


def _plan(position: np.ndarray, dt: float = 0.1) -> FlightPlan:
    n = position.shape[0]
    status = np.full(position.shape[:2], Status.FLYING, dtype=np.int8)
    return make_plan("synthetic.h5", [f"d{i}" for i in range(position.shape[1])], np.arange(n) * dt, position,
                     status, start_s=0.0)


def test_every_kind_of_breach_is_reported_with_drone_time_and_excess() -> None:
    n = 31
    pos = np.zeros((n, 3, 3))
    pos[..., 2] = 1.0
    pos[:, 0, 0] = -1.0
    pos[:, 1, 0] = 1.0
    pos[20, 0, 0] = 2.05  # d0 jumps out of the box at t=2.0 s: geofence, speed, acceleration
    pos[:, 2, 1] = 1.0
    pos[10, 2, :] = [0.5, -0.5, 1.0]  # d2 swaps sides across d1 between samples: 9 cm apart mid-way
    pos[11, 2, :] = [1.5, 0.5, 1.0]
    plan = _plan(pos)
    found = {(v.kind, v.agents): v for v in check_plan(plan, Envelope(max_duration_s=2.0))}
    geo = found[("geofence", ("d0",))]
    assert (geo.quantity, geo.t_s, geo.excess) == ("x", pytest.approx(2.0), pytest.approx(0.25))
    assert "d0: x 2.050 m is above the limit 1.800 m by 0.250 m at t=2.00 s" in str(geo)
    assert found[("speed", ("d0",))].value == pytest.approx(30.5)
    assert ("acceleration", ("d0",)) in found
    sep = found[("separation", ("d1", "d2"))]
    assert 1.0 < sep.t_s < 1.1 and sep.value < 0.3  # between the samples, where no sample is close
    dur = found[("duration", ())]
    assert dur.excess == pytest.approx(1.0)
    assert str(dur) == "plan: duration 3.000 s is above the limit 2.000 s by 1.000 s"
    assert check_plan(_plan(pos[:10]), Envelope()) == []


def test_envelope_file(tmp_path: Path) -> None:
    assert load_envelope(CONFIGS / "envelope_lab.toml") == Envelope()  # the shipped file is the default
    good = tmp_path / "lab.toml"
    good.write_text("geofence_min_m = [-1, -1, 0.3]\nmax_speed_m_s = 0.5\n")
    env = load_envelope(good)
    assert env.geofence_min_m == (-1, -1, 0.3) and env.max_speed_m_s == 0.5 and env.min_separation_m == 0.3
    for text, match in (("max_sped_m_s = 1", "unknown envelope keys \\['max_sped_m_s'\\]"),
                        ("min_separation_m = -1", "min_separation_m must be .* got -1"),
                        ("geofence_max_m = [1, 1]", "geofence_max_m must be a list")):
        good.write_text(text)
        with pytest.raises(ValueError, match=match):
            load_envelope(good)


# -- Poly4D ------------------------------------------------------------------------------------


def test_poly4d_fit_fits_the_memory_and_reports_its_error(results: dict[str, Path]) -> None:
    plan = read_plan(results["n5_60"])
    fit = fit_plan(plan)
    assert fit.n_pieces <= MAX_PIECES == 31 and fit.n_bytes == fit.n_pieces * PIECE_BYTES <= TRAJECTORY_MEMORY_BYTES
    assert np.all(fit.max_error_m <= 0.01)
    error = np.linalg.norm(fit.sample(plan.time_s) - plan.position, axis=2)
    np.testing.assert_allclose(error.max(axis=0), fit.max_error_m, rtol=1e-6)
    loose = fit_plan(plan, tolerance_m=0.05)
    assert loose.n_pieces < fit.n_pieces and np.all(loose.max_error_m <= 0.05)
    tight = fit_plan(plan, tolerance_m=1e-4)  # cannot be met: the best fit the memory allows, error reported
    assert tight.n_pieces <= MAX_PIECES and np.all(tight.max_error_m > 1e-4)
    # position, velocity, acceleration and jerk are continuous across every piece boundary
    pieces = fit.pieces[0]
    for a, b in itertools.pairwise(pieces):
        T = a.duration_s
        for d in range(4):
            end = sum(math.perm(j, d) * a.coefficients[:3, j] * T ** (j - d) for j in range(d, 8))
            np.testing.assert_allclose(end, math.factorial(d) * b.coefficients[:3, d], atol=1e-6 * 10**d)
    print(f"\nn5_quincunx Poly4D fit: {fit.n_pieces} pieces, {fit.n_bytes} bytes/drone, "
          f"max error {1000 * fit.max_error_m.max():.2f} mm, rms {1000 * fit.rms_error_m.max():.2f} mm")


def test_pieces_pack_like_cflib(results: dict[str, Path]) -> None:
    pytest.importorskip("cflib")
    from cflib.crazyflie.mem.trajectory_memory import Poly4D

    fit = fit_plan(read_plan(results["n5"]))
    for piece in fit.pieces[2]:
        ref = Poly4D(piece.duration_s, *(Poly4D.Poly([float(c) for c in row]) for row in piece.coefficients))
        assert piece.pack() == bytes(ref.pack())
    assert len(pack_pieces(fit.pieces[2])) == fit.n_bytes


def test_schedule_message_layout(results: dict[str, Path]) -> None:
    plan = read_plan(results["n5_short"])
    raw = schedule_message(plan, 3)
    assert len(raw) == SCHEDULE_MESSAGE.size == 28  # a CRTP payload holds 30
    kind, version, agent, n, period, offset, freq, phase, k, scale = struct.unpack("<BBBB6f", raw)
    assert (kind, version, agent, n) == (1, 1, 3, 5)
    s = plan.schedule
    np.testing.assert_allclose([period, offset, freq, phase, k, scale],
                               [s.tx_period_s[3], s.tx_offset_s[3], 1.0, s.phase_rad[3], 0.05, 1.0], rtol=1e-6)


# -- the command line without hardware -------------------------------------------------------


def test_dry_run_prints_the_plan_without_importing_cflib(results: dict[str, Path]) -> None:
    code = (
        "import argparse, sys\n"
        "from cosim.cli.replay import add_commands\n"
        "parser = argparse.ArgumentParser()\n"
        "add_commands(parser.add_subparsers(dest='command'))\n"
        f"args = parser.parse_args(['replay', {str(results['n5_60'])!r}, '--dry-run', '--mode', 'trajectory'])\n"
        "rc = args.handler(args, [])\n"
        "assert 'cflib' not in sys.modules, 'cflib was imported'\n"
        "sys.exit(rc)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], check=False, cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert "5 drone(s)" in done.stdout and "Poly4D piece(s)" in done.stdout and "not connecting" in done.stdout


def test_unsafe_plan_is_refused_before_any_packet(results: dict[str, Path], tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    tight = tmp_path / "tight.toml"
    tight.write_text("min_separation_m = 0.9\nmax_speed_m_s = 0.1\n")
    plan = read_plan(results["n5_short"])
    with fakes_for(plan) as fakes:
        assert replay(str(results["n5_short"]), *uris_of(fakes), "--envelope", str(tight)) == EXIT_UNSAFE_PLAN
        time.sleep(0.1)
        assert all(f.received == [] for f in fakes)
    err = capsys.readouterr().err
    assert "unsafe: cf1-cf5: separation" in err and "unsafe: cf1: speed" in err and "nothing was sent" in err


def test_usage_errors(results: dict[str, Path], tmp_path: Path) -> None:
    short = str(results["n5_short"])
    uri_map = tmp_path / "uris.toml"
    uri_map.write_text('cf1 = "udp://127.0.0.1:1"\ncf9 = "udp://127.0.0.1:2"\n')
    assert replay(short) == 2  # no URIs and no --dry-run
    assert replay(short, "--uris", "udp://127.0.0.1:1") == 2  # 1 URI for 5 drones
    assert replay(short, "--uris-file", str(uri_map)) == 2  # cf9 is not in the plan
    assert replay(short, "--dry-run", "--rate-hz", "5") == 2  # below the watchdog's needs
    assert replay(short, "--dry-run", "--time-scale", "0") == 2
    assert replay(short, "--dry-run", "--start-s", "99") == 2
    assert replay(str(tmp_path / "missing.h5"), "--dry-run") == 5


def test_missing_cflib_names_the_extra(results: dict[str, Path], monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "cflib", None)  # import cflib now raises ImportError
    monkeypatch.setitem(sys.modules, "cflib.crtp", None)
    assert replay(str(results["n5_short"]), "--uris", *[f"udp://127.0.0.1:{9 + i}" for i in range(5)]) == EXIT_NO_CFLIB
    assert "pip install 'cosim[hw]'" in capsys.readouterr().err


# -- flights against loopback Crazyflies (cflib's UDP driver) ----------------------------------



@pytest.mark.slow
def test_stream_flight_of_five_drones_matches_the_schedule(results: dict[str, Path], tmp_path: Path) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["n5_short"])
    log = tmp_path / "flight.h5"
    with fakes_for(plan) as fakes:
        started = time.monotonic()
        rc = replay(str(results["n5_short"]), *uris_of(fakes), "--log", str(log), "--rate-hz", "20", *STREAM)
        elapsed = time.monotonic() - started
    assert rc == 0
    assert elapsed < plan.duration_s + 15.0  # connect, settle, take off, land, close: ~4 s unloaded
    ticks, table = stream_setpoints(plan, 20.0)
    worst_gap = 0.0
    for i, fake in enumerate(fakes):
        t, pos = setpoints(fake)
        # every setpoint is a tick of the schedule, in order (a tick more than a period late is dropped, not sent)
        k = [int(np.argmin(np.linalg.norm(table[:, i] - p, axis=1))) for p in pos]
        assert np.all(np.diff(k) > 0) and k[0] == 0 and k[-1] == ticks.size - 1
        np.testing.assert_allclose(pos, table[k, i], atol=1e-3)
        np.testing.assert_allclose(t - t[0], ticks[k], atol=0.1)  # timing, against the first setpoint
        gaps = np.diff(t)
        worst_gap = max(worst_gap, float(gaps.max()))
        assert gaps.max() < 0.2 and abs(gaps.mean() - 0.05) < 0.005  # inside the 500 ms watchdog
        # command order: take off, go to the start, stream, hand back, land, stop, close
        takeoff, goto, stop_notice = high_level(fake, 7)[-1], high_level(fake, 12)[-1], fake.packets(7, 1)[-1]
        assert takeoff.t < goto.t < t[0] and t[-1] < stop_notice.t < high_level(fake, 8)[-1].t
        assert stop_notice.data == bytes(5)  # notify_setpoint_stop: <BI 0, 0
        np.testing.assert_allclose(struct.unpack("<BBff?f", takeoff.data)[2], plan.start_position[i, 2], atol=1e-6)
        np.testing.assert_allclose(struct.unpack("<BBBBfffff", goto.data)[4:7], plan.start_position[i], atol=1e-6)
        assert all(p.data[1] == 0 for p in fake.packets(8, 0))  # group mask: all groups
        assert not fake.packets(13, 2)  # no app-channel schedule unless asked for
    assert_landed_before_close(fakes)
    ds = open_dataset(log)
    assert ds.sizes["agent"] == 5 and ds.attrs["model"] == "flight" and ds.attrs["replay_mode"] == "stream"
    flying = ds["status"].values == Status.FLYING
    assert flying.any() and not flying[-1].any()  # landed by the end of the log
    # while setpoints stream: the log's rows in the last two setpoint periods can come after the hand-back to
    # the high-level commander (measured: rows before it lag <= 0.031 m, the very last one up to 0.115 m)
    streaming_until = plan.sim_start_s + plan.duration_s - 2 / 20.0
    window = (ds["time"].values > plan.sim_start_s + 1.0) & (ds["time"].values < streaming_until)
    lag = np.linalg.norm(ds["position"].values[window] - plan.sample(ds["time"].values[window] - plan.sim_start_s),
                         axis=2)
    assert np.nanmax(lag) < 0.1  # the fakes followed the setpoints
    assert cosim_main(["summary", str(log)]) == 0
    print(f"\nstream: max setpoint interval {1000 * worst_gap:.1f} ms over 5 fakes; flight {elapsed:.1f} s")


@pytest.mark.slow
def test_trajectory_flight_uploads_the_pieces_and_starts_together(results: dict[str, Path], quick: list[str]) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["c3"])
    # 0.1 mm so that the short plan needs several pieces (at 1 mm one piece fits it)
    fit = fit_plan(plan, tolerance_m=1e-4)
    assert fit.n_pieces > 1
    # an older firmware (v1 start_trajectory), and a slow one (every reply 3 ms late)
    with fakes_for(plan, {2: {"protocol_version": 7}, 1: {"reply_delay_s": 0.003}}) as fakes:
        rc = replay(str(results["c3"]), *uris_of(fakes), "--mode", "trajectory", "--fit-tolerance-m", "1e-4",
                    "--push-schedule", *quick)
    assert rc == 0
    starts = []
    for i, fake in enumerate(fakes):
        (define,) = high_level(fake, 6)  # one horizon: climb, move to the start, the plan, brake, descent
        _, tid, _, _, offset, n = struct.unpack("<BBBBIB", define.data)
        assert (tid, offset, n) == (1, 0, fit.n_pieces + 4)
        image = pack_pieces(fit.pieces[i])  # the plan's pieces, byte for byte, after the climb and the move
        assert bytes(fake.memory[2 * PIECE_BYTES:2 * PIECE_BYTES + len(image)]) == image
        assert sum(p.data[5] for p in fake.packets(4, 1)) == n * PIECE_BYTES  # the whole upload read back
        end = fake.trajectory_end(1)
        np.testing.assert_allclose(end[2], -0.05, atol=1e-5)  # it ends pressed onto the floor (float32)
        old = i == 2
        (start,) = high_level(fake, 5 if old else 13)
        assert start.data[4 if old else 5] == 1  # trajectory id 1
        starts.append(start.t)
        assert not high_level(fake, 7) and not high_level(fake, 12)  # the take-off is in the trajectory
        app = fake.packets(13, 2)
        assert [len(p.data) for p in app] == [28, 2] and app[0].data[2] == i
        assert app[0].t < start.t < app[1].t  # schedule before, start message at the plan start
        assert start.t + 0.8 + plan.duration_s - 0.05 < high_level(fake, 8)[-1].t  # landed after the plan
        assert not setpoints(fake)[0].size
        track = fake.track()
        flown = (track[:, 0] > start.t + 0.8 + 0.3) & (track[:, 0] < start.t + 0.8 + plan.duration_s - 0.3)
        lag = np.linalg.norm(track[flown, 1:4] - fit.sample(track[flown, 0] - start.t - 0.8)[:, i], axis=1)
        assert lag.max() < 0.05  # it flew the plan (the fake lags 0.1 s behind its setpoint)
    assert max(starts) - min(starts) < 0.05
    assert_landed_before_close(fakes)


@pytest.mark.slow
def test_ctrl_c_mid_flight_lands_every_drone(results: dict[str, Path]) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["c3"])
    sent: dict[str, float] = {}

    def on_packet(p: Packet) -> None:
        if p.port == 7 and p.data[:1] == b"\x07" and "t" not in sent:
            sent["n"] = sent.get("n", 0) + 1
            if sent["n"] == 10:
                sent["t"] = time.monotonic()
                os.kill(os.getpid(), signal.SIGINT)

    with fakes_for(plan, {0: {"on_packet": on_packet}}) as fakes:
        assert replay(str(results["c3"]), *uris_of(fakes), *STREAM) == 130
    landed = []
    for fake in fakes:
        t, _ = setpoints(fake)
        land = high_level(fake, 8)[-1]
        assert t[-1] < land.t and land.t - sent["t"] < 0.5
        landed.append(land.t - sent["t"])
    assert_landed_before_close(fakes)
    closed = max(close_time(f) for f in fakes) - sent["t"]
    assert closed < 0.4 + 0.5 + 4.0  # landing, margin, close
    print(f"\nCtrl-C: every land command {1000 * max(landed):.0f} ms after SIGINT, links closed after {closed:.2f} s")


@pytest.mark.slow
def test_a_drone_that_stops_answering_lands_them_all(results: dict[str, Path], tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["c3"])
    muted: dict[str, float] = {}
    box: list[FakeCrazyflie] = []

    def on_packet(p: Packet) -> None:
        if p.port == 7 and p.data[:1] == b"\x07" and not muted:
            muted["t"] = time.monotonic()
            box[0].mute()

    log = tmp_path / "lost.h5"
    with fakes_for(plan, {1: {"on_packet": on_packet}}) as fakes:
        box.append(fakes[1])
        assert replay(str(results["c3"]), *uris_of(fakes), "--log", str(log), *STREAM) == EXIT_FLIGHT_ABORTED
    err = capsys.readouterr().err
    assert "cf2" in err.split("link lost")[0].splitlines()[-1]
    (line,) = [e for e in err.splitlines() if e.startswith("error:")]
    assert f"may still be airborne: cf2 ({fakes[1].uri}): link lost at t=" in line and "it falls" in line
    for fake in fakes:  # the muted one too: it still hears, it only stopped answering
        land = high_level(fake, 8)[-1]
        assert 0.9 < land.t - muted["t"] < 2.0  # the 1 s link timeout, then land at once
    assert_landed_before_close(fakes)
    assert log.exists() and not log.with_name(log.name + ".part").exists()
    with h5py.File(log) as f:  # a readable flight log, marked aborted, on the flight clock
        assert f.attrs["status"] == "aborted" and "link lost" in f.attrs["error_message"]
    ds = open_dataset(log)
    assert ds["time"].values[0] < plan.sim_start_s < ds["time"].values[-1] < plan.sim_start_s + plan.duration_s
    assert cosim_main(["summary", str(log)]) == 0
    assert "ABORTED flight: flight aborted: cf2" in capsys.readouterr().out


@pytest.mark.slow
def test_a_drone_that_never_answers_times_out_with_nothing_flying(results: dict[str, Path],
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["c3"])
    with fakes_for(plan, {2: {"answer": False}}) as fakes:
        started = time.monotonic()
        rc = replay(str(results["c3"]), *uris_of(fakes), "--takeoff-s", "0.4", "--connect-timeout-s", "1",
                    "--mode", "stream")
        elapsed = time.monotonic() - started
    assert rc == EXIT_FLIGHT_ABORTED and elapsed < 1.0 + 5.0  # the timeout, then closing
    err = capsys.readouterr().err
    assert f"cf3 ({fakes[2].uri}): no reply at all" in err and "no connection within 1 s" in err
    assert all(not f.packets(8) and not setpoints(f)[0].size for f in fakes)


@pytest.mark.parametrize("knob, message", [
    ({"refuse_memory_writes": True}, "the trajectory memory refused the upload of horizon 0: cf2"),
    ({"protocol_version": 3}, "firmware too old"),
    ({"position": (1.5, 1.5, 0.0)}, "stands at (1.50, 1.50) m"),
], ids=["memory write refused", "protocol 3", "not at its start"])
def test_refusals_before_take_off(results: dict[str, Path], capsys: pytest.CaptureFixture[str],
                                  knob: dict[str, Any], message: str, quick: list[str]) -> None:
    pytest.importorskip("cflib")
    plan = read_plan(results["c3"])
    with fakes_for(plan, {1: knob}) as fakes:
        assert replay(str(results["c3"]), *uris_of(fakes), "--mode", "trajectory", *quick) == EXIT_FLIGHT_ABORTED
    assert message in capsys.readouterr().err
    assert all(not f.packets(8, 0) or all(p.data[0] == 6 for p in f.packets(8, 0)) for f in fakes)  # no take-off
    assert all(f.packets(3) for f in fakes if f.packets(15))  # every link that opened was closed


def test_a_link_aborted_before_its_ping_thread_started_is_still_closed() -> None:
    """cflib's link statistics raise on stop() before their thread ran; close_link must still be called."""
    pytest.importorskip("cflib")
    from types import SimpleNamespace

    from cosim.hw.links import Link

    closed: list[bool] = []

    def not_started() -> None:
        raise RuntimeError("cannot join thread before it is started")

    link = Link(0, "cf1", "udp://127.0.0.1:1", 10)
    link.cf = SimpleNamespace(link_statistics=SimpleNamespace(stop=not_started),
                              close_link=lambda: closed.append(True))
    link.close()
    assert closed == [True]
