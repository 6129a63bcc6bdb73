"""What the first run after an install spends compiling: CPU seconds per numba kernel.

    .venv/bin/python benchmarks/compile_times.py [CONFIG] [--set KEY=VALUE]... [--one-process] [--json]

Runs ``cosim run CONFIG`` (default ``configs/n5_quincunx.toml``) twice, each in a
fresh interpreter, with ``NUMBA_CACHE_DIR`` pointing at a new empty folder:
the first run compiles every kernel it calls (the README quick start on a fresh
clone), the second loads them from that cache. Prints, per top-level kernel,
the CPU seconds of its compilation in the run's own process (the kernels it
calls are compiled inside it), then both runs' total CPU and wall seconds. As
``cosim run`` does, the first run lets a helper process compile ``receive``
(:mod:`cosim.core.compile_helper`), whose CPU is not in the table;
``--one-process`` compiles everything in the run's process. The CPU seconds do
not depend on what else the machine runs; the wall seconds do.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = ROOT / "configs" / "n5_quincunx.toml"


def child(config: str, sets: list[str], helper: bool) -> dict[str, Any]:
    """One ``cosim run`` in this process (``helper``: as the CLI runs it); the CPU seconds of its compilations."""
    cpu0, wall0 = time.process_time(), time.perf_counter()
    from cosim.config.loader import load_config
    from cosim.core.jit import watch_compiles
    from cosim.core.runner import run

    import_cpu_s = time.process_time() - cpu0
    compiles: dict[str, list[float]] = defaultdict(list)
    loaded = load_config(config, sets)
    with tempfile.TemporaryDirectory() as out, watch_compiles(lambda _name: None,
                                                              lambda name, s: compiles[name].append(s)):
        run(loaded, Path(out), progress=helper)  # stderr is a pipe: no progress bar, only the helper
    return {"import_cpu_s": import_cpu_s, "total_cpu_s": time.process_time() - cpu0,
            "wall_s": time.perf_counter() - wall0,
            "compiles": {name: times for name, times in sorted(compiles.items(), key=lambda kv: -sum(kv[1]))}}


def measure(config: str, sets: list[str], cache_dir: str, helper: bool) -> dict[str, Any]:
    """``child`` in a fresh interpreter with ``NUMBA_CACHE_DIR=cache_dir``."""
    argv = [sys.executable, __file__, config, "--child", *(f"--set={s}" for s in sets),
            *(() if helper else ("--one-process",))]
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    done = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        sys.exit(f"{' '.join(argv)} failed (exit {done.returncode}):\n{done.stderr}")
    return dict(json.loads(done.stdout.splitlines()[-1]))


def report(cold: dict[str, Any], warm: dict[str, Any]) -> list[str]:
    """The table: kernel, compilations, CPU seconds; then the totals of both runs."""
    compiles: dict[str, list[float]] = cold["compiles"]
    lines = ["| kernel | compilations | compile CPU s |", "|---|---:|---:|"]
    lines += [f"| `{name}` | {len(times)} | {sum(times):.1f} |" for name, times in compiles.items()]
    total = sum(sum(t) for t in compiles.values())
    count = sum(len(t) for t in compiles.values())
    lines += [f"| **all** | {count} | **{total:.1f}** |", "",
              f"first run (empty cache): {cold['total_cpu_s']:.1f} CPU-s, of which compiling {total:.1f}, "
              f"{cold['wall_s']:.1f} s wall; second run (cache filled): {warm['total_cpu_s']:.1f} CPU-s, "
              f"{warm['wall_s']:.1f} s wall, {len(warm['compiles'])} kernels compiled"]
    return lines


def main(argv: list[str] | None = None) -> int:
    """Measure the cold and the warm run; print the table (or one JSON object)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default=str(DEFAULT_CONFIG))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--one-process", action="store_true", help="no helper process: compile all in the run's own")
    p.add_argument("--json", action="store_true")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        print(json.dumps(child(a.config, a.set, not a.one_process)))
        return 0
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        cold = measure(a.config, a.set, cache, not a.one_process)
        warm = measure(a.config, a.set, cache, not a.one_process)
    if a.json:
        print(json.dumps({"config": a.config, "set": a.set, "one_process": a.one_process, "cold": cold, "warm": warm}))
    else:
        print("\n".join(report(cold, warm)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
