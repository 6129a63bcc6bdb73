"""Fill numba's disk cache with the kernels the suite's runs share, in one process, before the workers start.

On a fresh clone every xdist worker (and every worker of the sweeps the tests
start) would compile the same kernels at once; run first, this compiles them
once and the others load them. ``tests/conftest.py`` runs it in the controller
when the package's sources changed since the last warm-up. Each run is half a
simulated second of a shipped config: the kernel families are the kinematic
swarm loop, the quadrotor, the Lighthouse EKF, the per-event radio path
(Gilbert-Elliott bursts), the slotted desync rule and the range-limited medium.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from cosim.cli import main

ROOT = Path(__file__).resolve().parents[1]
BURSTS = ("radio.gilbert_elliott.loss_good=0.0", "radio.gilbert_elliott.loss_bad=1.0",
          "radio.gilbert_elliott.mean_bad_s=1.0", "radio.gilbert_elliott.mean_good_s=9.0")
RUNS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("n5_quincunx.toml", ()),
    ("n5_quincunx.toml", BURSTS),
    ("n5_quincunx.toml", ("firmware.desync_rule=slotted",)),
    ("range_limited_n100.toml", ()),
    ("hover_quadrotor.toml", ()),
    ("hover_lighthouse.toml", ()),
    ("n5_quincunx_quadrotor.toml", ()),
)


def warm_up() -> int:
    """Run every :data:`RUNS` entry for 0.5 s; the first non-zero exit code, else 0."""
    with tempfile.TemporaryDirectory() as out:
        for config, sets in RUNS:
            argv = ["run", str(ROOT / "configs" / config), "--out", out, "--quiet", "--force", "--duration", "0.5"]
            for item in sets:
                argv += ["--set", item]
            code = main(argv)
            if code:
                return code
    return 0


if __name__ == "__main__":
    sys.exit(warm_up())
