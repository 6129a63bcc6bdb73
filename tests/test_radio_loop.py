"""The swarm radio loop against the per-event path (its reference): whole runs, bit for bit."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from cosim.config import load_config
from cosim.core import jit
from cosim.core.world import World
from cosim.firmware import loop_kernels as lk
from cosim.firmware import radio_loop
from cosim.firmware.payload import decode_pulse, encode_pulse
from cosim.radio.base import FrameBlock
from cosim.radio.compiled import CompiledMedium
from tests.conftest import CONFIGS

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")

EVENTS = ('events=[{at_s = 2.0, kind = "fail", drone = "cf2", mode = "fall"}, '
          '{at_s = 2.5, kind = "leave", drone = "cf3"}, '
          '{at_s = 3.0, kind = "join", drone = "cf3", phase_rad = 1.0}, '
          '{at_s = 3.5, kind = "set_frequency", drone = "cf1", frequency_hz = 1.1}]')
# a range-limited swarm that moves: 40 drones over 600 m (~11 in range each), culled, a tight margin: tree rebuilds
CULLED = ["formation.kind=random", "formation.count=40", "formation.box_m=[600.0,600.0]", "radio.culling=on",
          "radio.culling_margin_m=0.05", "firmware.tx_rate_hz=20.0"]
RUNS = {
    "n5_quincunx": ([], 6.0),
    "primary_phase": (["firmware.tx_schedule=primary_phase", EVENTS], 6.0),
    "periodic_random_lossy": (["firmware.tx_schedule=periodic_random", "radio.loss_probability=0.2"], 4.0),
    "midpoint_events": ([EVENTS, "radio.loss_probability=0.05"], 6.0),
    "coupling_from_swarming": (["oscillator.coupling_from=swarming", "oscillator.coupling_k=0.25", EVENTS], 6.0),
    "count_own_pulse": (["swarming.count_own_pulse=true", "swarming.smoothing=moving_average",
                         "swarming.smoothing_window=10"], 5.0),
    "culled_moving": ([*CULLED, "radio.loss_probability=0.1"], 3.0),
    # 120 drones in one domain at 100 Hz: more than 16 frames on air (the slot table grows), loss blocks
    # of 136 rows run out, every drone's dither block of 64 runs out
    "slotted_rule": (["firmware.desync_rule=slotted", EVENTS, "radio.loss_probability=0.05"], 6.0),
    # near the 94 slots at 250 kbit/s, lossy, drifting: re-slots, conflicts and spreading all happen
    "slotted_saturated": (["firmware.desync_rule=slotted", "formation.kind=grid", "formation.count=80",
                           "radio.data_rate=250K", "oscillator.clock_drift_ppm=20.0", "radio.loss_probability=0.05",
                           EVENTS], 3.0),
    # quadrotor + Lighthouse EKF: the firmware reads its estimate, a strided view, and drones may crash
    "full_fidelity": (["config=n5_quincunx_quadrotor.toml", EVENTS], 3.0),
    "refills_and_growth": (["formation.kind=grid", "formation.count=120", "firmware.tx_rate_hz=100.0",
                            "radio.loss_probability=0.1", "radio.data_rate=250K"], 1.5),
}


def _frames(world: World) -> list[tuple[object, ...]]:
    rows: list[tuple[object, ...]] = []

    def on_block(b: FrameBlock) -> None:
        rows.extend(zip(b.index.tolist(), b.sender.tolist(), b.t_request.tolist(), b.t_start.tolist(),
                        b.t_end.tolist(), b.payload_bytes.tolist(), [o.tobytes() for o in b.dense()], strict=True))

    world.medium.subscribe_block(on_block)
    return rows


def _state(world: World) -> dict[str, np.ndarray]:
    """Every firmware array (all of Drones and Slots), the true state and the phases now."""
    fw, s = world.firmware, world.state
    sl = fw.slotted
    slotted = {} if sl is None else {**{f"slots.{k}": np.asarray(v) for k, v in sl.state._asdict().items()},
                                     "n_reslots": np.array(sl.n_reslots)}
    return {**fw.drones._asdict(), "position": s.position, "velocity": s.velocity, "status": s.status,
            "theta": fw.theta(world.now), "psi": fw.psi(world.now), **slotted}


@pytest.mark.parametrize("name", sorted(RUNS))
def test_swarm_loop_equals_the_per_event_path(name: str) -> None:
    sets, duration = RUNS[name]
    config = next((s.removeprefix("config=") for s in sets if s.startswith("config=")), "n5_quincunx.toml")
    sets = [s for s in sets if not s.startswith("config=")]
    cfg = load_config(CONFIGS / config, [f"duration_s={duration}", *sets]).config
    worlds = {loop: World(cfg, 7, compiled=True, radio_path="swarm" if loop else "per_event") for loop in (False, True)}
    frames = {loop: _frames(w) for loop, w in worlds.items()}
    samples: dict[bool, list[bytes]] = {False: [], True: []}
    for loop, world in worlds.items():  # what a recorder samples between the loop's calls
        world.add_sampler(20.0, lambda t, v, k=loop: samples[k].append(b"".join(a.tobytes() for a in v.values())))
        world.run(duration)
    assert samples[True] == samples[False] and len(samples[True]) == round(20 * duration)
    reference, loop = worlds[False], worlds[True]
    assert reference.radio_loop is None and loop.radio_loop is not None
    assert reference.attrs()["radio_loop"] == radio_loop.PER_EVENT and loop.attrs()["radio_loop"] == radio_loop.SWARM
    assert len(frames[True]) == len(frames[False]) == reference.medium.n_ended > 20
    assert loop.n_frames == reference.n_frames >= reference.medium.n_ended  # some may still be on air
    for k, (expected, got) in enumerate(zip(frames[False], frames[True], strict=True)):
        assert got == expected, f"frame {k} of {len(frames[False])}"
    assert loop.firmware.n_sent == reference.firmware.n_sent and loop.medium.n_ended == reference.medium.n_ended
    for key, value in _state(reference).items():
        np.testing.assert_array_equal(_state(loop)[key], value, err_msg=key)
    medium = loop.medium
    assert isinstance(medium, CompiledMedium)
    if name == "culled_moving":
        assert medium.culled and medium.n_tree_builds == reference.medium.n_tree_builds > 2
    if name == "slotted_saturated":
        assert loop.firmware.slotted is not None and loop.firmware.slotted.n_reslots > 20
    if name == "refills_and_growth":
        assert medium.slot_arrays[2].shape[0] > 16 and reference.firmware.n_sent > 120 * 64
        assert medium.slot_arrays[2].shape[0] == reference.medium.slot_arrays[2].shape[0]
        assert loop.radio_loop.n_calls * 4 < loop.n_frames  # calls follow the world's events, not the frames


def test_same_seed_same_numbers() -> None:
    cfg = load_config(CONFIGS / "n5_quincunx.toml", ["duration_s=3.0", "radio.loss_probability=0.1"]).config
    runs = []
    for _ in range(2):
        world = World(cfg, 11)
        rows = _frames(world)
        world.run(3.0)
        assert world.radio_loop is not None
        runs.append((rows, world.firmware.drones.theta0.tobytes(), world.state.position.tobytes()))
    assert runs[0] == runs[1]


def test_a_run_in_pieces_is_the_run_in_one() -> None:
    """Stopping and resuming (zero-length pieces too) leaves the loop's heap and wake-ups consistent."""
    cfg = load_config(CONFIGS / "n5_quincunx.toml", ["duration_s=4.0", "radio.loss_probability=0.1"]).config

    def run(loop: bool, pieces: list[float]) -> tuple[object, ...]:
        world = World(cfg, 3, radio_path="swarm" if loop else "per_event")
        rows = _frames(world)
        for until in pieces:
            world.run(until)
        return rows, world.firmware.drones.theta0.tobytes(), world.state.position.tobytes()

    reference = run(False, [4.0])
    assert run(True, [0.0, 0.0, 1.0, 2.5, 2.5, 3.33333, 4.0]) == reference == run(True, [4.0])


