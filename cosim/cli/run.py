"""``cosim run`` and ``cosim validate``: load a config through its models, then simulate it."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cosim.cli.exits import ExitCode
from cosim.core.messages import one_line

if TYPE_CHECKING:
    from cosim.config.loader import LoadedConfig
    from cosim.config.models import SimConfig


def add_commands(subparsers: Any) -> None:
    """Register ``run`` and ``validate`` on the main parser."""
    r = subparsers.add_parser("run", help="simulate a config into an HDF5 result")
    r.add_argument("config", type=Path, help="TOML config, e.g. configs/n5_quincunx.toml")
    r.add_argument("--out", type=Path, default=Path("results"), help="output directory (default: results)")
    r.add_argument("--seed", type=int, help="root seed (overrides the config's)")
    r.add_argument("--duration", type=float, help="simulated seconds (overrides duration_s)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any dotted config key with a TOML value, e.g. radio.loss_probability=0.2")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--json", action="store_true", help="print one JSON object with the outcome on stdout")
    r.add_argument("--force", action="store_true", help="replace an existing complete result")
    r.set_defaults(handler=run_command)
    v = subparsers.add_parser("validate", help="check a config without running it")
    v.add_argument("config", type=Path, help="TOML config")
    v.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key, as for run")
    v.set_defaults(handler=validate_command)


def _load(args: argparse.Namespace) -> LoadedConfig | None:
    # the config models (pydantic, ~0.5 s to import) only for the commands that load a config
    from cosim.config.loader import ConfigError, load_config

    overrides = list(args.set)
    if getattr(args, "seed", None) is not None:
        overrides.append(f"seed={args.seed}")
    if getattr(args, "duration", None) is not None:
        overrides.append(f"duration_s={args.duration!r}")
    try:
        return load_config(args.config, overrides)
    except ConfigError as exc:
        for line in exc.lines:
            print(f"error: {one_line(line)}", file=sys.stderr)
        if getattr(args, "json", False):
            print(json.dumps({"status": "config_error", "exit_code": int(ExitCode.CONFIG), "errors": exc.lines}))
        return None


def validate_command(args: argparse.Namespace, _argv: list[str]) -> ExitCode:
    loaded = _load(args)
    if loaded is None:
        return ExitCode.CONFIG
    cfg = loaded.config
    print(f"{args.config}: ok ({len(cfg.agent_ids())} agents, {cfg.duration_s} s, "
          f"{cfg.firmware.tx_schedule}, {cfg.radio.medium.value} medium){_late_note(cfg)}")
    return ExitCode.OK


def _late_note(cfg: SimConfig) -> str:
    """``; after the end, never happening: events.N (...)`` for a shortened run's later events, else ""."""
    from cosim.config.events import events_after_end

    late = events_after_end(cfg.events, cfg.duration_s)
    return f"; after the end, never happening: {', '.join(late)}" if late else ""


def run_command(args: argparse.Namespace, argv: list[str]) -> ExitCode:
    loaded = _load(args)
    if loaded is None:
        return ExitCode.CONFIG
    from cosim.core.interrupt import Interrupted
    from cosim.core.runner import OutputError, result_path, run  # heavy imports only when running
    from cosim.core.world import NumericalError

    final = result_path(loaded.config, args.out)
    part = final.with_name(final.name + ".part")
    try:
        report = run(loaded, args.out, force=args.force, progress=not args.quiet, argv=argv)
    except OutputError as exc:
        return _fail(args, ExitCode.OUTPUT, str(exc))
    except KeyboardInterrupt as exc:  # Interrupted (a recorded SIGINT / SIGTERM) or a plain Ctrl-C
        code, word = ((ExitCode(exc.exit_code), exc.word) if isinstance(exc, Interrupted)
                      else (ExitCode.INTERRUPTED, "interrupted"))
        kept = f"the partial result is kept as {part} (status interrupted)" if part.exists() else "nothing was written"
        return _fail(args, code, f"{word}; {kept}")
    except OSError as exc:
        return _fail(args, ExitCode.OUTPUT, f"output error: {exc}")
    except NumericalError as exc:
        return _fail(args, ExitCode.RUN_FAILED,
                     f"simulation stopped: {exc}; the partial result is kept as {part} (status failed)")
    except Exception as exc:  # a bug or numerical failure: say so without a traceback wall
        return _fail(args, ExitCode.RUN_FAILED, f"simulation failed: {type(exc).__name__}: {exc}")
    if args.json:
        print(report.to_json())
    elif not args.quiet:
        print(f"wrote {report.output} ({report.sim_time_s:g} sim-s in {report.wall_time_s:.2f} s wall, "
              f"{report.n_frames} frames){_late_note(loaded.config)}", file=sys.stderr)
    return ExitCode.OK


def _fail(args: argparse.Namespace, code: ExitCode, message: str) -> ExitCode:
    message = one_line(message)
    print(f"error: {message}", file=sys.stderr)
    if getattr(args, "json", False):
        print(json.dumps({"status": code.name.lower(), "exit_code": int(code), "errors": [message]}))
    return code


