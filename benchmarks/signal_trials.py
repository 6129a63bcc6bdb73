"""Randomised signal trials: SIGINT / SIGTERM sent to ``cosim run`` at a random moment, start-up included.

Each trial starts ``cosim run configs/n5_quincunx.toml --duration 100000`` in a fresh output directory,
sends SIGINT or SIGTERM (alternating) after a delay drawn uniformly from [--min-s, --max-s] (seeded),
and checks what the issue asks: exit 130 / 143 within --within-s of the signal, exactly one ``error:``
line on stderr, nothing on stdout, and in the output directory either nothing or one ``.part`` whose
status is ``interrupted``. Until the signal it watches the process's caught-signal mask
(``SigCgt`` in ``/proc/PID/status``, Linux): cosim's handler is in place once SIGTERM is caught
(CPython itself catches only SIGINT), which says how long the interpreter took to reach cosim's
first statement and whether the signal came before it. Prints one line per failed trial and a
summary; exit 1 if any failed.

    .venv/bin/python benchmarks/signal_trials.py --trials 200
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
COSIM = Path(sys.executable).parent / "cosim"
CONFIG = ROOT / "configs" / "n5_quincunx.toml"
CODES: dict[int, int] = {signal.SIGINT: 130, signal.SIGTERM: 143}
POLL_S = 0.002  # how often the caught-signal mask is read until cosim's handler is in place


@dataclass(frozen=True)
class Trial:
    """What one signalled run did."""

    signum: int
    delay_s: float
    returncode: int
    exit_after_s: float
    stdout: str
    stderr: str
    left: dict[str, str]  # file name -> status ("" for a file that is not a .part)
    handler_s: float | None  # start to cosim's handler in place; None: not yet when the signal was sent

    def problems(self, within_s: float) -> list[str]:
        """Every way this trial missed the acceptance; empty if it met it."""
        out = []
        if self.returncode != CODES[self.signum]:
            out.append(f"exit {self.returncode}, expected {CODES[self.signum]}")
        if self.exit_after_s > within_s:
            out.append(f"exited {self.exit_after_s:.2f} s after the signal")
        lines = self.stderr.splitlines()
        if len(lines) != 1 or not lines[0].startswith("error: "):
            out.append(f"stderr is not one error line: {self.stderr[:300]!r}")
        if self.stdout:
            out.append(f"stdout not empty: {self.stdout[:100]!r}")
        if self.left and (len(self.left) != 1 or list(self.left.values()) != ["interrupted"]):
            out.append(f"left {self.left}")
        return out


def part_status(path: Path) -> str:
    """The status attribute of a .part ("" for another file, "unreadable" if HDF5 cannot open it)."""
    if not path.name.endswith(".part"):
        return ""
    try:
        with h5py.File(path, "r") as f:
            return str(f.attrs.get("status", "none"))
    except OSError:
        return "unreadable"


def catches_sigterm(pid: int) -> bool:
    """Whether process ``pid`` has a handler for SIGTERM (its ``SigCgt`` mask; False if it cannot be read)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = next((int(line.split()[1], 16) for line in status.splitlines() if line.startswith("SigCgt:")), 0)
    return bool(mask >> (signal.SIGTERM - 1) & 1)


def wait_for_handler(pid: int, started: float, delay_s: float) -> float | None:
    """Sleep until ``started + delay_s``, noting when ``pid`` first catches SIGTERM (None: not by then)."""
    while time.monotonic() < started + delay_s:
        if catches_sigterm(pid):
            ready = time.monotonic() - started
            time.sleep(max(0.0, started + delay_s - time.monotonic()))
            return ready
        time.sleep(POLL_S)
    return time.monotonic() - started if catches_sigterm(pid) else None


def trial(signum: int, delay_s: float, out: Path, timeout_s: float) -> Trial:
    """Run, signal after ``delay_s``, wait for the exit."""
    started = time.monotonic()
    proc = subprocess.Popen(
        [str(COSIM), "run", str(CONFIG), "--duration", "100000", "--out", str(out), "--quiet"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # as from a terminal
    handler_s = wait_for_handler(proc.pid, started, delay_s)
    proc.send_signal(signum)
    sent = time.monotonic()
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
    after = time.monotonic() - sent
    left = {p.name: part_status(p) for p in out.iterdir()} if out.exists() else {}
    return Trial(signum, delay_s, proc.returncode, after, stdout.decode(), stderr.decode(), left, handler_s)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=200)
    p.add_argument("--min-s", type=float, default=0.2)
    p.add_argument("--max-s", type=float, default=8.0)
    p.add_argument("--within-s", type=float, default=2.0)
    p.add_argument("--seed", type=int, default=15)
    a = p.parse_args()
    delays = np.random.default_rng(a.seed).uniform(a.min_s, a.max_s, a.trials)
    trials: list[Trial] = []
    with tempfile.TemporaryDirectory(prefix="cosim-signals-") as tmp:
        for i, delay in enumerate(delays):
            signum = (signal.SIGINT, signal.SIGTERM)[i % 2]
            t = trial(signum, float(delay), Path(tmp) / f"t{i}", timeout_s=30.0)
            trials.append(t)
            problems = t.problems(a.within_s)
            if problems:
                early = "" if t.handler_s is not None else ", before cosim's handler"
                print(f"trial {i} ({signal.Signals(signum).name} at {delay:.2f} s{early}): {'; '.join(problems)}")
            sys.stdout.flush()
    print(summary(trials, a.within_s))
    return 1 if any(t.problems(a.within_s) for t in trials) else 0


def summary(trials: list[Trial], within_s: float) -> str:
    """Trials met, the slowest exit, and how long start-up took until cosim's handler was in place."""
    met = sum(not t.problems(within_s) for t in trials)
    early = [t for t in trials if t.handler_s is None]
    ready = np.array([t.handler_s for t in trials if t.handler_s is not None])
    startup = (f"cosim's handler in place {1e3 * np.median(ready):.0f} ms after the start (median; max "
               f"{1e3 * ready.max():.0f} ms)" if ready.size else "cosim's handler never seen in place")
    return (f"{met}/{len(trials)} trials met the acceptance (slowest exit "
            f"{max(t.exit_after_s for t in trials):.2f} s after the signal); {startup}; "
            f"{len(early)} signals came before it, {sum(not t.problems(within_s) for t in early)} of them met it")


if __name__ == "__main__":
    raise SystemExit(main())
