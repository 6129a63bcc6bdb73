"""User-written firmware rules ("package.module:function"): validation, provenance, compiled runs, sweeps.

The rules live in modules outside the repo (a temporary directory on the path);
``examples/`` holds the worked examples. Each rule set compiles the firmware's loop
anew (~20 CPU-s), so the compiled tests share one set, the built-ins' copies
(:data:`COPIES`); the others run the same kernels interpreted (``compiled=False``).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from cosim.cli import main
from cosim.config import load_config
from cosim.config.loader import ConfigError
from cosim.core import jit
from cosim.core.world import World
from cosim.firmware import rules
from tests.conftest import CONFIGS

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
RULE_ATTRS = ("phase_response", "swarming_law", "desync_rule", "tx_schedule")  # the root attributes naming the rules
COPIES = {"firmware.phase_response": "builtin_copy:sine", "swarming.law": "builtin_copy:swarmalator",
          "firmware.desync_rule": "builtin_copy:midpoint", "firmware.tx_schedule": "builtin_copy:periodic"}

BAD = '''import inspect

import numpy as np


def wrong_shape(theta_i, theta_j, k):
    return np.zeros(3)


def not_jittable(theta_i, theta_j, k):
    return np.array(inspect.stack())


def not_finite(theta_i, theta_j, k):
    return theta_i / 0.0


def early(psi, theta, omega, tx_period_s):
    return psi - 10.0


def at_once(psi, theta, omega, tx_period_s):
    return 0.0 * psi
'''


@pytest.fixture
def user_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A directory outside the repo on sys.path and PYTHONPATH, with rule modules in it."""
    rules_dir = tmp_path / "user_rules"
    rules_dir.mkdir()
    (rules_dir / "my_bad.py").write_text(BAD)
    for example in ("ms_jump.py", "early_desync.py", "builtin_copy.py", "phase_locked.py"):
        shutil.copy(EXAMPLES / example, rules_dir / example)
    monkeypatch.syspath_prepend(str(rules_dir))
    monkeypatch.setenv("PYTHONPATH", str(rules_dir))
    return rules_dir


def _datasets(path: Path) -> dict[str, bytes]:
    """Every dataset outside /provenance, as bytes, and the root attributes but the rules' names and clock times."""
    out: dict[str, bytes] = {}
    with h5py.File(path) as f:
        def visit(name: str, obj: object) -> None:
            if isinstance(obj, h5py.Dataset) and not name.startswith("provenance"):
                value = np.asarray(obj[()])
                numeric = value.dtype.kind in "biuf"
                out[name] = value.tobytes() if numeric else repr(value.tolist()).encode()
        f.visititems(visit)
        for key, value in f.attrs.items():
            if key not in RULE_ATTRS and "wall" not in key and not key.endswith("_utc"):
                value = np.asarray(value)
                out[f"@{key}"] = value.tobytes() if value.dtype.kind in "biuf" else repr(value.tolist()).encode()
    return out


def _sets(rules_: dict[str, str]) -> list[str]:
    return [x for key, name in rules_.items() for x in ("--set", f"{key}={name}")]


