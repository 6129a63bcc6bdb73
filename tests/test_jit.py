"""``jit.watch_compiles``: what the first run's compile notice is built on."""

from __future__ import annotations

import os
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
