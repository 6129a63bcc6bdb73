"""Killed runs, failing runs and output problems: nothing lost, nothing misleading.

Every case starts with a complete result already at the output path and runs
with ``--force``; that result must come out byte for byte unchanged. What the
stopped run leaves (a ``.part``) must hold exactly the reference run's data
up to its last flush: the same config and seed give the same numbers, so the
prefix is compared bit for bit against a complete run.
"""

from __future__ import annotations

import errno
import hashlib
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

import cosim.core.runner
import cosim.core.world
from cosim.cli import ExitCode, main
from cosim.core.interrupt import Interrupted
from cosim.io.results import check_result, read_attrs
from tests.conftest import CONFIGS, poke_at, run_cli

N5 = CONFIGS / "n5_quincunx.toml"
SMOKE = CONFIGS / "smoke.toml"
COSIM = Path(sys.executable).parent / "cosim"
REFERENCE_S = 150.0  # longer than any prefix a killed run leaves here; lands only in its last 3 s
FLUSH_ROWS = 1024  # Recorder's default block
TIMEOUT_S = 90.0
EXIT_TIMEOUT_S = 30.0  # a signalled run exits within ~2 s (benchmarks/signal_trials.py); this is for a loaded CI
READERS = (["summary"], ["plot", "--kind", "order"], ["animate"], ["replay", "--dry-run"])


def sha256(path: Path) -> str:
    """Hash of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The complete n5_quincunx run (seed 1) that every stopped run's prefix must equal."""
    return run_cli(N5, tmp_path_factory.mktemp("reference"), duration=REFERENCE_S)


@pytest.fixture
def existing(reference: Path, tmp_path: Path) -> Iterator[tuple[Path, str]]:
    """A complete result at the output path of the run under test, and its hash; checked unchanged after."""
    final = tmp_path / reference.name
    shutil.copy(reference, final)
    digest = sha256(final)
    yield final, digest
    assert sha256(final) == digest, "a complete result was touched"
    check_result(final)


def growing_datasets(f: h5py.File) -> dict[str, h5py.Dataset]:
    """Every dataset that grows along its first axis, by path."""
    found: dict[str, h5py.Dataset] = {}

    def visit(name: str, obj: Any) -> None:  # returning a value would stop visititems
        if isinstance(obj, h5py.Dataset) and obj.maxshape and obj.maxshape[0] is None:
            found[name] = obj

    f.visititems(visit)
    return found


def complete_link_rows(f: h5py.File) -> int:
    """Rows of the link table (per-window counts) whose window was closed before the run stopped.

    A stopped run writes the windows still open as partial counts; every
    earlier window was complete, and its rows must equal the reference's.
    """
    window = f["radio/link_window"][:]
    return int(np.searchsorted(window, window.max() - 1)) if window.size else 0


def assert_prefix_of(part: Path, reference: Path) -> dict[str, int]:
    """Every growing dataset of ``part`` equals the reference's first rows bit for bit; rows per dataset."""
    rows = {}
    with h5py.File(part, "r") as p, h5py.File(reference, "r") as r:
        ours, theirs = growing_datasets(p), growing_datasets(r)
        assert ours.keys() == theirs.keys()
        links = complete_link_rows(p) if "radio/link_window" in ours else 0
        for name, dset in ours.items():
            n = links if dset.dims[0] and dset.dims[0][0].name == "/radio/link" else dset.shape[0]
            assert n <= theirs[name].shape[0], name
            a, b = dset[:n], theirs[name][:n]
            if a.dtype.kind == "O":
                assert a.tolist() == b.tolist(), name
            else:
                assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), name
            rows[name] = n
    return rows


def flushed_rows(part: Path) -> tuple[int, int]:
    """(samples, frames) on disk in a .part another process is writing (0, 0 while unreadable)."""
    try:
        with h5py.File(part, "r", locking=False) as f:
            return f["time"].shape[0], f["radio/frame"].shape[0]
    except (OSError, KeyError, RuntimeError, ValueError):
        return 0, 0


def start_long_run(out: Path, *extra: str) -> subprocess.Popen[bytes]:
    """``cosim run n5_quincunx --duration 1e5 --force`` in a subprocess (SIGINT restored to its default)."""
    return subprocess.Popen(
        [str(COSIM), "run", str(N5), "--duration", "100000", "--out", str(out), "--force", *extra],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def wait_for_first_flush(proc: subprocess.Popen[bytes], part: Path) -> None:
    """Poll until the first block of samples and of frames is on disk."""
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"cosim exited early with {proc.returncode}: {proc.stderr.read().decode()}")
        samples, frames = flushed_rows(part) if part.exists() else (0, 0)
        if samples >= FLUSH_ROWS and frames >= FLUSH_ROWS:
            return
        time.sleep(0.1)
    pytest.fail(f"{part} did not reach its first flush in {TIMEOUT_S} s")