def test_user_rules_written_as_the_builtins_give_the_same_file(user_dir: Path, tmp_path: Path) -> None:
    """The built-ins copied into a user module: every dataset and attribute equal bit for bit, via cosim run.

    A user's schedule replaces dual_phase, so the desync copy is bound but not called here (it is in
    :func:`test_the_rule_copies_compute_the_builtins_bit_for_bit`).
    """
    outs = {}
    for label, sets in (("builtin", ["--set", "firmware.tx_schedule=periodic_random"]), ("copies", _sets(COPIES))):
        out = tmp_path / label
        code = main(["run", str(CONFIGS / "n5_quincunx.toml"), "--out", str(out), "--duration", "6", "--quiet",
                     "--set", "radio.loss_probability=0.1", "--set", "firmware.tx_period_spread=0.0", *sets])
        assert code == 0
        outs[label] = out / "n5_quincunx.h5"
    builtin, user = _datasets(outs["builtin"]), _datasets(outs["copies"])
    assert builtin.keys() == user.keys() and len(builtin) > 10
    for key, value in builtin.items():
        assert user[key] == value, key
    with h5py.File(outs["copies"]) as f:
        assert f.attrs["phase_response"] == COPIES["firmware.phase_response"]
        assert f.attrs["tx_schedule"] == COPIES["firmware.tx_schedule"] and f["radio/frame"].size > 200
        assert f.attrs["swarming_law"] == COPIES["swarming.law"] and f.attrs["radio_loop"] == "swarm (compiled)"
        recorded = json.loads(f["provenance/user_rules_json"].asstr()[()])
    expected = {key: {"name": name, "source_sha256": rules.source_sha256(rules.load(key, name))}
                for key, name in COPIES.items()}
    assert recorded == expected and all(len(v["source_sha256"]) == 64 for v in expected.values())


def test_the_per_event_path_runs_user_rules_as_the_loop_does(user_dir: Path) -> None:
    """With user rules, the swarm loop and the per-event path agree bit for bit."""
    cfg = load_config(CONFIGS / "n5_quincunx.toml", ["duration_s=4.0", *(f"{k}={v}" for k, v in COPIES.items())]).config
    worlds = [World(cfg, 3, radio_path=path) for path in ("swarm", "per_event")]
    for world in worlds:
        world.run(4.0)
    assert worlds[0].radio_loop is not None and worlds[1].radio_loop is None
    for key, value in worlds[1].firmware.drones._asdict().items():
        np.testing.assert_array_equal(worlds[0].firmware.drones._asdict()[key], value, err_msg=key)
    assert worlds[0].n_frames == worlds[1].n_frames > 150


def test_the_rule_copies_compute_the_builtins_bit_for_bit(user_dir: Path) -> None:
    """Each rule of examples/builtin_copy.py gives its built-in's numbers exactly on random arrays (both compiled)."""
    rng = np.random.default_rng(5)
    t = np.sort(rng.uniform(0.0, 1.0, (3, 40)), axis=0)
    theta = rng.uniform(-7.0, 7.0, (2, 40))
    dx = rng.normal(0.0, 1.0, (40, 2))
    dx[:3] = 0.0  # coincident pairs
    law_args = (dx, theta[0], np.where(rng.random(40) < 0.5, 1.0, -1.0), np.array([1.0, 3.0, 0.8, 0.5, 0.05]))
    cases = [("firmware.phase_response", "sine", (theta[0], theta[1], rng.uniform(0, 0.1, 40))),
             ("swarming.law", "swarmalator", law_args),
             ("firmware.desync_rule", "midpoint", (t[1], t[0], t[2], rng.uniform(0.05, 0.2, 40), 0.5))]
    for key, builtin, args in cases:
        copy = rules.load(key, COPIES[key])
        assert rules.load(key, builtin)(*args).tobytes() == copy(*args).tobytes(), key


@pytest.mark.parametrize("value, reason", [
    ("no_such_module:f", "cannot import 'no_such_module': ModuleNotFoundError"),
    ("my_bad:missing", "module 'my_bad' has no function 'missing'"),
    ("my_bad:wrong_shape", "must return a float64 array of shape (2,), got ndarray float64 (3,)"),
    ("my_bad:not_jittable", "trial call on small arrays failed: TypingError"),
    ("my_bad:not_finite", "trial call returned non-finite values"),
    ("my_bad", "expected 'sine' or a user rule 'package.module:function'"),
])
def test_a_bad_user_rule_is_an_invalid_config_with_the_reason(user_dir: Path, capsys: pytest.CaptureFixture[str],
                                                              value: str, reason: str) -> None:
    with pytest.raises(ConfigError, match="firmware.phase_response"):
        load_config(CONFIGS / "smoke.toml", [f"firmware.phase_response={value}"])
    assert main(["validate", str(CONFIGS / "smoke.toml"), "--set", f"firmware.phase_response={value}"]) == 3
    assert reason in capsys.readouterr().err


