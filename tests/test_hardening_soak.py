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
is why the recorder turns it off. Nothing about time is asserted."""

from __future__ import annotations

import sys

import pytest

from benchmarks.soak import recorder_buffer_bytes, soak, summary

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
    """The bound's basis: samples, frames and totals blocks of a recorder, counted from its arrays."""
    import tempfile
    from pathlib import Path

    from cosim.radio.outcomes import N_OUTCOMES
    from cosim.recorder import Recorder
    from cosim.world import DRONE_VARIABLES

    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(Path(tmp) / "x.h5", ["a", "b"], DRONE_VARIABLES, store_outcome_matrix=True,
                       root_attrs={}, flush_rows=100)
        got = recorder_buffer_bytes(rec)
        rec.abort("failed", "test")
    per_row = 8 + 3 * (2 * 3 * 8) + 2 * (2 * 8) + 2 * 1  # time; position, velocity, setpoint; phases; status
    per_frame = 8 + 8 + 4 + 2 + 2 * 1  # start, end, sender, payload, codes
    totals = 2 * N_OUTCOMES * 8  # per agent and outcome, int64
    assert got == 100 * (per_row + per_frame) + totals
