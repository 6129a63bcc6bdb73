"""Short soak (the CI version of ``benchmarks/soak.py``): memory stops growing once the recorder's blocks are full.

N = 20 kinematic drones on the physical medium for 120 simulated seconds,
RSS sampled every 5 s. Samples are recorded at 200 Hz so that a block of
1024 samples is written every 5.12 s: the 60 s after the warm-up see about
twelve sample blocks and twelve frame blocks (200 frames/s), so a leak per
written block shows. The warm-up (60 s) covers the first full block of every
buffer, after which the recorder allocates nothing new: the growth from there
on must stay within the recorder's buffers once more (for HDF5's and
h5py's transient conversion and compression buffers, each at most a block)
plus 4 MiB of allocator slack. With HDF5's raw-data chunk cache on, RSS grew
by about one block per flush here (13.8 MiB against a 7.6 MiB bound), which
is why the recorder turns it off. Nothing about time is asserted.

That run writes too few chunks to see the slower growth of HDF5's metadata
cache (~250 B of chunk-index nodes kept per chunk written, ~10 MiB in the
N = 50 hour), so a second test writes 15000 one-chunk blocks
through one recorder and bounds the C heap in use."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from benchmarks.soak import heap_bytes, soak, summary

N, DURATION_S, EVERY_S, WARMUP_S = 20, 120.0, 5.0, 60.0
SAMPLE_RATE_HZ = 200.0
SLACK_MIB = 4.0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RSS from /proc/self/statm")
def test_rss_after_the_warm_up_stays_within_the_recorder_buffers() -> None:
    """Growth after the warm-up <= 2 x the recorder's buffer bytes + 4 MiB; the run completes."""
    curve, report = soak(N, DURATION_S, EVERY_S, extra=[f"record.sample_rate_hz={SAMPLE_RATE_HZ}"])
    assert report["status"] == "complete" and report["n_frames"] > 0.9 * N * 10 * DURATION_S
    assert curve.sim_s[-1] == pytest.approx(DURATION_S - EVERY_S) or curve.sim_s[-1] == DURATION_S
    stats = summary(curve, WARMUP_S)
    bound_mib = 2 * curve.buffer_mib + SLACK_MIB
    assert 0 < curve.buffer_mib < 50
    assert stats["growth_after_warmup_mib"] <= bound_mib, (stats, bound_mib, curve.rss_mib)


def test_buffer_bytes_count_every_block() -> None:
    """The bound's basis: samples, frames and totals blocks of a recorder, counted from its arrays; the link tail."""
    from cosim.core.world import DRONE_VARIABLES
    from cosim.io.links import CHUNK_ROWS
    from cosim.io.recorder import Recorder
    from cosim.radio.outcomes import N_OUTCOMES

    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(Path(tmp) / "x.h5", ["a", "b"], DRONE_VARIABLES, store_outcome_matrix=True,
                       root_attrs={}, flush_rows=100)
        got = rec.buffer_bytes()
        rec.abort("failed", "test")
    per_row = 8 + 3 * (2 * 3 * 8) + 2 * (2 * 8) + 2 * 1  # time; position, velocity, setpoint; phases; status
    per_frame = 8 + 8 + 4 + 2 + 8 + 2 * (4 + 1)  # start, end, sender, payload, CSR pointer, 2 cells (receiver, code)
    totals = 2 * N_OUTCOMES * 8  # per agent and outcome, int64
    link_tail = CHUNK_ROWS * 5 * 8  # less than a chunk of window, sender, receiver, heard, delivered
    assert got == 100 * (per_row + per_frame) + 8 + totals + link_tail  # + the pointer past the last frame


@pytest.mark.skipif(heap_bytes() is None, reason="needs glibc's mallinfo2 (Linux, glibc >= 2.33)")
def test_heap_stays_flat_while_the_chunk_indexes_grow() -> None:
    """750 blocks of 4 rows (15000 chunks): from block 250 on the heap in use grows < 1 MiB.

    With HDF5's default metadata cache every chunk-index node stays in memory:
    +3.8 MiB over the measured span (~380 B per chunk); with the recorder's
    fixed-size cache +0.05 MiB.
    """
    from cosim.core.world import DRONE_VARIABLES
    from cosim.io.recorder import Recorder

    rows, blocks, n = 4, 750, 2
    rng = np.random.default_rng(1)
    values = {v.name: rng.random((n, 3) if v.dims == ("agent", "axis") else n).astype(v.dtype)
              for v in DRONE_VARIABLES}
    codes = np.zeros(n, dtype=np.int8)
    used: dict[int, int] = {}  # block -> heap bytes in use (never None here: see skipif)
    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(Path(tmp) / "x.h5", ["a", "b"], DRONE_VARIABLES, store_outcome_matrix=True,
                       root_attrs={}, flush_rows=rows)
        for k in range(rows * blocks):
            if k % (rows * 250) == 0:
                used[k // rows] = heap_bytes() or 0
            rec.sample(k * 0.01, values)
            rec.frame(k * 0.01, k * 0.01 + 1e-4, k % n, 18, codes)
        used[blocks] = heap_bytes() or 0
        rec.finish({})
    assert rec.n_samples == rec.n_frames == rows * blocks
    assert used[blocks] - used[250] < 2**20, {b: u / 2**20 for b, u in used.items()}