def test_a_frame_listener_keeps_the_per_event_path() -> None:
    cfg = load_config(CONFIGS / "n5_quincunx.toml", ["duration_s=1.0"]).config
    world = World(cfg, 1)
    assert world.attrs()["radio_loop"] == radio_loop.SWARM
    world.medium.subscribe(lambda _f, _o: None)
    assert world.attrs()["radio_loop"] == radio_loop.PER_EVENT
    world.run(1.0)
    assert world.radio_loop is None and world.n_frames > 0
    looped = World(cfg, 1)
    looped.run(0.5)
    with pytest.raises(ValueError, match="subscribe before the first run"):
        looped.medium.subscribe(lambda _f, _o: None)
    with pytest.raises(ValueError, match="bypass"):
        looped.medium.transmit(0, bytes(18))
    assert "auto: a frame listener other than the firmware's" in world.attrs()["radio_loop_reason"]
    forced = World(cfg, 1, radio_path="swarm")
    forced.medium.subscribe(lambda _f, _o: None)
    with pytest.raises(ValueError, match="radio_path='swarm' cannot serve: a frame listener other than the firmware"):
        forced.run(1.0)
    with pytest.raises(ValueError, match="radio_path must be one of auto, swarm, per_event, got 'fast'"):
        World(cfg, 1, radio_path="fast")


