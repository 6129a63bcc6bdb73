"""Run one configured simulation into one HDF5 result file.

The result is written as ``<out>/<name>.h5.part`` and renamed to
``<name>.h5`` only once complete, so a finished result is never overwritten
by a run that fails or is interrupted (with ``force``, the old file is
replaced atomically at the very end). From the moment a file exists until the
run has finished, SIGINT and SIGTERM are only recorded
(:mod:`cosim.core.interrupt`) and acted on at safe points: between slices
of the run of about :data:`SLICE_WALL_S` of wall time each, and just before
the file is marked complete.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cosim
from cosim.config.events import events_after_end
from cosim.config.loader import LoadedConfig
from cosim.config.models import SCHEMA_VERSION, Model, SimConfig
from cosim.core import compile_helper, interrupt
from cosim.core.jit import load_machinery, watch_compiles
from cosim.core.model import RunModel
from cosim.core.rng import new_entropy
from cosim.core.world import World
from cosim.io import provenance
from cosim.io.layout import LinkSpec
from cosim.io.recorder import Recorder
from cosim.radio.outcomes import FLAG_MEANINGS, Outcome

if TYPE_CHECKING:
    from tqdm import tqdm


class OutputError(Exception):
    """The output location cannot take the result (exists, not writable, disk full)."""


SLICE_WALL_S = 0.05
"""Wall time the run aims to spend between two looks at a recorded signal (and two progress updates)."""
FIRST_SLICE_S = 0.05
"""Simulated time of the first slice; later ones are scaled towards :data:`SLICE_WALL_S` of wall time."""
MIN_SLICE_S = 1e-3
"""The shortest slice, simulated s (a slow model still advances, and a look costs one SimPy event)."""


@dataclass(frozen=True)
class RunReport:
    """What a finished run reports (``--json`` prints it)."""

    status: str
    output: str
    seed_entropy: str
    sim_time_s: float
    wall_time_s: float
    n_frames: int
    n_collided: int

    def to_json(self) -> str:
        """One JSON object."""
        return json.dumps(self.__dict__)


def result_path(cfg: SimConfig, out_dir: Path) -> Path:
    """Where the run's result goes: ``<out_dir>/<name>.h5``."""
    return out_dir / f"{cfg.name}.h5"


def check_output(final: Path, force: bool) -> None:
    """Fail early, before simulating, if the result could not be written."""
    if final.exists() and not force:
        raise OutputError(f"{final}: a result already exists (use --force to replace it once the new run completes)")
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{final.parent}: cannot create the output directory ({exc.strerror})") from None
    if not final.parent.is_dir():
        raise OutputError(f"{final.parent}: the output path is not a directory")
    # os.access is not enough (root, ACLs, read-only mounts): create and remove a real file
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".probe", dir=final.parent)
    except OSError as exc:
        raise OutputError(f"{final.parent}: output directory is not writable ({exc.strerror})") from None
    os.close(fd)
    os.unlink(probe)


Observer = Callable[[RunModel, Recorder], None]


def run(loaded: LoadedConfig, out_dir: Path, *, force: bool = False, progress: bool = True,
        argv: Sequence[str] = (), observe: Observer | None = None) -> RunReport:
    """Simulate ``loaded`` and write its result; returns the report of a complete run.

    ``observe(model, recorder)``, if given, is called once the model is wired
    to its recorder and before it runs (benchmarks add periodic probes there).

    Raises
    ------
    OutputError
        Before anything is simulated, if the result cannot be written; or
        when writing fails during the run (e.g. the disk is full), after
        marking the ``.part`` failed (it keeps every block written before).
    KeyboardInterrupt, cosim.core.interrupt.Interrupted
        After marking the ``.part`` as interrupted.
    """
    cfg = loaded.config
    final = result_path(cfg, out_dir)
    with interrupt.deferring():  # the probe file must not outlive a signal
        check_output(final, force)
    interrupt.check()
    entropy = cfg.seed if cfg.seed is not None else new_entropy()
    wall0 = time.perf_counter()
    if progress:  # someone waits for this run: on an empty cache, a second core compiles part of it
        compile_helper.start(cfg)
    notice = _CompileNotice(progress)
    with watch_compiles(notice.started, notice.finished):
        if cfg.model == Model.DRONE:  # its kernels are compiled: load numba now, while a signal exits at once
            load_machinery()
        model = build_model(cfg, entropy)
    with interrupt.deferring():
        return _record(loaded, model, final, entropy, wall0, argv, notice, observe)


