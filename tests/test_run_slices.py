"""The runner advances a model in slices (signals and progress between them): the file never depends on them.

The slices follow the wall clock, so they differ from run to run; the tests
force the two extremes (one slice, and the shortest slices) and ask for the
same datasets bit for bit, for every model kind.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

import cosim.core.runner as runner
from cosim.core import interrupt
from tests.conftest import CONFIGS, run_cli
from tests.test_recorder_blocks import datasets

CASES = [
    (CONFIGS / "n5_quincunx.toml", 6.0),  # the swarm loop, which advances to the next SimPy event
    (CONFIGS / "n5_quincunx_quadrotor.toml", 2.0),  # quadrotor + Lighthouse EKF
    (CONFIGS / "paper" / "okeeffe_static_sync.toml", 8.0),  # an ODE solved in segments
    (CONFIGS / "paper" / "pco_n9.toml", 5.0),  # pulse-coupled oscillators
]


def _run(config: Path, duration: float, out: Path) -> dict[str, object]:
    path = run_cli(config, out, seed=11, duration=duration)
    return {k: v for k, v in datasets(path).items() if not k.startswith("provenance")}


@pytest.mark.parametrize(("config", "duration"), CASES, ids=[c.stem for c, _ in CASES])
def test_the_file_is_the_same_in_one_slice_and_in_the_shortest_slices(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, config: Path, duration: float) -> None:
    with monkeypatch.context() as m:
        m.setattr(runner, "FIRST_SLICE_S", float("inf"))
        whole = _run(config, duration, tmp_path / "whole")
    with monkeypatch.context() as m:
        m.setattr(runner, "SLICE_WALL_S", 0.0)  # every slice halves, down to MIN_SLICE_S
        m.setattr(runner, "MIN_SLICE_S", 0.0137)
        sliced = _run(config, duration, tmp_path / "sliced")
    assert whole.keys() == sliced.keys()
    for name, value in whole.items():
        assert repr(value) == repr(sliced[name]), name


class _Clockless:
    """A model whose run only logs where it was asked to stop."""

    def __init__(self) -> None:
        self.now = 0.0
        self.stops: list[float] = []

    def run(self, until_s: float) -> None:
        self.stops.append(until_s)
        self.now = until_s


def test_slices_end_exactly_at_the_duration_and_report_each_stop(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runner, "SLICE_WALL_S", 1e9)  # fast slices: each twice the last
    model, shown = _Clockless(), list[float]()
    runner.run_in_slices(model, 3.0, shown.append)  # type: ignore[arg-type]
    assert model.stops == shown
    assert model.stops[:3] == [0.05, 0.05 + 0.1, 0.05 + 0.1 + 0.2]
    assert model.stops[-1] == 3.0 and sorted(model.stops) == model.stops


def test_a_zero_length_run_is_one_slice_at_zero() -> None:
    model, shown = _Clockless(), list[float]()
    runner.run_in_slices(model, 0.0, shown.append)  # type: ignore[arg-type]
    assert model.stops == shown == [0.0]


def test_a_signal_recorded_in_a_slice_stops_the_run_after_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """The look between slices raises what the handler recorded; no later slice runs."""
    model = _Clockless()
    real_run = model.run

    def run_and_signal(until_s: float) -> None:
        real_run(until_s)
        if len(model.stops) == 2:
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(model, "run", run_and_signal)
    assert interrupt.install()
    try:
        with interrupt.deferring(), pytest.raises(interrupt.Interrupted) as caught:
            runner.run_in_slices(model, 10.0, lambda _t: None)  # type: ignore[arg-type]
    finally:
        interrupt.restore()
    assert caught.value.exit_code == 128 + signal.SIGTERM
    assert len(model.stops) == 2
