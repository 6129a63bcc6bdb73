"""The config is the one gate: every case issue 15 found is exit 3 up front, one line, or a clean run / exit 1.

Each case is a small file run in-process through ``cosim run``; a refused one leaves no output
directory. The end-of-run rule for events is held in both directions: a file's event after its
own end is refused, an explicitly shortened run keeps the later events and names them.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest

from cosim.cli import ExitCode, main
from cosim.config.loader import ConfigError
from cosim.estimation.lighthouse_estimator import LighthouseEstimator
from cosim.io.results import open_events, read_attrs
from cosim.sweep.spec import build_config
from tests.conftest import CONFIGS

SMOKE = CONFIGS / "smoke.toml"
QUADROTOR_EKF = '[dynamics]\nmodel = "quadrotor"\n[estimator]\nmodel = "lighthouse_ekf"\n'
REFUSED = {  # case: (file text after name = "case", the dotted key named, what the line says)
    "swarming.a-nan": ("[swarming]\na = nan\n", "swarming.a", "finite number (got nan)"),
    "swarming.b-inf": ("[swarming]\nb = inf\n", "swarming.b", "finite number (got inf)"),
    "center_m-nan": ("[formation]\ncenter_m = [nan, 0.0]\n", "formation.center_m.0", "finite number (got nan)"),
    "positions-3.4e38": ('[formation]\nkind = "explicit"\npositions_m = [[3.4e38, 0.0, 0.0], [1.0, 0.0, 0.0]]\n',
                         "formation.positions_m.0.0", "less than or equal to 100000 (got 3.4e+38)"),
    "quadrotor-step-1e-4": ('[dynamics]\nmodel = "quadrotor"\nstep_s = 1e-4\n', "dynamics",
                            "dynamics.step_s (0.0001 s) must be a whole number of attitude-loop ticks"),
    "event-500s-in-90s": ('duration_s = 90.0\n[[events]]\nat_s = 500.0\nkind = "fail"\ndrone = "cf2"\n',
                          "events.0.at_s", "not before the end of the run (duration_s = 90 s)"),
    "natural_frequency-1e9": ("[oscillator]\nnatural_frequency_hz = 1e9\n", "oscillator.natural_frequency_hz",
                              "less than or equal to 1000 (got 1000000000.0)"),
    "ekf-wind-1e6": (QUADROTOR_EKF + "[dynamics.disturbances]\nwind_mean_m_s = [1e6, 0.0, 0.0]\n",
                     "dynamics.disturbances.wind_mean_m_s.0", "less than or equal to 50 (got 1000000.0)"),
}


def refused_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], config: Path, *sets: str) -> str:
    """``cosim run CONFIG --set ...``: exit 3, nothing written, exactly one ``error:`` line (returned)."""
    argv = ["run", str(config), "--out", str(tmp_path / "out"), "--quiet"]
    for item in sets:
        argv += ["--set", item]
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == ExitCode.CONFIG, err
    assert out == "" and not (tmp_path / "out").exists()
    (line,) = err.splitlines()
    assert line.startswith(f"error: {config}: ") and "Traceback" not in line
    return line


@pytest.mark.parametrize("case", REFUSED)
def test_each_found_case_is_exit_3_up_front_naming_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                           case: str) -> None:
    """nan/inf, 3.4e38 positions, a quadrotor step of 1e-4 s, an event beyond the run, 1e9 Hz, 1e6 m/s wind."""
    text, key, says = REFUSED[case]
    config = tmp_path / "case.toml"
    config.write_text(f'name = "case"\n{text}')
    line = refused_line(tmp_path, capsys, config)
    assert line.startswith(f"error: {config}: {key}: "), line
    assert says in line, line


@pytest.mark.parametrize(("text", "says"), [
    ("", "the file sets nothing"),
    ("# only a comment\n", "the file sets nothing"),
    ("v = " + "[" * 100_000 + "]" * 100_000 + "\n", "invalid TOML: arrays or tables nested too deeply"),
], ids=["empty", "comment-only", "100k-deep"])
def test_empty_and_deep_files_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str,
                                           says: str) -> None:
    """An empty file does not run 60 s of defaults; a 100k-deep array is no RecursionError."""
    config = tmp_path / "case.toml"
    config.write_text(text)
    assert says in refused_line(tmp_path, capsys, config)


@pytest.mark.parametrize("item", ["events.².at_s=1", "events.9.at_s=1"])
def test_a_set_key_that_cannot_be_reached_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                      item: str) -> None:
    """``--set 'events.².at_s=1'`` ("²" is a digit to str.isdigit, not an index) names the key it could not reach."""
    line = refused_line(tmp_path, capsys, SMOKE, item)
    assert "--set cannot descend into this key" in line and repr(item) in line


# -- events and the end of the run ------------------------------------------------------------


def run_smoke(tmp_path: Path, capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[Path, str]:
    """``cosim run smoke.toml ARGV`` (exit 0 asserted); the result and stderr."""
    code = main(["run", str(SMOKE), "--out", str(tmp_path), "--json", *argv])
    out, err = capsys.readouterr()
    assert code == ExitCode.OK, err
    return Path(json.loads(out)["output"]), err


def test_a_shortened_run_keeps_the_later_event_and_names_it(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """smoke.toml fails cf2 at 3 s; ``--duration 1`` runs, the event never happens, the result says so."""
    path, _ = run_smoke(tmp_path, capsys, "--duration", "1")
    assert read_attrs(path)["events_after_end"] == "events.0 (fail cf2 at 3 s)"
    assert "fail" not in open_events(path)["kind"].values.tolist()
    code = main(["validate", str(SMOKE), "--set", "duration_s=1"])
    assert code == ExitCode.OK
    assert capsys.readouterr().out.rstrip().endswith("; after the end, never happening: events.0 (fail cf2 at 3 s)")


def test_an_event_inside_the_run_happens_and_none_is_named(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """The same event moved to 0.5 s inside a 1 s run: it is logged, and nothing is after the end."""
    path, _ = run_smoke(tmp_path, capsys, "--duration", "1", "--set", "events.0.at_s=0.5")
    assert read_attrs(path)["events_after_end"] == "none"
    events = open_events(path)
    fails = events["time"].values[np.asarray(events["kind"].values == "fail")]
    assert fails.tolist() == [0.5]


@pytest.mark.parametrize(("sets", "key_says"), [
    (("events.0.at_s=500",), "not before the end of the run (duration_s = 5 s)"),  # beyond the file's own end
    (("events.0.at_s=5",), "not before the end of the run (duration_s = 5 s)"),  # at the end: the run stops first
    (("duration_s=2", "events.0.at_s=6"), "(duration_s = 5 s, as the file writes it)"),  # beyond both ends
    (("duration_s=8", "events.0.at_s=9"), "not before the end of the run (duration_s = 8 s)"),  # lengthened
])
def test_an_event_the_run_never_reaches_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   sets: tuple[str, ...], key_says: str) -> None:
    """An event is refused unless it happens before the run's end, or before the file's when --set shortens it."""
    line = refused_line(tmp_path, capsys, SMOKE, *sets)
    assert line.startswith(f"error: {SMOKE}: events.0.at_s: ") and key_says in line, line


def test_a_lengthened_run_takes_a_later_event(capsys: pytest.CaptureFixture[str]) -> None:
    """``duration_s=8`` and an event at 7 s validate: the rule follows the run's end, not the file's."""
    assert main(["validate", str(SMOKE), "--set", "duration_s=8", "--set", "events.0.at_s=7"]) == ExitCode.OK
    assert capsys.readouterr().out.rstrip().endswith("physical medium)")


def test_a_sweep_axis_shortens_like_set(tmp_path: Path) -> None:
    """The sweep builds each run through the same rule: shortening keeps the event, a late one is refused."""
    text = SMOKE.read_text()
    cfg = build_config(text, "smoke.toml", ["duration_s=1.0"]).config
    assert cfg.duration_s == 1.0 and [e.at_s for e in cfg.events] == [3.0]
    with pytest.raises(ConfigError) as info:
        build_config(text, "smoke.toml", ["events.0.at_s=7.0"])
    (line,) = info.value.lines
    assert line.startswith("smoke.toml: events.0.at_s: not before the end of the run (duration_s = 5 s)")


# -- numerical failures name drone, quantity and time -----------------------------------------


def test_a_swarmalator_blow_up_is_one_line_naming_agent_quantity_time(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """A right-hand side whose velocity of cf2 is NaN: exit 1, one line naming it, no RuntimeWarning noise."""
    import cosim.models.swarmalator as module

    real = module.swarmalator_rhs

    def poisoned(x: np.ndarray, theta: np.ndarray, *args: object) -> tuple[np.ndarray, np.ndarray]:
        xdot, thetadot = real(x, theta, *args)
        xdot[1] = np.nan
        return xdot, thetadot

    monkeypatch.setattr(module, "swarmalator_rhs", poisoned)
    config = tmp_path / "case.toml"
    config.write_text('name = "case"\nmodel = "swarmalator"\nduration_s = 1.0\n[swarmalator]\nn = 3\n')
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a RuntimeWarning would fail the run
        code = main(["run", str(config), "--out", str(tmp_path / "out"), "--quiet"])
    (line,) = capsys.readouterr().err.splitlines()
    assert code == ExitCode.RUN_FAILED, line
    assert line.startswith("error: simulation stopped: t = "), line
    assert "of agent cf2 is not finite" in line, line


def _poisoned_tick(poison: str) -> type[LighthouseEstimator]:
    """The estimator with its kernel call failing from 0.5 s on: a ZeroDivisionError, or NaN in P."""

    class Poisoned(LighthouseEstimator):
        def _advance(self, t: float) -> None:
            if t >= 0.5:
                real = self._tick

                def tick() -> bool:
                    if poison == "nan":  # before the kernel, whose own finiteness check must find it
                        self.P[1, 4, 4] = np.nan
                        return bool(real())
                    real()
                    raise ZeroDivisionError("float division by zero")

                self._tick = tick  # type: ignore[method-assign]
            super()._advance(t)

    return Poisoned


@pytest.mark.parametrize(("poison", "says"), [
    ("nan", "t = 0.5 s: EKF covariance of agent cf2 is not finite (the filter diverged)"),
    ("zero", "t = 0.5 s: EKF update of agent "),
])
def test_an_ekf_failure_is_exit_1_naming_drone_quantity_time(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        poison: str, says: str) -> None:
    """A non-finite covariance or a ZeroDivisionError in the kernel ends the run with one line, the .part kept."""
    import cosim.estimation.lighthouse_estimator as module  # the world imports the class from here when it builds

    monkeypatch.setattr(module, "LighthouseEstimator", _poisoned_tick(poison))
    config = tmp_path / "case.toml"
    config.write_text('name = "case"\nduration_s = 1.0\n[formation]\nkind = "line"\ncount = 2\n'
                      '[estimator]\nmodel = "lighthouse_ekf"\n')
    code = main(["run", str(config), "--out", str(tmp_path), "--quiet"])
    (line,) = capsys.readouterr().err.splitlines()
    assert code == ExitCode.RUN_FAILED, line
    assert line.startswith(f"error: simulation stopped: {says}"), line
    with h5py.File(tmp_path / "case.h5.part") as f:
        assert f.attrs["status"] == "failed"