def _record(loaded: LoadedConfig, model: RunModel, final: Path, entropy: int, wall0: float, argv: Sequence[str],
            notice: _CompileNotice, observe: Observer | None) -> RunReport:
    """Lay out the file, run ``model`` into it and finish it; signals are only recorded meanwhile."""
    cfg = loaded.config
    store_matrix = model.expected_frames() * len(model.ids) <= cfg.record.outcome_matrix_max_cells
    attrs = {**_root_attrs(cfg, entropy), **model.attrs()}
    part = final.with_name(final.name + ".part")
    # git runs in two subprocesses (~9 ms of wall time): let them run while the file is laid out
    with ThreadPoolExecutor(max_workers=1) as pool:
        git = pool.submit(provenance.git_state)
        try:
            recorder = Recorder(final, model.ids, model.variables(), store_outcome_matrix=store_matrix,
                                root_attrs=attrs, links=LinkSpec(max_rows=cfg.record.link_table_max_rows))
        except OSError as exc:
            raise OutputError(f"{part}: cannot create the result file ({_reason(exc)})") from None
        git_state = git.result()
    try:
        with recorder:
            recorder.write_provenance(provenance.collect(
                loaded.text, str(loaded.path), cfg.model_dump_json(), entropy, list(argv), git_state))
            model.attach_recorder(recorder)
            if observe is not None:
                observe(model, recorder)
            with _progress_bar(cfg.duration_s, notice) as show, watch_compiles(notice.started, notice.finished):
                run_in_slices(model, cfg.duration_s, show)
            wall = time.perf_counter() - wall0
            # what the run settled (e.g. which radio path ran), rewritten over its value at the start
            settled = model.final_attrs() if hasattr(model, "final_attrs") else {}
            path = recorder.finish({**settled, "sim_time_s": cfg.duration_s, "wall_time_s": wall,
                                    "n_frames": model.n_frames})
    except OSError as exc:  # HDF5 and the file system report a full disk or a lost mount as OSError
        kept = f"the partial result is kept as {part}" if part.exists() else f"{part} is gone"
        raise OutputError(f"writing the result failed ({_reason(exc)}); {kept}") from None
    collided = int(recorder.outcome_totals()[Outcome.COLLIDED])
    return RunReport("complete", str(path), str(entropy), cfg.duration_s, wall, model.n_frames, collided)


def run_in_slices(model: RunModel, until_s: float, after: Callable[[float], None]) -> None:
    """``model.run(until_s)`` in slices; after each, :func:`interrupt.check` and ``after(t)``.

    Slices are sized to about :data:`SLICE_WALL_S` of wall time (halved or
    doubled at most per slice). The results do not depend on where the slices
    end: between them no model code runs, and SimPy keeps the order of the
    events it holds, so a slice boundary only pauses the clock.
    """
    t, span = model.now, FIRST_SLICE_S
    while True:
        t = min(t + span, until_s)
        wall0 = time.perf_counter()
        model.run(t)
        interrupt.check()
        after(t)
        if t >= until_s:
            return
        ratio = SLICE_WALL_S / max(time.perf_counter() - wall0, 1e-9)
        span = max(span * min(2.0, max(0.5, ratio)), MIN_SLICE_S)


def _reason(exc: OSError) -> str:
    """``strerror`` (e.g. "No space left on device") or, for HDF5's OSErrors, the message."""
    return exc.strerror or " ".join(str(exc).split())[:300]


def build_model(cfg: SimConfig, entropy: int) -> RunModel:
    """The simulation ``cfg.model`` names, built from root seed ``entropy``."""
    # imported here: the reference models pull in scipy.integrate (~0.2 s), which drone runs never need
    if cfg.model == Model.SWARMALATOR:
        from cosim.models.swarmalator import SwarmalatorModel

        return SwarmalatorModel(cfg, entropy)
    if cfg.model == Model.PULSE_COUPLED:
        from cosim.models.pulse_coupled import PulseCoupledModel

        return PulseCoupledModel(cfg, entropy)
    return World(cfg, entropy)


def _root_attrs(cfg: SimConfig, entropy: int) -> dict[str, Any]:
    return {
        "title": f"cosim run {cfg.name}",
        "config_schema_version": SCHEMA_VERSION,
        "cosim_version": cosim.__version__,
        "seed_entropy": str(entropy),
        "run_name": cfg.name,
        "duration_s": cfg.duration_s,
        # a shortened run keeps the file's later events, which never happen (cosim.config.events)
        "events_after_end": "; ".join(events_after_end(cfg.events, cfg.duration_s)) or "none",
        "outcome_flag_meanings": FLAG_MEANINGS,
    }


class _CompileNotice:
    """One stderr line when the first kernel compiles, one with the total once the run is done.

    Shown where the progress bar is (``progress`` and stderr a terminal); while a
    kernel compiles the bar says so, and its clock skips the compile time, so the
    rate and the ETA are the simulation's own.
    """

    def __init__(self, progress: bool) -> None:
        self.shown = progress and sys.stderr.isatty()
        self.bar: tqdm[Any] | None = None
        self.count = 0
        self.seconds = 0.0

    def started(self, _kernel: str) -> None:
        if self.shown and self.count == 0:
            from tqdm import tqdm

            tqdm.write("compiling the simulation kernels: once per install, later runs load them from the cache",
                       file=sys.stderr)
        if self.bar is not None:
            self.bar.set_description_str("compiling")

    def finished(self, _kernel: str, seconds: float) -> None:
        self.count += 1
        self.seconds += seconds
        if self.bar is not None:
            self.bar.set_description_str("")
            self.bar.unpause()

    def close(self) -> None:
        if self.shown and self.count:
            print(f"compiled {self.count} simulation kernels in {self.seconds:.0f} CPU-s (once per install)",
                  file=sys.stderr)


@contextmanager
def _progress_bar(duration_s: float, notice: _CompileNotice) -> Iterator[Callable[[float], None]]:
    """Sim-seconds progress on stderr, shown only when ``notice.shown`` (stderr a terminal, not quiet).

    Yields ``show(t)``, which moves the bar to simulated time ``t``. Unshown, tqdm is not imported.
    """
    if not notice.shown:
        yield lambda _t: None
        return
    from tqdm import tqdm

    bar = tqdm(total=round(duration_s, 3), unit="sim-s", leave=False)
    if duration_s > 0:
        notice.bar = bar

    def show(t: float) -> None:
        if notice.bar is not None:
            bar.n = round(min(t, duration_s), 3)
            bar.refresh()

    try:
        yield show
    finally:
        bar.close()
        notice.bar = None
        notice.close()