def communicate_after(proc: subprocess.Popen[bytes], signum: int) -> tuple[bytes, bytes]:
    """The output of a signalled run; fails saying so if it does not exit within EXIT_TIMEOUT_S (a lost signal)."""
    try:
        return proc.communicate(timeout=EXIT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail(f"cosim run was still running {EXIT_TIMEOUT_S} s after {signal.Signals(signum).name}: "
                    "the signal was lost")


def assert_readers_say_incomplete(path: Path, tmp_path: Path, status: str,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    """summary, plot, animate and replay each exit 5 naming the status."""
    for argv in READERS:
        out = ["--out", str(tmp_path / "figs")] if argv[0] == "plot" else []
        out = ["--out", str(tmp_path / "a.gif")] if argv[0] == "animate" else out
        code = main([argv[0], str(path), *argv[1:], *out])
        err = capsys.readouterr().err
        assert code == ExitCode.BAD_RESULT, (argv, err)
        (line,) = err.splitlines()
        assert line.startswith(f"error: {path}: ") and f"status={status}" in line, line


# -- signals, in a subprocess ---------------------------------------------------------------------


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.timeout(4 * TIMEOUT_S)
@pytest.mark.parametrize(("signum", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGKILL, -9)],
                         ids=["SIGINT", "SIGTERM", "SIGKILL"])
@pytest.mark.slow
def test_killed_run_leaves_a_part_equal_to_the_reference_up_to_its_last_flush(
        existing: tuple[Path, str], reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        signum: signal.Signals, code: int) -> None:
    """Signalled after its first flush, a --force run leaves the old result untouched and a .part that:

    SIGINT/SIGTERM: exits 130/143 with one error line, is marked interrupted,
    and holds everything sampled (the abort flushes the buffers);
    SIGKILL: is left as it was (status running), readable, with at least the
    first block; every reader reports it incomplete.
    """
    final, _ = existing
    part = final.with_name(final.name + ".part")
    proc = start_long_run(tmp_path)
    try:
        wait_for_first_flush(proc, part)
        proc.send_signal(signum)
        stdout, stderr = communicate_after(proc, signum)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == code, stderr.decode()
    assert stdout == b""
    assert sorted(p.name for p in tmp_path.iterdir()) == [final.name, part.name]
    attrs = read_attrs(part, check=False)
    rows = assert_prefix_of(part, reference)
    assert rows["time"] >= FLUSH_ROWS and rows["radio/frame"] >= FLUSH_ROWS
    assert rows["position"] == rows["phase"] == rows["time"]
    if signum == signal.SIGKILL:
        assert stderr == b""
        assert attrs["status"] == "running"
        assert rows["time"] % FLUSH_ROWS == 0  # whole blocks only: nothing was flushed at the end
        assert_readers_say_incomplete(part, tmp_path, "running", capsys)
        renamed = tmp_path / "renamed.h5"  # renaming a killed .part does not make it a result
        shutil.copy(part, renamed)
        assert_readers_say_incomplete(renamed, tmp_path, "running", capsys)
    else:
        (line,) = stderr.decode().splitlines()
        assert line == f"error: {'interrupted' if signum == signal.SIGINT else 'terminated'}; " \
                       f"the partial result is kept as {part} (status interrupted)"
        assert attrs["status"] == "interrupted"
        assert_readers_say_incomplete(part, tmp_path, "interrupted", capsys)


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.timeout(2 * TIMEOUT_S)
@pytest.mark.parametrize("seed", [1, 2])
def test_a_signal_at_a_random_moment_of_the_run_is_one_line_and_an_interrupted_part(tmp_path: Path,
                                                                                  seed: int) -> None:
    """SIGINT then SIGTERM, each at a random moment once the .part exists (benchmarks/signal_trials.py does 200)."""
    rng = np.random.default_rng(seed)
    for signum in (signal.SIGINT, signal.SIGTERM):
        out = tmp_path / signal.Signals(signum).name
        part = out / "n5_quincunx.h5.part"
        proc = start_long_run(out)
        deadline = time.monotonic() + TIMEOUT_S
        while not part.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(float(rng.uniform(0.0, 0.5)))
        proc.send_signal(signum)
        stdout, stderr = communicate_after(proc, signum)
        assert proc.returncode == 128 + signum, stderr.decode()
        (line,) = stderr.decode().splitlines()
        assert stdout == b"" and line.startswith("error: ") and line.endswith("(status interrupted)"), line
        assert [p.name for p in out.iterdir()] == [part.name]
        assert read_attrs(part, check=False)["status"] == "interrupted"


# -- failures in process -------------------------------------------------------------------------


def _raise(exc: BaseException) -> Any:
    def run(self: Any, until_s: float) -> None:
        self.env.run(until=60.0)
        raise exc
    return run


def _nan(world: Any) -> None:
    world.state.velocity[2, 0] = np.nan


FAILURES = {
    "exception": (_raise(RuntimeError("boom")), ExitCode.RUN_FAILED, "failed",
                  "error: simulation failed: RuntimeError: boom"),
    "nan": (poke_at(60.0, _nan), ExitCode.RUN_FAILED, "failed", "error: simulation stopped: t = 60"),
    "ctrl-c": (_raise(KeyboardInterrupt()), ExitCode.INTERRUPTED, "interrupted",
               "error: interrupted; the partial result is kept as "),
    "sigterm": (_raise(Interrupted(signal.SIGTERM)), ExitCode.TERMINATED, "interrupted",
                "error: terminated; the partial result is kept as "),
}


@pytest.mark.parametrize("failure", FAILURES)
def test_failing_forced_run_keeps_the_old_result_and_a_readable_part(
        existing: tuple[Path, str], reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch, failure: str) -> None:
    """Each way a run can stop at 60 s: documented exit code, one error line, the .part holds the reference prefix."""
    run, code, status, message = FAILURES[failure]
    monkeypatch.setattr(cosim.core.world.World, "run", run)
    rc = main(["run", str(N5), "--out", str(tmp_path), "--force", "--quiet", "--duration", "100000"])
    err = capsys.readouterr().err
    assert rc == code, err
    (line,) = err.splitlines()
    assert line.startswith(message), line
    part = tmp_path / "n5_quincunx.h5.part"
    assert read_attrs(part, check=False)["status"] == status
    rows = assert_prefix_of(part, reference)
    assert rows["time"] == 1200, rows  # 0 .. 59.95 s at 20 Hz: run(until=60) stops before the events at 60 s


def test_nan_message_names_drone_quantity_and_time(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """A NaN in drone cf3's velocity at 60 s stops the run: exit 1, the message names all three."""
    monkeypatch.setattr(cosim.core.world.World, "run", poke_at(60.0, _nan))
    rc = main(["run", str(N5), "--out", str(tmp_path), "--quiet", "--duration", "100"])
    err = capsys.readouterr().err
    assert rc == ExitCode.RUN_FAILED == 1
    (line,) = err.splitlines()
    assert line.startswith("error: simulation stopped: t = 60 s: velocity of agent cf3 is not finite ([nan, "), line
    assert line.endswith(f"the partial result is kept as {tmp_path / 'n5_quincunx.h5.part'} (status failed)")
    with h5py.File(tmp_path / "n5_quincunx.h5.part") as f:
        assert np.isfinite(f["velocity"][:]).all()  # garbage never reaches the file


class DiskFull:
    """``h5py.File.flush`` that fails with ENOSPC from its ``nth`` call on, as a file system that filled up.

    Records the rows on disk at each good flush of a recorder's file.
    """

    def __init__(self, nth: int) -> None:
        self.nth, self.calls = nth, 0
        self.good: list[tuple[int, int]] = []
        self.original = h5py.File.flush

    def __call__(self, f: h5py.File) -> None:
        self.calls += 1
        if self.calls >= self.nth:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.original(f)
        if "time" in f:
            self.good.append((f["time"].shape[0], f["radio/frame"].shape[0]))


def test_full_disk_mid_run_exits_4_and_keeps_the_part(
        existing: tuple[Path, str], reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """ENOSPC at the 6th flush: exit 4, one line naming the cause and the kept .part, the prefix intact."""
    disk = DiskFull(nth=6)
    monkeypatch.setattr(h5py.File, "flush", lambda f: disk(f))  # a function, so that it binds as a method
    rc = main(["run", str(N5), "--out", str(tmp_path), "--force", "--quiet", "--duration", "100000"])
    monkeypatch.undo()
    err = capsys.readouterr().err
    part = tmp_path / "n5_quincunx.h5.part"
    assert rc == ExitCode.OUTPUT == 4, err
    assert err.splitlines() == [f"error: writing the result failed (No space left on device); "
                                f"the partial result is kept as {part}"]
    attrs = read_attrs(part, check=False)
    assert attrs["status"] == "failed" and "No space left on device" in attrs["error_message"]
    samples, frames = disk.good[-1]
    assert samples >= FLUSH_ROWS or frames >= FLUSH_ROWS  # some blocks were written before the disk filled
    rows = assert_prefix_of(part, reference)
    assert rows["time"] >= samples and rows["radio/frame"] >= frames


# -- output problems found before anything is simulated -----------------------------------------------


@pytest.fixture
def no_simulation(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if a model is built."""
    def refuse(*_args: Any) -> None:
        raise AssertionError("a model was built although the output cannot be written")
    monkeypatch.setattr(cosim.core.runner, "build_model", refuse)


def test_unwritable_output_directory_is_reported_before_simulating(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        no_simulation: None) -> None:
    """A directory where no file can be created (as for root on a read-only mount): exit 4, nothing written."""
    def denied(*_args: Any, **_kwargs: Any) -> Any:
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(cosim.core.runner.tempfile, "mkstemp", denied)
    rc = main(["run", str(SMOKE), "--out", str(tmp_path), "--quiet"])
    err = capsys.readouterr().err
    assert rc == ExitCode.OUTPUT
    assert err.splitlines() == [f"error: {tmp_path}: output directory is not writable (Permission denied)"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(sys.platform == "win32" or not hasattr(__import__("os"), "geteuid"), reason="POSIX permissions")
def test_read_only_directory_is_reported_before_simulating(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], no_simulation: None) -> None:
    """A real directory without write permission (or, for root, sysfs, which refuses new files)."""
    import os

    if os.geteuid() == 0:
        target = Path("/sys")
        if not target.is_dir() or os.access(target, os.W_OK) and _can_create(target):
            pytest.skip("no directory that root cannot write to")
    else:
        target = tmp_path / "ro"
        target.mkdir()
        target.chmod(0o500)
    rc = main(["run", str(SMOKE), "--out", str(target), "--quiet"])
    err = capsys.readouterr().err
    assert rc == ExitCode.OUTPUT
    (line,) = err.splitlines()
    assert line.startswith(f"error: {target}: output directory is not writable ("), line
    assert not (target / "smoke.h5.part").exists()


def _can_create(directory: Path) -> bool:
    try:
        (directory / ".cosim_probe").touch()
    except OSError:
        return False
    (directory / ".cosim_probe").unlink()
    return True


def test_output_under_a_file_is_reported_before_simulating(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], no_simulation: None) -> None:
    """--out below a regular file cannot be created: exit 4."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(["run", str(SMOKE), "--out", str(blocker / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == ExitCode.OUTPUT
    assert err.splitlines()[0].startswith(f"error: {blocker / 'out'}: cannot create the output directory")


def test_existing_result_without_force_is_refused_before_simulating(
        existing: tuple[Path, str], tmp_path: Path, capsys: pytest.CaptureFixture[str], no_simulation: None) -> None:
    """Without --force an existing result is an output error (exit 4), checked first."""
    rc = main(["run", str(N5), "--out", str(tmp_path), "--quiet"])
    assert rc == ExitCode.OUTPUT
    assert "a result already exists" in capsys.readouterr().err


def test_config_error_with_force_touches_nothing(
        existing: tuple[Path, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """An invalid --set with --force: exit 3, the old result and the directory unchanged."""
    rc = main(["run", str(N5), "--out", str(tmp_path), "--force", "--quiet", "--set", "duration_s=-1"])
    assert rc == ExitCode.CONFIG
    assert sorted(p.name for p in tmp_path.iterdir()) == [existing[0].name]


@pytest.mark.parametrize(("config", "loads"), [(SMOKE, True), (CONFIGS / "paper" / "pco_n9.toml", False)],
                         ids=["drone", "pulse_coupled"])
def test_numba_is_loaded_before_the_result_file_exists(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       config: Path, loads: bool) -> None:
    """A drone run pays numba's start-up (~0.7 s) before its .part exists, where a signal exits at once.

    Inside the run a signal waits for the next safe point: had the first kernel call
    paid the start-up there, a signal at that moment would wait that long.
    """
    parts_at_load: list[list[Path]] = []
    real = cosim.core.runner.load_machinery
    monkeypatch.setattr(cosim.core.runner, "load_machinery",
                        lambda: (parts_at_load.append(list(tmp_path.glob("*.part"))), real())[-1])
    run_cli(config, tmp_path, duration=0.5)
    assert parts_at_load == ([[]] if loads else [])  # called once, with no file yet; never for a numba-free model
