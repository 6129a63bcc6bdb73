"""``cosim sweep SWEEP.toml``: run a sweep on Dask and write its summary table.

Exit codes (those of :class:`cosim.cli.ExitCode`): 0 every run complete;
1 a run failed (the table is still written, its ``status`` and ``error``
columns say which and why) or the Dask scheduler could not be reached;
2 usage error; 3 invalid sweep file, base config or grid point (every problem
listed, nothing run); 4 output problem (directory not writable, or it holds a
result of another config under a run's name); 8 dask.distributed is not
installed (the ``sweep`` extra: ``pip install -e '.[sweep]'``; the sweep file is
checked first); 130 interrupted (the table is written with the unfinished runs
``pending``; rerunning resumes).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cosim.cli.exits import ExitCode
from cosim.core.messages import one_line

if TYPE_CHECKING:
    from cosim.sweep.execute import SweepResult

MISSING_DASK = "cosim sweep runs on Dask, which is not installed: pip install -e '.[sweep]' (the sweep extra)"


def add_commands(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``sweep`` on the ``cosim`` subcommand parsers; its handler is ``args.handler``."""
    p = subparsers.add_parser("sweep", help="run a grid of configs on Dask: one HDF5 per run plus a table")
    p.add_argument("sweep", type=Path, help="sweep file (base config, [grid], [[zip]], replicates, seed)")
    p.add_argument("--out", type=Path, help="output directory (default: results/<sweep name>)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_positive_int, help="local worker processes (default: one per core)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="use a running Dask cluster: tcp://host:port, or its scheduler file (*.json)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no closing line")
    p.add_argument("--json", action="store_true", help="print one JSON object with the outcome on stdout")
    p.set_defaults(handler=sweep_command)


def sweep_command(args: argparse.Namespace, argv: list[str]) -> ExitCode:
    """Load, validate and run the sweep; map every failure to an exit code."""
    from cosim.config.loader import ConfigError
    from cosim.core import interrupt
    from cosim.core.interrupt import Interrupted
    from cosim.core.runner import OutputError
    from cosim.sweep.execute import SchedulerError, run_sweep
    from cosim.sweep.spec import load_sweep

    try:
        sweep = load_sweep(args.sweep)
    except ConfigError as exc:
        return _fail(args, ExitCode.CONFIG, exc.lines)
    if importlib.util.find_spec("distributed") is None:
        return _fail(args, ExitCode.MISSING_EXTRA, [MISSING_DASK])
    out = args.out if args.out is not None else Path("results") / sweep.name
    try:
        with interrupt.deferring():  # a signal is acted on between two finished runs (cosim.sweep.execute)
            result = run_sweep(sweep, out, workers=args.workers, scheduler=args.scheduler,
                               progress=not args.quiet, argv=argv)
    except OutputError as exc:
        return _fail(args, ExitCode.OUTPUT, str(exc).splitlines())
    except SchedulerError as exc:
        return _fail(args, ExitCode.RUN_FAILED, [str(exc)])
    except KeyboardInterrupt as exc:
        word, code = (exc.word, ExitCode(exc.exit_code)) if isinstance(exc, Interrupted) else \
            ("interrupted", ExitCode.INTERRUPTED)
        return _fail(args, code, [f"{word}; the table in {out} lists the runs still pending"])
    except OSError as exc:
        return _fail(args, ExitCode.OUTPUT, [f"output error: {exc}"])
    return _report(args, result, out)


def _report(args: argparse.Namespace, result: SweepResult, out: Path) -> ExitCode:

    failed = [row for row in result.rows if row["status"] != "complete"]
    errors = [f"run {row['run']} ({row['name']}): {row['error'] or row['status']}" for row in failed]
    for line in errors:
        print(f"error: {line}", file=sys.stderr)
    code = ExitCode.RUN_FAILED if failed else ExitCode.OK
    if args.json:
        print(json.dumps(_json_report(result, out, code, errors)))
    elif not args.quiet:
        print(f"{len(result.rows)} runs: {result.n_complete} complete ({result.n_ran} run, {result.n_skipped} "
              f"skipped), {result.n_failed} failed in {result.wall_time_s:.1f} s; table {result.table_h5}, "
              f"{result.table_csv}", file=sys.stderr)
    return code


def _json_report(result: SweepResult, out: Path, code: ExitCode, errors: list[str]) -> dict[str, Any]:
    return {
        "status": "complete" if not errors else "failed",
        "exit_code": int(code),
        "output": str(out),
        "table_h5": str(result.table_h5),
        "table_csv": str(result.table_csv),
        "n_runs": len(result.rows),
        "n_complete": result.n_complete,
        "n_ran": result.n_ran,
        "n_skipped": result.n_skipped,
        "n_failed": result.n_failed,
        "wall_time_s": result.wall_time_s,
        "errors": errors,
    }


def _fail(args: argparse.Namespace, code: ExitCode, lines: list[str]) -> ExitCode:
    lines = [one_line(line) for line in lines]
    for line in lines:
        print(f"error: {line}", file=sys.stderr)
    if args.json:
        status = "config_error" if code == code.CONFIG else code.name.lower()  # as `cosim run` says it
        print(json.dumps({"status": status, "exit_code": int(code), "errors": lines}))
    return code


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1 (got {value})")
    return value
