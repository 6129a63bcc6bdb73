"""``compile_helper``: the first run's second process, started only when it can pay, ended on a signal."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from cosim.config.loader import load_config
from cosim.core import compile_helper, interrupt, jit
from cosim.firmware import kernels

ROOT = Path(__file__).resolve().parents[1]
QUICK_START = ROOT / "configs" / "n5_quincunx.toml"
pytest.importorskip("numba")
if not jit.COMPILES:
    pytest.skip("numba compiles nothing (NUMBA_DISABLE_JIT)", allow_module_level=True)


def _sleeper() -> compile_helper.Helper:
    return compile_helper.Helper(subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"]))


def test_nothing_starts_when_the_cache_holds_receive() -> None:
    assert jit.in_disk_cache(kernels.receive)  # the suite's warm-up compiled it
    assert compile_helper.start(load_config(QUICK_START, []).config) is None


@pytest.mark.parametrize("sets", [["firmware.phase_response='ms_jump:jump'"], ["model='pulse_coupled'"]])
def test_nothing_starts_for_a_user_rule_or_a_model_without_the_swarm_loop(monkeypatch: pytest.MonkeyPatch,
                                                                          sets: list[str]) -> None:
    monkeypatch.setattr(jit, "in_disk_cache", lambda _kernel: False)
    monkeypatch.syspath_prepend(str(ROOT / "examples"))
    assert compile_helper.start(load_config(QUICK_START, sets).config) is None


def test_a_cold_cache_starts_the_helper_and_the_receive_load_waits_for_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(jit, "in_disk_cache", lambda _kernel: False)
    monkeypatch.setattr(jit, "_WAITS", {})
    helper = compile_helper.start(load_config(QUICK_START, []).config)
    assert helper is not None and helper.proc.poll() is None
    assert jit._WAITS[kernels.receive.py_func] == helper.wait
    helper.stop()
    assert helper.proc.returncode is not None


def test_wait_returns_when_the_helper_is_done_and_ends_it_on_a_signal(monkeypatch: pytest.MonkeyPatch) -> None:
    done = compile_helper.Helper(subprocess.Popen([sys.executable, "-c", "pass"]))
    done.wait()
    assert done.proc.returncode == 0
    sleeping = _sleeper()
    monkeypatch.setattr(interrupt, "pending", lambda: 15)
    sleeping.wait()
    assert sleeping.proc.returncode == -9  # killed, not waited for the minute


def test_the_helper_ends_when_the_run_that_started_it_is_gone(tmp_path: Path) -> None:
    """The run's end of the pipe closes (it exited, even by os._exit): the helper stops before it saves receive."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    helper = subprocess.Popen([sys.executable, "-m", "cosim.core.compile_helper"], stdin=subprocess.PIPE, env=env)
    assert helper.stdin is not None
    helper.stdin.write(load_config(QUICK_START, []).config.model_dump_json().encode() + b"\n")
    helper.stdin.close()
    assert helper.wait(timeout=300) == 0
    assert not list(tmp_path.rglob("kernels.receive-*"))


_CHILD = """
import json, sys, tempfile
from pathlib import Path
from numba.core import event
from cosim.config.loader import load_config
from cosim.core.runner import run
names = []
class Names(event.Listener):
    def on_start(self, ev): names.append(ev.data["dispatcher"].py_func.__qualname__)
    def on_end(self, ev): pass
with event.install_listener("numba:compile", Names()):
    run(load_config(sys.argv[1], ["duration_s=2.0", "seed=3"]), Path(sys.argv[2]), progress=sys.argv[3] == "1")
print(json.dumps(names))
"""


@pytest.mark.slow
def test_a_cold_first_run_with_the_helper_loads_receive_and_writes_the_same_file(tmp_path: Path) -> None:
    """The process compiles every kernel but receive, which the helper built; the file is that of the suite's build."""
    def cosim_run(out: str, cache: Path | None, progress: bool) -> list[str]:
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        env.update({} if cache is None else {"NUMBA_CACHE_DIR": str(cache)})
        done = subprocess.run([sys.executable, "-c", _CHILD, str(QUICK_START), str(tmp_path / out), str(int(progress))],
                              env=env, capture_output=True, text=True, check=True, timeout=900)
        return list(json.loads(done.stdout.splitlines()[-1]))

    cold = cosim_run("cold", tmp_path / "cache", True)
    assert "run" in cold and "receive" not in cold
    assert cosim_run("warm", None, False) == []  # the suite's cache, built in one process by its warm-up
    with h5py.File(tmp_path / "cold" / "n5_quincunx.h5") as a, h5py.File(tmp_path / "warm" / "n5_quincunx.h5") as b:
        for name in ("phase", "position", "radio/tx_start", "radio/outcome"):
            assert np.array_equal(a[name][()], b[name][()]), name
