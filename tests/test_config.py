"""Config loading: strict types, all errors at once, hints, overrides, cross-field checks."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.cli import main
from cosim.config import ConfigError, load_config
from cosim.config.models import TxSchedule
from tests.conftest import SHIPPED_CONFIGS


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


def _errors(tmp_path: Path, text: str, *overrides: str) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_config(_write(tmp_path, text), overrides)
    return info.value.lines


@pytest.mark.parametrize("path", SHIPPED_CONFIGS, ids=lambda p: p.name)
def test_every_shipped_config_validates(path: Path) -> None:
    """All configs in configs/ load without errors."""
    assert load_config(path).config.duration_s > 0


def test_unknown_key_gets_a_did_you_mean_hint(tmp_path: Path) -> None:
    """A typo names the file, the dotted key and the closest valid key."""
    (line,) = _errors(tmp_path, "[radio]\nloss_probabilty = 0.1\n")
    assert line == (f"{tmp_path / 'c.toml'}: radio.loss_probabilty: unknown key "
                    "(did you mean 'loss_probability'?) (got 0.1)")


def test_types_are_not_coerced(tmp_path: Path) -> None:
    """Strings are not numbers and floats are not ints."""
    lines = _errors(tmp_path, 'duration_s = "60"\nseed = 1.5\n[swarming]\ncount_own_pulse = 1\n')
    assert len(lines) == 3
    assert any("duration_s: Input should be a valid number (got '60')" in line for line in lines)
    assert any(line.split(": ")[1] == "seed" for line in lines)
    assert any("swarming.count_own_pulse" in line for line in lines)


def test_all_errors_are_reported_at_once(tmp_path: Path) -> None:
    """Range, enum and unknown-key errors all appear, one line each."""
    lines = _errors(tmp_path, '[radio]\nloss_probability = 1.5\ndata_rate = "3M"\n[firmware]\ntx_rat_hz = 5\n')
    assert len(lines) == 3
    assert any("radio.loss_probability: Input should be less than or equal to 1 (got 1.5)" in x for x in lines)
    assert any("radio.data_rate: Input should be '250K', '1M' or '2M' (got '3M')" in x for x in lines)
    assert any("firmware.tx_rat_hz: unknown key (did you mean 'tx_rate_hz'?)" in x for x in lines)


def test_invalid_toml_names_the_file(tmp_path: Path) -> None:
    """A syntax error is one line with the file and the parser's position."""
    (line,) = _errors(tmp_path, "duration_s = = 3\n")
    assert line.startswith(f"{tmp_path / 'c.toml'}: invalid TOML:") and "line 1" in line


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('[formation]\nkind = "quincunx"\ncount = 4\n', "a quincunx has exactly 5 drones"),
        ('[formation]\nkind = "line"\ncount = 2\nids = ["a", "a"]\n', "ids must be unique"),
        ('[[events]]\nat_s = 1.0\nkind = "fail"\ndrone = "cf9"\n', "unknown drone 'cf9'"),
        ('[[events]]\nat_s = 1.0\nkind = "join"\ndrone = "cf1"\n', "already in the swarm"),
        ('[[events]]\nat_s = 1.0\nkind = "leave"\ndrone = "cf1"\n[[events]]\nat_s = 2.0\nkind = "fail"\n'
         'drone = "cf1"\n', "is not in the swarm then"),
        ('[oscillator]\ninitial_phases_rad = [0.0, 1.0]\n', "one phase per formation drone"),
        ('[oscillator]\nnatural_frequency_hz = 1.0\nfrequency_spread_hz = 1.0\n', "must be below"),
        ('[[events]]\nat_s = 1.0\nkind = "set_frequency"\ndrone = "cf1"\n', "needs frequency_hz"),
        ('[radio]\nramp_up_s = -1e-6\n', "radio.ramp_up_s: Input should be greater than or equal to 0"),
    ],
)
def test_cross_field_and_range_checks(tmp_path: Path, text: str, needle: str) -> None:
    """Inconsistent configs are refused with a message that says why."""
    assert any(needle in line for line in _errors(tmp_path, text))


def test_set_overrides_any_key_and_is_validated(tmp_path: Path) -> None:
    """--set parses TOML values, takes bare words as strings and validates like the file."""
    path = _write(tmp_path, "duration_s = 10.0\n")
    cfg = load_config(path, ["firmware.tx_schedule=primary_phase", 'radio.data_rate="1M"',
                             "formation.center_m=[1, 2]"]).config
    assert cfg.firmware.tx_schedule == TxSchedule.PRIMARY_PHASE
    assert cfg.radio.data_rate.value == "1M"
    assert cfg.formation.center_m == [1.0, 2.0]
    lines = _errors(tmp_path, "duration_s = 10.0\n", "firmware.tx_schedule=sometimes", "nokey")
    assert any("firmware.tx_schedule: Input should be" in x and "'sometimes'" in x for x in lines) or \
        any("expected key.path=value" in x for x in lines)
    assert any("--set 'nokey': expected key.path=value" in x for x in lines)


def test_validate_command_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """cosim validate: 0 for a good config, 3 with one line per error on stderr and no traceback."""
    good = _write(tmp_path, "duration_s = 1.0\n")
    assert main(["validate", str(good)]) == 0
    bad = tmp_path / "bad.toml"
    bad.write_text("duration_s = -1.0\n[radio]\nfoo = 1\n")
    assert main(["validate", str(bad)]) == 3
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.count(f"error: {bad}: ") == 2
