"""Command line: ``cosim run | validate | summary | plot | animate | sweep | replay``.

Exit codes (:class:`ExitCode`): 0 success; 1 the simulation failed or
stopped on a non-finite state (the ``.part`` is kept, marked failed); 2 usage
error; 3 invalid config (nothing written); 4 output problem (exists without
--force, directory not creatable or not writable: found before simulating;
a failed write during the run, e.g. disk full: the ``.part`` is kept); 5 not
a usable result file (missing, directory, empty, not HDF5, truncated or
damaged, foreign, other schema, incomplete, ``.part``); 6 ``replay`` refused
an unsafe plan (nothing sent); 7 a flight was aborted (every flying drone
landed first); 8 cflib is missing (``pip install 'cosim[hw]'``); 130
interrupted by Ctrl-C and 143 by SIGTERM (the ``.part`` is kept, marked
interrupted; a flight lands first).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from enum import IntEnum
from pathlib import Path

from cosim.config.loader import ConfigError, LoadedConfig, load_config


class ExitCode(IntEnum):
    """Documented process exit codes."""

    OK = 0
    RUN_FAILED = 1
    USAGE = 2
    CONFIG = 3
    OUTPUT = 4
    BAD_RESULT = 5
    PLAN_REFUSED = 6
    FLIGHT_ABORTED = 7
    NO_CFLIB = 8
    INTERRUPTED = 130
    TERMINATED = 143


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cosim", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="simulate a config into an HDF5 result")
    r.add_argument("config", type=Path)
    r.add_argument("--out", type=Path, default=Path("results"), help="output directory (default: results)")
    r.add_argument("--seed", type=int, help="root seed (overrides the config's)")
    r.add_argument("--duration", type=float, help="simulated seconds (overrides duration_s)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override any config key")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--json", action="store_true", help="print one JSON object with the outcome on stdout")
    r.add_argument("--force", action="store_true", help="replace an existing complete result")
    v = sub.add_parser("validate", help="check a config without running it")
    v.add_argument("config", type=Path)
    v.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    s = sub.add_parser("summary", help="headline metrics of a complete result")
    s.add_argument("result", type=Path)
    s.add_argument("--json", action="store_true")
    # local imports: these modules import ExitCode from this one
    from cosim.cli_plot import add_commands as add_plot_commands
    from cosim.cli_replay import add_commands as add_replay_commands
    from cosim.cli_sweep import add_commands as add_sweep_commands

    add_plot_commands(sub)
    add_sweep_commands(sub)
    add_replay_commands(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cosim`` console script; returns the exit code."""
    args = _parser().parse_args(argv)
    handlers = {"run": _run, "validate": _validate, "summary": _summary}
    try:
        handler = getattr(args, "handler", None) or handlers[args.command]
        return int(handler(args, list(sys.argv if argv is None else argv)))
    except BrokenPipeError:  # e.g. `cosim summary x.h5 | head`
        sys.stderr.close()
        return int(ExitCode.OK)


def _load(args: argparse.Namespace) -> LoadedConfig | None:
    overrides = list(args.set)
    if getattr(args, "seed", None) is not None:
        overrides.append(f"seed={args.seed}")
    if getattr(args, "duration", None) is not None:
        overrides.append(f"duration_s={args.duration!r}")
    try:
        return load_config(args.config, overrides)
    except ConfigError as exc:
        for line in exc.lines:
            print(f"error: {line}", file=sys.stderr)
        print(f"{len(exc.lines)} error(s); nothing was run.", file=sys.stderr)
        if getattr(args, "json", False):
            print(json.dumps({"status": "config_error", "exit_code": int(ExitCode.CONFIG), "errors": exc.lines}))
        return None


def _validate(args: argparse.Namespace, _argv: list[str]) -> ExitCode:
    loaded = _load(args)
    if loaded is None:
        return ExitCode.CONFIG
    cfg = loaded.config
    print(f"{args.config}: ok ({len(cfg.agent_ids())} agents, {cfg.duration_s} s, "
          f"{cfg.firmware.tx_schedule.value}, {cfg.radio.medium.value} medium)")
    return ExitCode.OK


def _run(args: argparse.Namespace, argv: list[str]) -> ExitCode:
    loaded = _load(args)
    if loaded is None:
        return ExitCode.CONFIG
    from cosim.runner import OutputError, Terminated, result_path, run  # heavy imports only when running
    from cosim.world import NumericalError

    try:
        report = run(loaded, args.out, force=args.force, progress=not args.quiet, argv=argv)
    except OutputError as exc:
        return _fail(args, ExitCode.OUTPUT, str(exc))
    except Terminated:
        return _fail(args, ExitCode.TERMINATED, "terminated; the partial result is kept as .part")
    except KeyboardInterrupt:
        return _fail(args, ExitCode.INTERRUPTED, "interrupted; the partial result is kept as .part")
    except OSError as exc:
        return _fail(args, ExitCode.OUTPUT, f"output error: {exc}")
    except NumericalError as exc:
        final = result_path(loaded.config, args.out)
        part = final.with_name(final.name + ".part")
        return _fail(args, ExitCode.RUN_FAILED,
                     f"simulation stopped: {exc}; the partial result is kept as {part} (status failed)")
    except Exception as exc:  # a bug or numerical failure: say so without a traceback wall
        return _fail(args, ExitCode.RUN_FAILED, f"simulation failed: {type(exc).__name__}: {exc}")
    if args.json:
        print(report.to_json())
    elif not args.quiet:
        print(f"wrote {report.output} ({report.sim_time_s:g} sim-s in {report.wall_time_s:.2f} s wall, "
              f"{report.n_frames} frames)", file=sys.stderr)
    return ExitCode.OK


def _fail(args: argparse.Namespace, code: ExitCode, message: str) -> ExitCode:
    print(f"error: {message}", file=sys.stderr)
    if getattr(args, "json", False):
        print(json.dumps({"status": code.name.lower(), "exit_code": int(code), "errors": [message]}))
    return code


def _summary(args: argparse.Namespace, _argv: list[str]) -> ExitCode:
    from cosim.analysis.summary import summarize
    from cosim.results import RUN_VARIABLES, ResultError, check_result

    try:
        check_result(args.result, require=RUN_VARIABLES)
        metrics = summarize(args.result)
    except ResultError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_RESULT
    if args.json:
        print(json.dumps(metrics))
    else:
        width = max(len(k) for k in metrics)
        for key, value in metrics.items():
            shown = f"{value:.6g}" if isinstance(value, float) else value
            print(f"{key:<{width}}  {shown}")
    return ExitCode.OK


if __name__ == "__main__":
    raise SystemExit(main())
