"""Shared fixtures: the repository's configs and an in-process ``cosim run``."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from cosim.cli import main

# The suite starts many Python processes (xdist and sweep workers, CLI runs, notebook kernels); with
# bytecode writing off (PYTHONDONTWRITEBYTECODE, as some CI images set it) each would compile every module
# it imports from source again: ~2.7 CPU-s for cosim's imports. They write the caches once and reuse them.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False
ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
# run configs only: sweep specs and safety envelopes have their own formats and tests
SHIPPED_CONFIGS = sorted(p for p in CONFIGS.rglob("*.toml")
                         if "sweeps" not in p.parts and not p.name.startswith("envelope"))

RunFn = Callable[..., Path]
WARM_UP_KEY = "cosim/kernel-warm-up"


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session: pytest.Session) -> None:
    """In an xdist controller, compile the shared kernels once before the workers start.

    Skipped when cosim's sources, Python and numba are those of the last
    warm-up (the stamp in pytest's cache): numba's cache then holds them.
    """
    config = session.config
    cache = getattr(config, "cache", None)
    if hasattr(config, "workerinput") or config.pluginmanager.getplugin("dsession") is None or cache is None:
        return
    stamp = _source_stamp()
    if cache.get(WARM_UP_KEY, None) != stamp:
        print("compiling the kernels the workers share, once per source change ...", file=sys.stderr, flush=True)
        done = subprocess.run([sys.executable, str(ROOT / "tests" / "warm_up_kernels.py")], check=False)
        if done.returncode == 0:  # else the tests that run those configs report why
            cache.set(WARM_UP_KEY, stamp)


def _source_stamp() -> str:
    """A digest of what numba's cache depends on: each source's path, size and mtime, Python, numba."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        numba_version = version("numba")
    except PackageNotFoundError:
        numba_version = "none"
    digest = hashlib.sha256(f"{sys.version} {numba_version}".encode())
    for path in sorted((ROOT / "cosim").rglob("*.py")):
        st = path.stat()
        digest.update(f"{path.relative_to(ROOT)} {st.st_size} {st.st_mtime_ns}\n".encode())
    return digest.hexdigest()


def run_cli(config: Path, out: Path, *sets: str, seed: int | None = None, duration: float | None = None,
            capsys: pytest.CaptureFixture[str] | None = None) -> Path:
    """Run ``cosim run`` in-process with --json and return the result path."""
    argv = ["run", str(config), "--out", str(out), "--quiet", "--json", "--force"]
    for item in sets:
        argv += ["--set", item]
    if seed is not None:
        argv += ["--seed", str(seed)]
    if duration is not None:
        argv += ["--duration", str(duration)]
    code = main(argv)
    assert code == 0, f"cosim {' '.join(argv)} exited {code}"
    if capsys is not None:
        return Path(json.loads(capsys.readouterr().out)["output"])
    return out / f"{_name_of(config, sets)}.h5"


def poke_at(at_s: float, poke: Callable[[Any], None]) -> Callable[[Any, float], None]:
    """A replacement for ``World.run`` that stops at ``at_s`` once, calls ``poke(world)``, and goes on.

    The runner advances in slices (cosim.core.runner.run_in_slices); this stops inside the slice
    that reaches ``at_s``, as a fault at that time would.
    """
    from cosim.core.world import World

    real = World.run

    def run(self: Any, until_s: float) -> None:
        if self.now < at_s <= until_s:
            real(self, at_s)
            poke(self)
        if until_s > self.now or until_s == 0.0:
            real(self, until_s)

    return run


def _name_of(config: Path, sets: tuple[str, ...]) -> str:
    import tomllib

    for item in sets:
        if item.startswith("name="):
            return item.split("=", 1)[1].strip('"')
    return tomllib.loads(config.read_text()).get("name", "run")


@pytest.fixture
def run(tmp_path: Path) -> RunFn:
    """``run(config, *sets, seed=, duration=)`` -> path of the complete result."""
    def _run(config: Path, *sets: str, seed: int | None = None, duration: float | None = None) -> Path:
        return run_cli(config, tmp_path, *sets, seed=seed, duration=duration)
    return _run
