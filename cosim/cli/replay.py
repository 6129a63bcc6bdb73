"""``cosim replay``: fly a complete result on Crazyflies through cflib.

The plan is checked against the safety envelope before anything is sent;
``--dry-run`` prints the plan and the checks without importing cflib or
connecting. Flying needs the optional extra: ``pip install 'cosim[hw]'``
(cflib, GPL-2.0-or-later).

Mode ``auto`` (the default) flies ``trajectory`` when the plan fits: the
uploaded horizons land a drone that loses its host (:mod:`cosim.hw.horizons`);
otherwise it streams setpoints, and says so: a streaming drone that loses its
link falls 2 s later (the firmware's watchdog). The safety model is in
``docs/replay.md``.

Exit codes: 0 flown and landed (or a dry run of a safe plan); 2 usage error
(bad option values, URIs that do not match the plan's drones); 3 unreadable
or invalid envelope file; 4 the ``--log`` file already exists, or the flight
log cannot be written; 5 not a usable result (missing, incomplete, an
aborted flight log, not a cosim file); 6 refused, nothing flew: the plan
breaks the envelope, its trajectory misses the fit tolerance, it has nothing
to fly, or (after connecting) a battery is below the take-off minimum, a
supervisor reports a fault or the take-off path breaks the envelope; 7 flight
aborted: a drone did not connect in time, a link was lost, the logged state
broke the envelope in flight, or a drone refused a command (every reachable
drone was landed first; the message names every drone that may still be
airborne, and why); 8 cflib not installed; 130 Ctrl-C and 143 SIGTERM (every
drone that was flying landed first; also before take-off, with nothing
flying). Every error is one line.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

from cosim.cli.exits import ExitCode

EXIT_UNSAFE_PLAN = ExitCode.PLAN_REFUSED
EXIT_FLIGHT_ABORTED = ExitCode.FLIGHT_ABORTED
EXIT_NO_CFLIB = ExitCode.MISSING_EXTRA
EPILOG = """exit codes: 0 flown and landed, or a safe dry run; 2 usage; 3 bad envelope file;
4 the --log file exists or cannot be written; 5 not a usable result; 6 refused, nothing flew (plan,
battery, supervisor, take-off path); 7 flight aborted (every reachable drone landed; the message names
any that may still fly); 8 cflib missing (pip install 'cosim[hw]'); 130 Ctrl-C / 143 SIGTERM.
Put RESULT before --uris (which takes every following word)."""
REPLAYED_VARIABLES = ("position", "status")
"""The root variables a flight plan is made of."""
MAX_FIT_PIECES = 400
"""Most Poly4D pieces of a whole-plan fit (uploaded in horizons of at most 14)."""


def add_commands(subparsers: Any) -> None:
    """Register ``replay`` on the ``cosim`` sub-command parsers; its handler is ``args.handler``."""
    p = subparsers.add_parser(
        "replay", help="fly a complete result on Crazyflies (needs cosim[hw])",
        description="Fly a complete result on Crazyflies through cflib, after checking it against a safety envelope.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("result", type=Path, help="a complete result file")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--uris", nargs="+", metavar="URI", help="one URI per flown drone, in the result's agent order")
    where.add_argument("--uris-file", type=Path, metavar="MAP.toml",
                       help='TOML mapping agent ids to URIs, e.g. cf1 = "radio://0/80/2M/E7E7E7E7E1"')
    p.add_argument("--mode", choices=("auto", "trajectory", "stream"), default="auto",
                   help="upload Poly4D horizons (a drone that loses its host lands), stream position setpoints, "
                        "or auto: trajectory when the plan fits, else stream (default: auto)")
    p.add_argument("--horizon-s", type=float,
                   help="trajectory mode: longest a drone flies on its own before it descends (default 10)")
    p.add_argument("--swap-lead-s", type=float,
                   help="trajectory mode: the next horizon starts at least this long before a descent (default 1)")
    p.add_argument("--descent-rate-m-s", type=float, help="mean speed of a horizon's descent (default 0.25)")
    p.add_argument("--rate-hz", type=float, default=20.0, help="setpoint rate in stream mode, 10..100 (default 20)")
    p.add_argument("--time-scale", type=float, default=1.0, help="flight s per simulated s; 2 flies at half speed")
    p.add_argument("--start-s", type=float, help="simulated time of the plan start (default: end of the take-off)")
    p.add_argument("--dry-run", action="store_true", help="print the plan and the checks; do not connect")
    p.add_argument("--log", type=Path, metavar="OUT.h5", help="write the flight log here (result schema)")
    p.add_argument("--envelope", type=Path, metavar="ENVELOPE.toml", help="safety envelope (default: a 4 m lab)")
    p.add_argument("--connect-timeout-s", type=float, default=10.0, help="for every drone to connect (default 10)")
    p.add_argument("--takeoff-s", type=float, default=2.5, help="take-off, then go-to-start, each (default 2.5)")
    p.add_argument("--land-s", type=float, default=2.5, help="landing duration (default 2.5)")
    p.add_argument("--fit-tolerance-m", type=float, default=0.01, help="largest Poly4D fit error (default 0.01)")
    p.add_argument("--push-schedule", action="store_true",
                   help="send each drone its TX offset and coupling constants on the app channel")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace, _argv: list[str]) -> int:
    """Check, print and (unless ``--dry-run``) fly; returns the exit code (one ``error:`` line on failure)."""
    # before take-off, Ctrl-C and SIGTERM raise KeyboardInterrupt here (cosim.cli.main's handler would exit at once)
    previous = {s: signal.signal(s, h) for s, h in ((signal.SIGINT, signal.default_int_handler),
                                                    (signal.SIGTERM, _terminate))}
    try:
        return _run(args)
    except KeyboardInterrupt as exc:  # only before the flight: in flight, fly() lands first and reports
        name = str(exc) or "SIGINT"
        code = ExitCode.TERMINATED if name == "SIGTERM" else ExitCode.INTERRUPTED
        return _fail(code, f"interrupted ({name}) before take-off; nothing flew")
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _terminate(signum: int, _frame: Any) -> None:
    from cosim.hw.replay import Interrupted

    raise Interrupted(signum)


def _run(args: argparse.Namespace) -> int:
    from cosim.hw.plan import PlanError, read_plan
    from cosim.hw.safety import Envelope, check_plan, load_envelope
    from cosim.io.results import ResultError, check_result

    settings = _settings(args)
    if isinstance(settings, str):
        return _fail(ExitCode.USAGE, settings)
    settings, horizons = settings
    try:
        envelope = load_envelope(args.envelope) if args.envelope else Envelope()
    except ValueError as exc:
        return _fail(ExitCode.CONFIG, str(exc))
    try:
        check_result(args.result, require={"": REPLAYED_VARIABLES})
        plan = read_plan(args.result, time_scale=args.time_scale, start_s=args.start_s)
    except ResultError as exc:
        return _fail(exc.exit_code, str(exc))
    except PlanError as exc:
        return _fail(EXIT_UNSAFE_PLAN, f"{args.result}: nothing to fly: {exc}")
    except ValueError as exc:
        return _fail(ExitCode.USAGE, str(exc))
    try:
        uris = _uris(args, plan.agent_ids)
    except ValueError as exc:
        return _fail(ExitCode.USAGE, str(exc))
    if uris is None and not args.dry_run:
        return _fail(ExitCode.USAGE, "give --uris or --uris-file (or --dry-run)")
    problems = [str(v) for v in check_plan(plan, envelope)]
    fit, hp = None, None
    if args.mode != "stream":
        fit, hp, fit_problems = _fit(plan, envelope, args.fit_tolerance_m, horizons, settings.takeoff_s)
        if args.mode == "auto" and fit_problems:
            print(f"mode auto: streaming setpoints, not trajectory horizons: {fit_problems[0]}"
                  + (f" (and {len(fit_problems) - 1} more)" if len(fit_problems) > 1 else "")
                  + "; a streaming drone that loses its link falls 2 s later", file=sys.stderr)
            fit, hp = None, None
        else:
            problems += fit_problems
    settings = replace(settings, mode="stream" if fit is None else "trajectory")
    _print_plan(plan, envelope, uris, fit, hp, settings)
    if problems:
        for line in problems:
            print(f"unsafe: {line}", file=sys.stderr)
        return _fail(EXIT_UNSAFE_PLAN, f"plan refused: {len(problems)} problem(s); nothing was sent")
    if args.dry_run:
        print("dry run: the plan is within the envelope; not connecting")
        return ExitCode.OK
    assert uris is not None
    if args.log is not None and (args.log.exists() or args.log.with_name(args.log.name + ".part").exists()):
        return _fail(ExitCode.OUTPUT, f"{args.log}: exists; choose another --log path")
    if args.log is not None and not args.log.parent.is_dir():
        return _fail(ExitCode.OUTPUT, f"{args.log.parent}: no such directory for the flight log")
    return _fly(plan, uris, settings, fit, envelope, horizons, args)


def _settings(args: argparse.Namespace) -> Any:
    """The ReplaySettings and HorizonSettings, or the usage error message."""
    from cosim.hw.horizons import HorizonSettings
    from cosim.hw.replay import ReplaySettings

    if not (math.isfinite(args.fit_tolerance_m) and args.fit_tolerance_m > 0):
        return f"--fit-tolerance-m must be a finite number > 0, got {args.fit_tolerance_m!r}"
    given = {"horizon_s": args.horizon_s, "swap_lead_s": args.swap_lead_s, "descent_rate_m_s": args.descent_rate_m_s}
    try:
        mode = "stream" if args.mode == "stream" else "trajectory"
        return (ReplaySettings(mode=mode, rate_hz=args.rate_hz, connect_timeout_s=args.connect_timeout_s,
                               takeoff_s=args.takeoff_s, land_s=args.land_s, push_schedule=args.push_schedule),
                HorizonSettings(**{k: v for k, v in given.items() if v is not None}))
    except ValueError as exc:
        return str(exc)


def _uris(args: argparse.Namespace, agents: tuple[str, ...]) -> dict[str, str] | None:
    """Agent id -> URI from ``--uris`` or ``--uris-file``; None if neither was given."""
    if args.uris is not None:
        if len(args.uris) != len(agents):
            raise ValueError(f"--uris: {len(args.uris)} URI(s) for {len(agents)} drone(s) {list(agents)}")
        mapping = dict(zip(agents, args.uris))
    elif args.uris_file is not None:
        try:
            mapping = tomllib.loads(args.uris_file.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{args.uris_file}: cannot read the URI map: {exc}") from None
        missing, unknown = sorted(set(agents) - set(mapping)), sorted(set(mapping) - set(agents))
        if missing or unknown:
            raise ValueError(f"{args.uris_file}: the map must name exactly the flown drones {list(agents)}; "
                             f"missing {missing}, not flown {unknown}")
        if not all(isinstance(u, str) and u for u in mapping.values()):
            raise ValueError(f"{args.uris_file}: every URI must be a non-empty string")
    else:
        return None
    if len(set(mapping.values())) != len(mapping):
        raise ValueError(f"two drones share one URI: {mapping}")
    return {a: mapping[a] for a in agents}


def _fit(plan: Any, envelope: Any, tolerance_m: float, settings: Any, takeoff_s: float
         ) -> tuple[Any, Any, list[str]]:
    """The Poly4D fit, its horizons, and what is wrong with them (fit error, envelope breaches).

    The horizons are checked here from the floor under each start; the flight
    checks the first one again from where the drones really stand.
    """
    import numpy as np

    from cosim.hw.horizons import check_horizon, make_horizons
    from cosim.hw.poly import fit_plan
    from cosim.hw.safety import CHECK_RATE_HZ, check_trajectory

    try:
        least = settings.min_pieces(plan.duration_s, takeoff_s)
    except ValueError as exc:
        return None, None, [f"horizons: {exc}"]
    fit = fit_plan(plan, tolerance_m=tolerance_m, max_pieces=MAX_FIT_PIECES, min_pieces=least)
    problems = [f"trajectory fit: {a}: error {e:.4f} m at t={t:.2f} s is above the tolerance {tolerance_m:g} m "
                f"even with {fit.n_pieces} pieces; use --mode stream or a slower --time-scale"
                for a, e, t in zip(plan.agent_ids, fit.max_error_m, fit.worst_time_s, strict=True) if e > tolerance_m]
    t = np.linspace(0.0, plan.duration_s, max(2, int(plan.duration_s * CHECK_RATE_HZ) + 1))
    problems += [f"fitted trajectory: {v}" for v in check_trajectory(
        t, fit.sample(t), plan.agent_ids, envelope, sim_start_s=plan.sim_start_s, time_scale=plan.time_scale)]
    ground = plan.start_position * [1.0, 1.0, 0.0]
    try:
        hp = make_horizons(fit, settings, ground, takeoff_s)
    except ValueError as exc:
        return fit, None, [*problems, f"horizons: {exc}"]
    for k in range(len(hp.horizons)):
        problems += [f"horizon {k} flown to the floor: {v}" for v in check_horizon(
            hp, k, envelope, sim_start_s=plan.sim_start_s, time_scale=plan.time_scale)]
    return fit, hp, problems


def _print_plan(plan: Any, envelope: Any, uris: dict[str, str] | None, fit: Any, hp: Any, settings: Any) -> None:
    import numpy as np

    t, p = plan.time_s, plan.position
    v = np.diff(p, axis=0) / np.diff(t)[:, None, None]
    acc = np.linalg.norm(np.diff(v, axis=0), axis=2) / ((t[2:] - t[:-2]) / 2)[:, None] if t.size > 2 else None
    end = float(plan.sim_time(plan.duration_s))
    print(f"plan: {plan.source}: {len(plan.agent_ids)} drone(s), sim {plan.sim_start_s:.2f}..{end:.2f} s = "
          f"{plan.duration_s:.2f} s of flight (time scale {plan.time_scale:g}), mode {settings.mode}"
          + (f" at {settings.rate_hz:g} Hz" if settings.mode == "stream" else ""))
    if plan.excluded:
        print(f"  not flown (not flying at the plan start): {', '.join(plan.excluded)}")
    for i, agent in enumerate(plan.agent_ids):
        x, y, z = plan.start_position[i]
        speed = float(np.linalg.norm(v[:, i], axis=1).max())
        a = f"{float(acc[:, i].max()):.2f}" if acc is not None else "-"
        print(f"  {agent:<8} start ({x:6.2f}, {y:6.2f}, {z:5.2f}) m  max speed {speed:.2f} m/s  "
              f"max acc {a} m/s^2  {uris[agent] if uris else ''}".rstrip())
    lo, hi = envelope.geofence_min_m, envelope.geofence_max_m
    print(f"envelope: box x [{lo[0]:g}, {hi[0]:g}] y [{lo[1]:g}, {hi[1]:g}] z [{lo[2]:g}, {hi[2]:g}] m, "
          f"speed <= {envelope.max_speed_m_s:g} m/s, acceleration <= {envelope.max_acceleration_m_s2:g} m/s^2, "
          f"separation >= {envelope.min_separation_m:g} m, duration <= {envelope.max_duration_s:g} s, "
          f"battery >= {envelope.min_takeoff_battery_v:g} V at take-off and {envelope.min_flight_battery_v:g} V "
          "in flight")
    if fit is not None:
        w = int(np.argmax(fit.max_error_m))
        print(f"trajectory: {fit.n_pieces} Poly4D piece(s) of {fit.pieces[0][0].duration_s:.2f} s, fit error max "
              f"{1000 * fit.max_error_m[w]:.1f} mm ({plan.agent_ids[w]} at t={fit.worst_time_s[w]:.2f} s), "
              f"rms {1000 * float(fit.rms_error_m.max()):.1f} mm")
    if hp is not None:
        n = max(h.n_pieces for h in hp.horizons)
        lead = f"{hp.lead_s:.2f} s" if math.isfinite(hp.lead_s) else "-"
        print(f"horizons: {len(hp.horizons)} of at most {hp.horizon_length_s:.2f} s (take-off included in the "
              f"first), up to {n} pieces = {132 * n} bytes per half of the 4096-byte memory, each swapped in "
              f"{lead} before the current one's descent")
        print(f"host-free landing: descent {hp.descent_duration_s:.1f} s (brake, then down at "
              f"{hp.settings.descent_rate_m_s:g} m/s mean); worst-case time to the floor after the host is lost: "
              f"{hp.worst_time_to_ground_s:.1f} s")
    else:
        print("host-free landing: none in stream mode (a drone that loses its link is levelled after 0.5 s and "
              "its motors stop after 2 s: it falls)")


def _fly(plan: Any, uris: dict[str, str], settings: Any, fit: Any, envelope: Any, horizons: Any,
         args: argparse.Namespace) -> int:
    from cosim.hw.flightlog import FlightLog
    from cosim.hw.replay import HardwareUnavailable, ReplayError, ReplayRefused, require_cflib
    from cosim.hw.swarm import fly

    try:
        require_cflib()
    except HardwareUnavailable as exc:
        return _fail(EXIT_NO_CFLIB, str(exc))
    log = FlightLog(plan, settings.log_rate_hz) if args.log is not None else None
    attrs = {"replay_mode": settings.mode, "rate_hz": settings.rate_hz, "uris": " ".join(uris.values())}

    def say(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    try:
        report = fly(plan, uris, settings, fit=fit, log=log, say=say, envelope=envelope, horizons=horizons)
    except KeyboardInterrupt as exc:
        name = str(exc) or "SIGINT"
        message = (f"interrupted ({name}); every reachable drone that was flying has landed{_airborne(exc)}"
                   if getattr(exc, "took_off", True) else f"interrupted ({name}) before take-off; nothing flew")
        _write_log(log, args.log, attrs, message)
        return _fail(ExitCode.TERMINATED if name == "SIGTERM" else ExitCode.INTERRUPTED, message)
    except ReplayRefused as exc:
        _write_log(log, args.log, attrs, f"refused: {exc}")
        return _fail(EXIT_UNSAFE_PLAN, f"{exc}; nothing flew")
    except ReplayError as exc:
        message = f"flight aborted: {exc}{_airborne(exc)}"
        _write_log(log, args.log, attrs, message)
        return _fail(EXIT_FLIGHT_ABORTED, message)
    say("protocol versions: " + ", ".join(f"{a} {v}" for a, v in report.protocol_versions.items()))
    if settings.mode == "stream":
        say(f"streamed {report.setpoint_rounds} setpoint rounds: mean interval {1000 * report.mean_interval_s:.1f} ms, "
            f"max {1000 * report.max_interval_s:.1f} ms, {report.skipped_ticks} skipped")
    else:
        say(f"horizons: first upload and read-back {report.upload_s:.2f} s, latest swap "
            f"{1000 * report.max_swap_late_s:.0f} ms after its instant")
    for note in report.notes:
        say(f"warning: may still be airborne: {note}")
    say(f"flew the plan and landed {len(uris)} drone(s)")
    return ExitCode.OK if _write_log(log, args.log, attrs, "") else ExitCode.OUTPUT


def _airborne(exc: BaseException) -> str:
    """The exception's notes (drones that may still be airborne) as the end of a one-line message."""
    notes = getattr(exc, "__notes__", [])
    return f"; may still be airborne: {'; '.join(notes)}" if notes else ""


def _write_log(log: Any, path: Path | None, attrs: dict[str, Any], aborted: str) -> bool:
    """Write the flight log if one was asked for; ``aborted`` says why the flight ended early ("": complete).

    Returns False if the log could not be written (said on stderr).
    """
    if log is None or path is None:
        return True
    try:
        written = log.write(path, attrs=attrs, status="aborted" if aborted else "complete", message=aborted)
    except (OSError, ValueError) as exc:
        print(f"error: could not write the flight log {path}: {exc}", file=sys.stderr)
        return False
    print(f"flight log: {written}" + (" (status aborted)" if aborted else ""), file=sys.stderr)
    return True


def _fail(code: int, message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return int(code)