def test_a_bad_schedule_is_an_invalid_config_or_stops_the_run(user_dir: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    """A negative trial delay is exit 3 at validate; a zero delay after a firing stops the run (it would never end)."""
    assert main(["validate", str(CONFIGS / "smoke.toml"), "--set", "firmware.tx_schedule=my_bad:early"]) == 3
    assert "firmware.tx_schedule: trial call must return values >= 0, got [-10.0, -8.0]" in capsys.readouterr().err
    cfg = load_config(CONFIGS / "smoke.toml", ["firmware.tx_schedule=my_bad:at_once", "events=[]"]).config
    world = World(cfg, 1, compiled=False)
    with pytest.raises(ValueError, match="firmware.tx_schedule must return a delay >= 0 s, and > 0 s at a firing"):
        world.run(1.0)


def test_a_user_schedule_sends_when_its_contract_says(user_dir: Path) -> None:
    """examples/phase_locked.py: each pulse leaves when its sender's theta passes pi, once per primary cycle.

    Interpreted (the same kernels, no compile). Every heard pulse moves the receivers' theta; the
    re-arm after it keeps their next pulse on pi (a pulse that moved theta past pi would send at
    once, at most coupling_k past it), and the pulses still synchronise the drones.
    """
    from cosim.firmware.payload import PHASE_LSB_RAD, decode_pulse
    from cosim.radio.outcomes import Outcome

    cfg = load_config(CONFIGS / "smoke.toml", ["firmware.tx_schedule=phase_locked:half_cycle", "events=[]",
                                               "duration_s=4.0", "oscillator.coupling_from=switch_on"]).config
    world = World(cfg, 2, compiled=False)
    pulses: list[tuple[float, int, float, int]] = []
    world.medium.subscribe(lambda frame, outcomes: pulses.append(
        (frame.t_request, frame.sender, decode_pulse(frame.payload).theta_rad, (outcomes == Outcome.DELIVERED).sum())))
    world.run(4.0)
    k = cfg.oscillator.coupling_k
    past_pi = np.array([(theta - np.pi) % (2 * np.pi) for _, _, theta, _ in pulses])
    past_pi[past_pi > np.pi] -= 2 * np.pi  # just before pi: within the phase quantum
    assert len(pulses) == 20 and sum(p[3] for p in pulses) >= 60  # 5 drones x 4 cycles, most of them heard
    assert past_pi.min() >= -PHASE_LSB_RAD and past_pi.max() <= k + PHASE_LSB_RAD
    rounds = np.array([t for t, *_ in pulses]).reshape(4, 5)  # one pulse per drone and primary cycle (1 Hz)
    assert all(sorted(p[1] for p in pulses[5 * r:5 * r + 5]) == list(range(5)) for r in range(4))
    assert np.ptp(rounds[-1]) < 0.7 * np.ptp(rounds[0])  # the sends draw together: the drones synchronise


def test_every_rule_kind_calls_the_users_function(user_dir: Path) -> None:
    """The user's law and desync rule are the ones called (interpreted: the same kernels, no compile)."""
    law = user_dir / "my_law.py"
    law.write_text("import numpy as np\n\n\ndef still(dx_m, dtheta, side, c):\n    return np.zeros_like(dx_m)\n")
    cfg = load_config(CONFIGS / "smoke.toml", ["swarming.law=my_law:still", "duration_s=3.0", "events=[]",
                                               "firmware.desync_rule=early_desync:shift"]).config
    world = World(cfg, 1, compiled=False)
    world.run(3.0)
    assert world.n_frames > 50 and world.firmware.drones.smooth_count.max() > 0  # pulses were heard and swarmed on
    assert np.abs(world.firmware.drones.velocity_xy).max() == 0.0  # by a law that never moves anyone
    assert world.attrs()["swarming_law"] == "my_law:still" and world.attrs()["desync_rule"] == "early_desync:shift"
    with pytest.raises(ConfigError, match="swarming.law: trial call on small arrays failed: TypeError"):
        load_config(CONFIGS / "smoke.toml", ["swarming.law=builtin_copy:sine"])


@pytest.mark.slow
def test_the_mirollo_strogatz_example_synchronises_by_absorption(user_dir: Path) -> None:
    """examples/ms_jump.py on primary_phase: drones fire together within a few seconds, all but one.

    Absorption merges four drones into one flash; their four pulses, sent in one instant, collide
    at the fifth receiver (no capture), which then hears nothing and runs free at its own rate:
    why the paper's drones transmit on a hidden, desynchronised phase instead.
    """
    cfg = load_config(CONFIGS / "smoke.toml", ["events=[]", "duration_s=10.0", "firmware.tx_schedule=primary_phase",
                                               "firmware.phase_response=ms_jump:jump", "oscillator.coupling_k=0.1",
                                               "oscillator.coupling_from=switch_on"]).config
    world = World(cfg, 4, compiled=False)  # the same kernels interpreted: no compile for this rule set
    assert np.ptp(world.initial.theta) > 1.0  # random phases at first (rad; absorption merges them in the first round)
    sends: list[tuple[float, int]] = []
    world.medium.subscribe_block(lambda b: sends.extend(zip(b.t_request.tolist(), b.sender.tolist(), strict=True)))
    world.run(10.0)
    times = np.array([t for t, _ in sends])
    late = times[times > 7.0]
    flash_sizes = np.unique(np.round(late, 6), return_counts=True)[1]
    assert late.size >= 10 and flash_sizes.max() == 4  # four fire in the same instant, the fifth is deafened


@pytest.mark.slow
def test_a_user_rule_runs_in_a_two_worker_sweep(user_dir: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """The worker processes import the user's module (PYTHONPATH) and write the same runs as in process."""
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'base = "{CONFIGS / "smoke.toml"}"\nseed = 2\nreplicates = 2\n'
                     '[set]\n"duration_s" = 3.0\n' + "".join(f'"{k}" = "{v}"\n' for k, v in COPIES.items()) +
                     '[grid]\n"radio.loss_probability" = [0.0]\n')
    code = main(["sweep", str(sweep), "--out", str(tmp_path / "out"), "--workers", "2", "--quiet", "--json"])
    assert code == 0, capsys.readouterr().err
    files = sorted((tmp_path / "out" / "runs").glob("*.h5"))
    assert len(files) == 2
    for path in files:
        with h5py.File(path) as f:
            assert f.attrs["phase_response"] == "builtin_copy:sine"
            assert "builtin_copy:sine" in f["provenance/user_rules_json"].asstr()[()]


def test_every_kernel_that_calls_a_rule_is_compiled_again_with_the_users() -> None:
    """bound.RULE_CALLERS: each kernel that calls a rule, the slotted protocol or such a kernel, after its callees."""
    from cosim.firmware import bound, kernels, loop_kernels

    reached = {kind.global_name for kind in rules.KINDS.values()} | set(bound.SLOTTED_PROTOCOL)
    order = [name for _, name in bound.RULE_CALLERS]
    for name in order:
        names = set((vars(kernels) | vars(loop_kernels))[name].py_func.__code__.co_names)
        assert names & reached, name  # it calls a rule or an earlier caller
        reached.add(name)
    callers = {(module, name) for module in (kernels, loop_kernels) for name, value in vars(module).items()
               if hasattr(value, "py_func") and value.py_func.__module__ == module.__name__
               and reached & set(value.py_func.__code__.co_names)}
    assert callers == set(bound.RULE_CALLERS) and len(order) == len(set(order))
