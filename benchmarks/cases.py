"""One benchmark case per process: ``python benchmarks/cases.py CASE [options]`` prints one JSON record.

``benchmarks/run.py`` starts every case in a fresh interpreter, one after the
other, so that the peak RSS a record reports belongs to that case alone. cosim
and its dependencies are imported inside the cases, so that ``import`` times a
cold ``import cosim.core.runner``.

Records hold raw measurements only (rates are derived by ``run.py``):
``wall_s``/``cpu_s`` cover the simulation (``env.run``, or the whole
``runner.run`` call for the pipeline), ``setup_wall_s`` the build before it,
``kernel_events`` the SimPy events scheduled (ids handed out by ``env._eid``).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import resource
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")
Record = dict[str, Any]

BOX_M = (30.0, 30.0, 10.0, 30.0)  # x side, y side, z from .. to: every pair in range
RATE_HZ = 20.0
PAYLOAD_BYTES = 32
DATA_RATE = "250K"


def peak_rss_mib() -> float:
    """Peak resident set of this process so far (ru_maxrss is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def timed(fn: Callable[[], T]) -> tuple[T, Record]:
    """``fn()`` and its wall, own CPU and child-process CPU time, s."""
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    out = fn()
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    child = children1.ru_utime + children1.ru_stime - children0.ru_utime - children0.ru_stime
    return out, {"wall_s": wall, "cpu_s": cpu, "child_cpu_s": child}


def import_case() -> Record:
    """Cold ``import cosim.core.runner`` (numpy, simpy, h5py, pydantic, ... included)."""
    _, times = timed(lambda: importlib.import_module("cosim.core.runner"))
    return {"scenario": "import cosim.core.runner", **times, "peak_rss_mib": peak_rss_mib()}


def broadcast_case(n: int, fidelity: str, sim_s: float, seed: int) -> Record:
    """The reference scenario of ns3/broadcast.py: N static drones, 32 B at 20 Hz each, random phase."""
    import numpy as np
    import simpy

    from cosim.config.models import DataRate, RadioConfig
    from cosim.core.state import Status, SwarmState
    from cosim.radio.airtime import esb_airtime_s
    from cosim.radio.channel import audible_range_m
    from cosim.radio.compiled import CompiledMedium
    from cosim.radio.medium import IdealMedium, Medium
    from cosim.radio.outcomes import Outcome
    from cosim.radio.reference import PerReceiverMedium

    media: dict[str, Callable[..., Medium]] = {
        "physical": CompiledMedium, "reference": PerReceiverMedium, "ideal": IdealMedium}
    radio = RadioConfig(data_rate=DataRate(DATA_RATE))
    kernel_load = warm_medium(media[fidelity], radio)
    build0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    env = simpy.Environment()
    state = SwarmState.empty(n)
    x, y, z0, z1 = BOX_M
    state.position[:] = np.column_stack([rng.uniform(0, x, n), rng.uniform(0, y, n), rng.uniform(z0, z1, n)])
    state.status[:] = Status.FLYING
    medium = media[fidelity](env, radio, state, np.random.default_rng(seed))
    tally = OutcomeTally(n, len(Outcome))
    medium.subscribe(tally.on_frame)
    payload = bytes(PAYLOAD_BYTES)
    for i, phase in enumerate(rng.uniform(0.0, 1.0 / RATE_HZ, n)):
        _periodic(env, float(phase), 1.0 / RATE_HZ, partial(medium.transmit, i, payload))
    setup = time.perf_counter() - build0
    _, times = timed(lambda: tally.run(env, sim_s))
    counts, digest = tally.counts, tally.digest
    frames = medium.n_frames
    return {
        "scenario": "broadcast", "N": n, "fidelity": fidelity, "engine": "cosim", "sim_s": sim_s, **times,
        "setup_wall_s": setup, "kernel_events": next(env._eid), "events_counted": "scheduled", **kernel_load,
        "frames": frames, "receptions_offered": frames * (n - 1),
        "delivered": int(counts[Outcome.DELIVERED]),
        "outcome_counts": {o.name.lower(): int(counts[o]) for o in Outcome},
        "outcome_digest": digest.hexdigest(), "medium_code": medium.attrs()["medium_code"],
        "data_rate": DATA_RATE, "airtime_s": esb_airtime_s(PAYLOAD_BYTES, radio.data_rate),
        "ramp_up_s": radio.ramp_up_s, "audible_range_m": audible_range_m(radio),
        "peak_rss_mib": peak_rss_mib(),
    }


class OutcomeTally:
    """The broadcast listener: outcome counts and a hash of every outcome vector in report order.

    Vectors are copied into a block and counted and hashed a block at a time
    (the hash of the concatenation, so the digest is that of hashing each
    vector in turn): the listener's own cost stays small beside the medium's.
    """

    BLOCK = 1024

    def __init__(self, n: int, n_codes: int) -> None:
        import numpy as np

        self._np = np
        self.counts = np.zeros(n_codes, dtype=np.int64)
        self.digest = hashlib.blake2b(digest_size=16)
        self._block = np.empty((self.BLOCK, n), dtype=np.int8)
        self._k = 0

    def on_frame(self, _frame: Any, outcomes: Any) -> None:
        self._block[self._k] = outcomes
        self._k += 1
        if self._k == self.BLOCK:
            self._flush()

    def _flush(self) -> None:
        rows = self._block[:self._k]
        self.counts += self._np.bincount(rows.ravel(), minlength=len(self.counts))
        self.digest.update(rows.tobytes())
        self._k = 0

    def run(self, env: Any, until_s: float) -> None:
        """``env.run(until_s)``, then count the last partial block (inside the timed span)."""
        env.run(until=until_s)
        self._flush()


def warm_medium(kind: Callable[..., Any], radio: Any) -> Record:
    """Load the medium's compiled kernels (two overlapping frames on a 2-drone medium), timed on its own."""
    import numpy as np
    import simpy

    from cosim.core.state import Status, SwarmState

    def two_frames() -> None:
        env, state = simpy.Environment(), SwarmState.empty(2)
        state.status[:] = Status.FLYING
        medium = kind(env, radio, state, np.random.default_rng(0))
        medium.transmit(0, b"")
        medium.transmit(1, b"")
        env.run()

    return {"kernel_load_cpu_s": timed(two_frames)[1]["cpu_s"]}


def _periodic(env: Any, first_s: float, period_s: float, action: Callable[[], object]) -> None:
    """``action()`` at ``first_s``, then every ``period_s`` (a callback chain, no process)."""
    def fire(_event: object) -> None:
        action()
        env.timeout(period_s).callbacks.append(fire)

    env.timeout(first_s).callbacks.append(fire)


def _capture_environments() -> list[Any]:
    """Every simpy.Environment created from now on, to read its event count after the run (no per-event cost)."""
    import simpy

    envs: list[Any] = []
    init = simpy.Environment.__init__

    def capturing_init(self: Any, *args: Any, **kwargs: Any) -> None:
        init(self, *args, **kwargs)
        envs.append(self)

    simpy.Environment.__init__ = capturing_init  # type: ignore[method-assign]
    return envs


def warm_kernels(cfg: Any) -> Record:
    """Load (or compile) the numba kernels ``cfg`` uses with a short world, timed on its own.

    The short run goes 1 s past the take-off, so that the swarming kernels run
    too. A process pays this once (about 0.5 CPU-s from the on-disk cache);
    the cases report it as ``kernel_load_cpu_s`` and keep it out of the timed run.
    """
    from cosim.core.world import World

    if cfg.model.value != "drone":
        return {"kernel_load_cpu_s": 0.0}
    warm_s = min(cfg.duration_s, cfg.takeoff.duration_s + 1.0)
    short = cfg.model_copy(update={"duration_s": warm_s})
    _, times = timed(lambda: World(short, 0).run(warm_s))
    return {"kernel_load_cpu_s": times["cpu_s"]}


def pipeline_case(config: str, sets: list[str], label: str | None) -> Record:
    """``cosim run CONFIG --set ... --quiet`` in process: load_config + runner.run into a temporary directory."""
    import h5py

    from cosim.config.loader import load_config
    from cosim.core import runner

    loaded = load_config(config, sets)
    warm = warm_kernels(loaded.config)
    envs = _capture_environments()
    n = len(loaded.config.agent_ids())
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as out_dir:
        report, times = timed(lambda: runner.run(loaded, Path(out_dir), progress=False))
        size = Path(report.output).stat().st_size
        with h5py.File(report.output) as f:  # which radio path ran (the swarm loop or per event)
            loop = f.attrs.get("radio_loop")
    return {
        "scenario": label or f"{loaded.config.name} pipeline", "N": n, "fidelity": _fidelity(loaded.config),
        "engine": "cosim", "sim_s": loaded.config.duration_s, **times, **warm,
        "kernel_events": sum(next(env._eid) for env in envs), "events_counted": "scheduled",
        "frames": report.n_frames, "receptions_offered": report.n_frames * (n - 1),
        "output_bytes": size, "peak_rss_mib": peak_rss_mib(), "radio_loop": loop,
    }


def _fidelity(cfg: Any) -> str:
    """The radio medium, with "+ quadrotor + EKF" for the full-fidelity flight model."""
    full = cfg.dynamics.model.value == "quadrotor" and cfg.estimator.model.value == "lighthouse_ekf"
    return cfg.radio.medium.value + (" + quadrotor + EKF" if full else "")


def world_case(config: str, sets: list[str], label: str | None, numpy: bool = False) -> Record:
    """World(cfg, seed) built and run without recorder, sampler or HDF5 (same timed span as the pipeline).

    ``numpy``: every kernel run interpreted (``World(compiled=False)``), no kernels loaded.
    """
    from cosim.config.loader import load_config
    from cosim.core.world import World

    cfg = load_config(config, sets).config
    warm = {"kernel_load_cpu_s": 0.0} if numpy else warm_kernels(cfg)
    envs = _capture_environments()
    entropy = cfg.seed if cfg.seed is not None else 0

    def build_and_run() -> tuple[Any, float]:
        build0 = time.perf_counter()
        world = World(cfg, entropy, compiled=False if numpy else None)
        setup = time.perf_counter() - build0
        world.run(cfg.duration_s)
        return world, setup

    (world, setup), times = timed(build_and_run)
    n = len(world.ids)
    return {
        "scenario": label or f"{cfg.name} world only" + (" (numpy)" if numpy else ""), "N": n,
        "fidelity": _fidelity(cfg), "engine": "cosim", "code": world.attrs().get("medium_code"),
        "radio_loop": world.attrs().get("radio_loop"),
        "sim_s": cfg.duration_s, **times, **warm, "setup_wall_s": setup,
        "culled": bool(getattr(world.medium, "culled", False)),
        "kernel_events": sum(next(env._eid) for env in envs), "events_counted": "scheduled",
        "frames": world.n_frames, "receptions_offered": world.n_frames * (n - 1), "peak_rss_mib": peak_rss_mib(),
        "loop_calls": getattr(world.radio_loop, "n_calls", None),
    }


def wake_case(config: str, sets: list[str], calls: int) -> Record:
    """The swarm radio loop's fixed cost per wake-up: ``RadioLoop._advance`` with nothing due, ``calls`` times.

    A World of CONFIG runs 1 s past the take-off (kernels loaded, timers armed);
    then the loop is advanced to a limit of -inf, so the kernel returns at once:
    the time is its dispatch and argument unboxing plus the shell's bookkeeping.
    """
    import math

    from cosim.config.loader import load_config

    try:
        from cosim.core.world import World
    except ImportError:  # a checkout before cosim/core (02f6402): this case measures it as it stands
        from cosim.world import World  # type: ignore[import-not-found, no-redef]

    cfg = load_config(config, sets).config
    world = World(cfg, cfg.seed if cfg.seed is not None else 0)
    world.run(min(cfg.duration_s, cfg.takeoff.duration_s + 1.0))
    loop = world.radio_loop
    if loop is None:
        raise SystemExit(f"no swarm radio loop: {world.radio_loop_reason}")
    advance = loop._advance
    _, times = timed(lambda: [advance(-math.inf, math.nan) for _ in range(calls)])
    return {"scenario": f"{cfg.name} loop wake-up", "N": len(world.ids), "calls": calls, **times,
            "us_per_call": times["cpu_s"] / calls * 1e6}


def main() -> None:
    """Parse the case and its options, run it, print its record as one JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="case", required=True)
    sub.add_parser("import")
    b = sub.add_parser("broadcast")
    b.add_argument("--n", type=int, required=True)
    b.add_argument("--fidelity", choices=["physical", "reference", "ideal"], required=True)
    b.add_argument("--sim-s", type=float, required=True)
    b.add_argument("--seed", type=int, required=True)
    for name in ("pipeline", "world"):
        p = sub.add_parser(name)
        p.add_argument("--config", required=True)
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
        p.add_argument("--label", help="scenario name of the record")
        if name == "world":
            p.add_argument("--numpy", action="store_true", help="every kernel interpreted (World(compiled=False))")
    w = sub.add_parser("wake")
    w.add_argument("--config", required=True)
    w.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    w.add_argument("--calls", type=int, default=100_000)
    a = ap.parse_args()
    if a.case == "import":
        record = import_case()
    elif a.case == "broadcast":
        record = broadcast_case(a.n, a.fidelity, a.sim_s, a.seed)
    elif a.case == "pipeline":
        record = pipeline_case(a.config, a.set, a.label)
    elif a.case == "wake":
        record = wake_case(a.config, a.set, a.calls)
    else:
        record = world_case(a.config, a.set, a.label, a.numpy)
    print(json.dumps(record))


if __name__ == "__main__":
    main()