@pytest.mark.parametrize("sets, reason", [
    (["radio.medium=ideal"], "IdealMedium"),
    (["radio.shadowing_sigma_db=2.0"], "FidelityMedium"),
])
def test_what_the_loop_does_not_cover_runs_per_event(sets: list[str], reason: str) -> None:
    cfg = load_config(CONFIGS / "n5_quincunx.toml", ["duration_s=0.5", *sets]).config
    world = World(cfg, 1)
    assert reason in str(radio_loop.why_not(world.medium, world.firmware))
    world.run(0.5)
    assert world.radio_loop is None and world.attrs()["radio_loop"] == radio_loop.PER_EVENT
    numpy = World(cfg, 1, compiled=False)
    assert radio_loop.why_not(numpy.medium, numpy.firmware) is not None


EDGE_THETAS = [0.0, -0.0, 1e-300, -1e-300, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 2 * math.pi - 1e-16,
               math.nextafter(2 * math.pi, 0.0), 7.0 * 2 * math.pi + 0.1, -123.456, 1e6 + 0.5,
               *(k * lk.PHASE_LSB_RAD for k in (0.5, 1.5, 2.5, 65535.5, 65535.4999999, 12345.5))]
EDGE_XS = [0.0, -0.0, 1.0 + 2.0**-24, 1.0 + 3 * 2.0**-24, 1.0 + 2.0**-23 + 2.0**-24, 0.1, -1234.5678, 1e-40,
           -3.4e38, 3.4028234e38, 5e-324, 16777217.0]


def test_the_loops_pulse_fields_are_what_decode_pulse_returns() -> None:
    rng = np.random.default_rng(5)
    thetas = [*EDGE_THETAS, *rng.uniform(-50.0, 50.0, 500)]
    xs = [*EDGE_XS, *rng.normal(0.0, 300.0, 500)]
    for theta, x in zip(thetas, xs * 2, strict=False):
        pulse = decode_pulse(encode_pulse(3, 7, theta, x, -x, 0.5))
        assert struct.pack("<d", lk.quantised_theta(theta)) == struct.pack("<d", pulse.theta_rad), theta
        assert struct.pack("<d", lk.as_float32(x)) == struct.pack("<d", pulse.x_m), x
        assert lk.as_float32(-x) == pulse.y_m


def test_dither_blocks_are_the_uniform_calls() -> None:
    """``x * random()`` from a block is ``uniform(0, x)``, bit for bit (how the loop draws the post-fire delays)."""
    a, b = np.random.default_rng(9), np.random.default_rng(9)
    block = a.random(radio_loop.DITHER_BLOCK * 3)
    widths = np.random.default_rng(1).uniform(0.0, 0.05, block.size)
    widths[:3] = 0.0, 5e-324, 1e300
    assert [w * u for w, u in zip(widths, block, strict=True)] == [b.uniform(0.0, w) for w in widths]


def test_candidate_table_is_every_senders_candidates() -> None:
    cfg = load_config(CONFIGS / "n5_quincunx.toml", ["duration_s=0.1", *CULLED]).config
    world = World(cfg, 2)
    medium = world.medium
    assert isinstance(medium, CompiledMedium)
    indptr, indices = medium.candidate_table()
    for sender in range(world.state.n_agents):
        np.testing.assert_array_equal(indices[indptr[sender]:indptr[sender + 1]], medium._candidates(sender))
    assert 1 < np.diff(indptr).mean() < world.state.n_agents - 1  # culling leaves some, not all


@pytest.mark.parametrize("frame_listener", [False, True])
def test_the_result_file_names_the_radio_path_that_ran(tmp_path, frame_listener: bool) -> None:
    """A frame listener subscribed after the attributes were first written still shows in the file's radio_loop."""
    import h5py

    from cosim.core import runner

    loaded = load_config(CONFIGS / "smoke.toml", ["duration_s=0.5"])

    def observe(model, _recorder) -> None:
        if frame_listener:
            model.medium.subscribe(lambda _frame, _out: None)

    report = runner.run(loaded, tmp_path, progress=False, observe=observe)
    with h5py.File(report.output) as f:
        got = f.attrs["radio_loop"]
    assert got == (radio_loop.PER_EVENT if frame_listener else radio_loop.SWARM)
