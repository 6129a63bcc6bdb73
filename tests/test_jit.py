"""``jit.watch_compiles``: what the first run's compile notice is built on."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosim.core import jit

numba = pytest.importorskip("numba")


def test_watch_compiles_reports_a_compilation_once_with_its_name_and_not_a_second_call() -> None:
    @numba.njit  # not cached: it compiles in this process whatever the disk holds
    def double(x: np.ndarray) -> np.ndarray:
        return 2.0 * x

    started: list[str] = []
    finished: list[tuple[str, float]] = []
    with jit.watch_compiles(started.append, lambda name, s: finished.append((name, s))):
        assert double(np.ones(3)).tolist() == [2.0, 2.0, 2.0]
        double(np.zeros(2))  # same types: no new compilation
    name = f"{double.py_func.__module__}.{double.py_func.__qualname__}"
    assert name.endswith("<locals>.double")
    assert started == [name]
    assert [n for n, _ in finished] == [name] and finished[0][1] > 0.0
    double(np.ones(2, dtype=np.int64))  # outside the block: nothing reported
    assert len(started) == 1 and len(finished) == 1


def test_unliteral_compiles_a_helper_once_for_every_constant_a_caller_passes() -> None:
    def add(x: int, k: int) -> int:
        return x + k

    plain, once = numba.njit(add), jit.unliteral(numba.njit(add))

    def callers(helper):  # two call sites with different constants: numba types each as its own literal
        return numba.njit(lambda x: helper(x, 1) + helper(x, 2))

    assert callers(plain)(10) == callers(once)(10) == 23
    assert len(plain.signatures) == 2
    assert once.signatures == [(numba.int64, numba.int64)]
    assert once(4, 5) == 9  # called from Python: the same compilation
    assert len(once.signatures) == 1


_SAVER = """
import sys
sys.path.insert(0, sys.argv[1])
from numba.core import event
import kern
print(kern.one._cache.cache_path, flush=True)
sys.stdin.readline()
class Compiled(event.Listener):
    def on_start(self, ev): pass
    def on_end(self, ev): print("compiled", flush=True)  # numba saves to the disk cache right after
with event.install_listener("numba:compile", Compiled()):
    assert kern.one(1.0) == 2.0
"""


def test_a_save_to_the_disk_cache_waits_while_another_process_reads_the_folder(tmp_path: Path) -> None:
    (tmp_path / "kern.py").write_text("from cosim.core.jit import jit\n\n\n@jit\ndef one(x):\n    return x + 1.0\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    saver = subprocess.Popen([sys.executable, "-c", _SAVER, str(tmp_path)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, env=env)
    assert saver.stdin is not None and saver.stdout is not None
    folder = Path(saver.stdout.readline().strip())
    folder.mkdir(parents=True, exist_ok=True)
    with jit._folder_lock(str(folder), exclusive=False):  # as a process loading from the cache holds it
        saver.stdin.write("go\n")
        saver.stdin.flush()
        assert saver.stdout.readline() == "compiled\n"
        saver.poll()
        time.sleep(0.5)  # unlocked, the save takes milliseconds: give it the time to be wrong
        assert not list(folder.glob("*.nbi")) and saver.returncode is None
    assert saver.wait(timeout=120) == 0
    assert len(list(folder.glob("kern.one-*.nbi"))) == 1 and len(list(folder.glob("kern.one-*.nbc"))) == 1


def test_every_kernel_is_written_in_the_kernel_sources() -> None:
    """A kernel defined outside jit.KERNEL_SOURCES would keep a stale cached copy when those files change."""
    package = Path(jit.__file__).resolve().parents[1]
    stamped = {f.relative_to(package).as_posix() for entry in jit.KERNEL_SOURCES
               for f in ([package / entry] if entry.endswith(".py") else (package / entry).rglob("*.py"))}
    defining = {f.relative_to(package).as_posix() for f in package.rglob("*.py")
                if any(mark in f.read_text(encoding="utf-8") for mark in ("@jit\n", "@internal\n", "@unliteral\n"))}
    assert "firmware/kernels.py" in defining and "radio/kernels.py" in defining
    assert defining <= stamped, sorted(defining - stamped)


COMPILES_SINE = """
import sys
import numpy as np
from numba.core import event
from cosim.firmware.coupling import sine_response
with event.install_recorder("numba:compile") as rec:
    sine_response(np.zeros(2), np.ones(2), np.full(2, 0.1))
import cosim
assert cosim.__file__.startswith(sys.argv[1]), cosim.__file__
print(len(rec.buffer))
"""


@pytest.mark.slow
def test_a_cached_kernel_compiles_again_when_another_kernel_source_changes(tmp_path: Path) -> None:
    """numba alone checks a kernel against its own file; cosim's cache also against every kernel source."""
    copy = tmp_path / "cosim"
    shutil.copytree(Path(jit.__file__).resolve().parents[1], copy,
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "NUMBA_CACHE_DIR": str(tmp_path / "numba")}

    def compiles() -> bool:
        done = subprocess.run([sys.executable, "-c", COMPILES_SINE, str(copy)], env=env, cwd=tmp_path,
                              capture_output=True, text=True, check=True, timeout=300)
        return int(done.stdout.split()[-1]) > 0

    assert compiles() and not compiles()  # the second process loads it from the disk cache
    other = copy / "radio" / "outcomes.py"  # not the kernel's file: the kernel's own stamp does not change
    other.write_text(other.read_text(encoding="utf-8") + "\n# edited\n", encoding="utf-8")
    assert compiles() and not compiles()
