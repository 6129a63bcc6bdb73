"""The first run's compile on two cores: a helper process compiles the receive kernel meanwhile.

On an empty numba cache, the first swarm-loop call compiles
:func:`cosim.firmware.loop_kernels.run` with every kernel it calls, one after
the other in one process; :func:`cosim.firmware.kernels.receive` (the phase
response, swarming law, smoothing, setpoint and desync rules) is about 40 % of
it and comes last. :func:`start` launches ``python -m cosim.core.compile_helper``,
which builds the same :class:`~cosim.core.world.World` and compiles ``receive``
for the types the loop calls it with, into the same disk cache, while this
process compiles the rest. When this process's compile reaches ``receive`` it
waits for the helper and loads its build from the cache (or, if the helper
failed or compiled other types, compiles it as before). Both processes run the
same source through the same compiler, so the code and the results are the
same either way.

Only when it can pay: a drone run, numba compiling, a second CPU, built-in rules,
and ``receive`` not in the cache yet (a warm run starts nothing).
"""

from __future__ import annotations

import atexit
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

import cosim
from cosim.config.models import Model, SimConfig
from cosim.core import interrupt, jit
from cosim.core.world import World
from cosim.firmware import bound, rules
from cosim.firmware.app import rules_of

WAIT_S = 600.0
"""The longest this process waits for the helper before it compiles ``receive`` itself."""
POLL_S = 0.02


class Helper:
    """The running helper process; :meth:`wait` blocks until it is done (or gone)."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        self.proc = proc

    def wait(self) -> None:
        """Until the helper exits; a recorded signal (:func:`interrupt.pending`) or :data:`WAIT_S` ends it first."""
        deadline = time.monotonic() + WAIT_S
        while self.proc.poll() is None:
            if interrupt.pending() is not None or time.monotonic() > deadline:
                self.stop()
                return
            time.sleep(POLL_S)

    def stop(self) -> None:
        """End the helper if it still runs (what it saved to the cache stays: each entry is complete)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdin is not None:
            self.proc.stdin.close()


def start(cfg: SimConfig) -> Helper | None:
    """Start the helper for ``cfg`` if its compile can pay (see the module docstring); else None."""
    if not _pays(cfg):
        return None
    here = str(Path(cosim.__file__).resolve().parents[1])  # the helper imports this very cosim
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p)}
    proc = subprocess.Popen([sys.executable, "-m", __name__], stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env)
    assert proc.stdin is not None
    proc.stdin.write(cfg.model_dump_json().encode() + b"\n")
    proc.stdin.flush()  # and kept open: the helper ends when this process does, however it ends (os._exit too)
    helper = Helper(proc)
    jit.wait_before_loading(_receive(cfg), helper.wait)
    atexit.register(helper.stop)
    return helper


def _pays(cfg: SimConfig) -> bool:
    named = (cfg.firmware.phase_response, cfg.swarming.law, cfg.firmware.desync_rule, cfg.firmware.tx_schedule)
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return (cfg.model == Model.DRONE and jit.COMPILES and cpus > 1
            and not any(rules.is_qualified(str(name)) for name in named) and not jit.in_disk_cache(_receive(cfg)))


def _receive(cfg: SimConfig) -> Any:
    """The receive kernel of ``cfg``'s rule set (:func:`cosim.firmware.bound.kernels_for`)."""
    return bound.kernels_for(rules_of(cfg)).receive


def compile_receive(cfg: SimConfig) -> None:
    """Build ``cfg``'s world and compile its receive kernel for the types both radio paths call it with."""
    import numba

    fw = World(cfg, 0).firmware
    receivers = np.empty(0, dtype=np.int64)  # the delivered receivers (a slice of the loop's scratch row)
    f8, i8 = numba.float64, numba.int64
    # receive(idx, t, t_sent, theta, x, y, sender, pred, est, d, p, s, rearm) (cosim.firmware.kernels.receive)
    receive = _receive(cfg)
    receive.compile((numba.typeof(receivers), f8, f8, f8, f8, f8, i8, i8, numba.typeof(fw.position_estimate()),
                     numba.typeof(fw.kernel_drones), numba.typeof(fw.params), numba.typeof(fw.kernel_slots),
                     numba.typeof(fw.rearm_buffer)))


def _exit_with_the_run() -> None:
    """End this process once the run that started it is gone (its end of the stdin pipe closed)."""
    sys.stdin.read()
    os._exit(0)


if __name__ == "__main__":
    config = SimConfig.model_validate_json(sys.stdin.readline())
    threading.Thread(target=_exit_with_the_run, daemon=True).start()
    compile_receive(config)
