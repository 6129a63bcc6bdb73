"""cosim benchmarks: every case in a fresh subprocess, one after another; one Markdown table and one JSON file.

Usage: .venv/bin/python benchmarks/run.py [--quick] [--out benchmarks/out/results.json] [--ns3 FILE.jsonl]

``--quick`` skips the per-receiver reference medium at N = 200 (minutes of
CPU) and runs the swarm and full-fidelity cases at fewer N for 10 s; the
records say so and nothing is extrapolated. The scaling plot (cost per sim-s
against N, log-log, per series, fitted exponents) goes next to the JSON. ``--ns3`` merges the
JSON lines of ``benchmarks/ns3/broadcast.py`` (see
``ns3_side_by_side.sh``) into the table and compares CPU seconds.
See benchmarks/README.md for what each case measures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from scaling import exponent_lines, plot

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CONFIG = "configs/n5_quincunx.toml"
FULL_CONFIG = "configs/n5_quincunx_quadrotor.toml"
SWARM_CONFIG = "configs/range_limited_n100.toml"
NODES = (5, 50, 200)
SWARM_NODES, SWARM_NODES_QUICK = (5, 20, 50, 100, 300, 1000), (5, 20, 100)
FULL_NODES, FULL_NODES_QUICK = ((16, 60.0), (100, 60.0), (1000, 10.0)), ((16, 10.0),)  # (N, simulated s)
SWARM_SIM_S, QUICK_SIM_S = 60.0, 10.0
SCALE_SIM_S = {3000: 20.0, 10000: 6.0}  # issue 19's range-limited sizes: short enough to run in minutes
DENSITY_PER_M2 = 1e-4  # range-limited swarms: ~10 drones within the 177 m range, at every N
ONE_DOMAIN_BOX_M = 30.0  # every pair in range
FIDELITIES = ("physical", "reference", "ideal")  # physical: the compiled medium (with numba)
OUTCOME_KEYS = ("frames", "outcome_counts", "outcome_digest")  # must agree between fast and reference
SHORT_REPEATS = 5  # the sub-second cases (import, n5_quincunx) run this often; the median is reported
NS3_ALOHA_AIRTIME_S = (32 + 12) * 8 / 250e3  # ns-3 aloha: 32 B + its 12 B MAC header at 250 kb/s, 1.408 ms
Record = dict[str, Any]


@dataclass(frozen=True)
class Case:
    """One subprocess to run ``repeat`` times: ``label`` names its record, ``skip`` says why it is not run."""

    label: Record
    argv: tuple[str, ...]
    skip: str | None = None
    repeat: int = 1

    @property
    def name(self) -> str:
        """What ``--only`` matches: the label's values, e.g. ``broadcast 200 physical cosim``."""
        return " ".join(str(v) for v in self.label.values())


def plan(quick: bool, sim_s: float, seed: int) -> list[Case]:
    """Every case, in run order."""
    cases = [Case({"scenario": "import cosim.core.runner"}, ("import",), repeat=SHORT_REPEATS)]
    for n in NODES:
        for fidelity in FIDELITIES:
            skip = "--quick" if quick and fidelity == "reference" and n == 200 else None
            argv = ("broadcast", "--n", str(n), "--fidelity", fidelity, "--sim-s", str(sim_s), "--seed", str(seed))
            cases.append(Case({"scenario": "broadcast", "N": n, "fidelity": fidelity, "engine": "cosim"}, argv, skip))
    cases.append(Case({"scenario": "n5_quincunx pipeline"}, ("pipeline", "--config", CONFIG), repeat=SHORT_REPEATS))
    cases.append(Case({"scenario": "n5_quincunx world only"}, ("world", "--config", CONFIG), repeat=SHORT_REPEATS))
    cases.append(Case({"scenario": "n5_quincunx world only (numpy)"}, ("world", "--config", CONFIG, "--numpy"),
                      repeat=SHORT_REPEATS))
    return cases + full_fidelity_cases(quick) + swarm_cases(quick)


def full_fidelity_cases(quick: bool) -> list[Case]:
    """Quadrotor + Lighthouse EKF + radio: the n5 config (pipeline and world), then grids of 16, 100, 1000 (world)."""
    ekf = ("--set", "estimator.model=lighthouse_ekf")
    cases = [Case({"scenario": f"full fidelity {part}"}, (part, "--config", FULL_CONFIG, *ekf, "--label",
                                                          f"full fidelity {part}")) for part in ("pipeline", "world")]
    for n, duration in FULL_NODES_QUICK if quick else FULL_NODES:
        sets = ("formation.kind=grid", f"formation.count={n}", f"duration_s={duration}", "takeoff.landing_s=0")
        argv = ("world", "--config", FULL_CONFIG, *ekf, "--label", "full fidelity world",
                *(x for s in sets for x in ("--set", s)))
        cases.append(Case({"scenario": "full fidelity world", "N": n}, argv))
    return cases


def swarm_cases(quick: bool) -> list[Case]:
    """Kinematic + radio, 10 Hz each, whole pipeline: one collision domain and range-limited at fixed density."""
    cases = []
    duration = QUICK_SIM_S if quick else SWARM_SIM_S
    for n in SWARM_NODES_QUICK if quick else SWARM_NODES:
        for label, box in (("kinematic+radio one domain", ONE_DOMAIN_BOX_M),
                           ("kinematic+radio range-limited", (n / DENSITY_PER_M2) ** 0.5)):
            sets = (f"formation.count={n}", f"formation.box_m=[{box:.1f},{box:.1f}]", f"duration_s={duration}")
            argv = ("pipeline", "--config", SWARM_CONFIG, "--label", label, *(x for s in sets for x in ("--set", s)))
            cases.append(Case({"scenario": label, "N": n}, argv))
    if quick:
        return cases
    for n, sim_s in SCALE_SIM_S.items():  # range-limited only: one domain this large hears on every pair
        box = (n / DENSITY_PER_M2) ** 0.5
        sets = (f"formation.count={n}", f"formation.box_m=[{box:.1f},{box:.1f}]", f"duration_s={sim_s}")
        label = "kinematic+radio range-limited"
        argv = ("pipeline", "--config", SWARM_CONFIG, "--label", label, *(x for s in sets for x in ("--set", s)))
        cases.append(Case({"scenario": label, "N": n}, argv))
    return cases


def run_case(case: Case, against: Path | None = None) -> list[Record]:
    """Run one case (or record why not); of repeats, the run with the median CPU time, all CPU times kept.

    With ``against`` (another checkout with its own ``.venv``), each repeat runs there
    right after here, with the same arguments: the second record is that checkout's.
    """
    if case.skip is not None:
        return [{**case.label, "skipped": case.skip}]
    trees = [ROOT] if against is None else [ROOT, against]
    runs: list[list[Record]] = [[] for _ in trees]
    for _ in range(case.repeat):
        for i, root in enumerate(trees):
            runs[i].append(run_once(case.argv, root))
    out = []
    for root, tree_runs in zip(trees, runs, strict=True):
        tree_runs.sort(key=lambda r: r["cpu_s"])
        record = {**tree_runs[len(tree_runs) // 2], "repeats": len(tree_runs),
                  "cpu_s_runs": [r["cpu_s"] for r in tree_runs]}
        if root != ROOT:
            record["against"] = _git("rev-parse", "--short", "HEAD", root=root)
        out.append(record)
    return out


def run_once(argv: tuple[str, ...], root: Path = ROOT) -> Record:
    """One run of ``cases.py ARGV`` of checkout ``root`` in a fresh interpreter (its ``.venv`` unless this one's)."""
    python = sys.executable if root == ROOT else str(root / ".venv" / "bin" / "python")
    print(f"  {'' if root == ROOT else '[against] '}{' '.join(argv)} ...", end="", file=sys.stderr, flush=True)
    load = _loadavg()
    t0 = time.perf_counter()
    done = subprocess.run([python, str(root / "benchmarks" / "cases.py"), *argv], cwd=root, capture_output=True,
                          text=True, check=False)
    if done.returncode != 0:
        sys.exit(f"\ncase {' '.join(argv)} failed (exit {done.returncode}):\n{done.stderr}")
    print(f" {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return {**json.loads(done.stdout.splitlines()[-1]), "loadavg_before": load}


def ns3_records(path: Path) -> list[Record]:
    """Records from benchmarks/ns3/broadcast.py JSON lines; a later line supersedes an earlier one of the same case."""
    latest: dict[tuple[str, int], Record] = {}
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        x = json.loads(line)
        if x.get("py_rx"):
            continue
        n = x["nodes"]
        latest[(x["model"], n)] = {
            "scenario": "broadcast", "N": n, "fidelity": f"ns-3 {x['model']}", "engine": f"ns-3 {x['ns3_version']}",
            "sim_s": x["sim_time_s"], "wall_s": x["run_s"], "cpu_s": x["run_cpu_s"], "setup_wall_s": x["setup_s"],
            "import_wall_s": x["import_s"], "kernel_events": x["events"], "events_counted": "executed",
            "frames": x["tx_frames"], "receptions_offered": x["tx_frames"] * (n - 1), "delivered": x["rx_frames"],
            "peak_rss_mib": x["max_rss_MiB"], "source": str(path),
        }
    return list(latest.values())


def derive(r: Record) -> Record:
    """Add the rates; every one is None where its inputs are missing."""
    def per(num: str, den: str) -> float | None:
        a, b = r.get(num), r.get(den)
        return a / b if a is not None and b else None

    r["sim_s_per_wall_s"] = per("sim_s", "wall_s")
    r["sim_s_per_cpu_s"] = per("sim_s", "cpu_s")
    r["events_per_cpu_s"] = per("kernel_events", "cpu_s")
    r["receptions_offered_per_cpu_s"] = per("receptions_offered", "cpu_s")
    r["delivery_ratio"] = per("delivered", "receptions_offered")
    return r


def find(records: list[Record], scenario: str, n: int | None = None, fidelity: str | None = None) -> Record | None:
    """The measured record of a case (of this checkout), or None if absent or skipped."""
    for r in records:
        if "against" in r:
            continue
        if r["scenario"] == scenario and n in (None, r.get("N")) and fidelity in (None, r.get("fidelity")):
            return None if "skipped" in r else r
    return None


# -- printing ----------------------------------------------------------------------------

COLUMNS = (
    ("case", "scenario", str), ("fidelity", "fidelity", str), ("N", "N", str), ("sim s", "sim_s", "{:g}"),
    ("wall s", "wall_s", "{:.3f}"), ("CPU s", "cpu_s", "{:.3f}"), ("sim-s/wall-s", "sim_s_per_wall_s", "{:,.2f}"),
    ("sim-s/CPU-s", "sim_s_per_cpu_s", "{:,.2f}"), ("events", "kernel_events", "{:,}"),
    ("events/CPU-s", "events_per_cpu_s", "M"), ("offered rx/CPU-s", "receptions_offered_per_cpu_s", "M"),
    ("delivery", "delivery_ratio", "{:.4f}"), ("peak RSS MiB", "peak_rss_mib", "{:.0f}"),
    ("output MiB", "output_bytes", "MiB"),
)


def cell(value: Any, fmt: Any) -> str:
    """One table cell: '-' for missing, M = millions, MiB from bytes."""
    if value is None:
        return "-"
    if fmt == "M":
        return f"{value / 1e6:.2f} M"
    if fmt == "MiB":
        return f"{value / 2**20:.2f}"
    return fmt(value) if callable(fmt) else fmt.format(value)


def table(records: list[Record]) -> str:
    """The Markdown table of every record (skipped ones say so)."""
    lines = ["| " + " | ".join(c[0] for c in COLUMNS) + " |",
             "|" + "|".join("---" if i < 2 else "---:" for i in range(len(COLUMNS))) + "|"]
    for r in records:
        if "skipped" in r:
            cells = [r["scenario"], r["fidelity"], str(r["N"]), f"skipped ({r['skipped']})"] + [""] * (len(COLUMNS) - 4)
        else:
            cells = [cell(r.get(key), fmt) for _, key, fmt in COLUMNS]
            if "against" in r:
                cells[0] += f" ({r['against']})"
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_order(records: list[Record]) -> list[Record]:
    """Broadcast rows by N (cosim first, then ns-3), then the pipeline rows; the import row is printed apart."""
    bcast = [r for r in records if r["scenario"] == "broadcast"]
    rest = [r for r in records if r["scenario"] not in ("broadcast", "import cosim.core.runner")]
    return sorted(bcast, key=lambda r: (r["N"], r["engine"] != "cosim")) + rest


def summary(records: list[Record]) -> list[str]:
    """Radio, import, ratio and recorder-share lines printed under the table."""
    out = []
    b = find(records, "broadcast", fidelity="physical")
    if b is not None:
        out.append(
            f"Radio: ESB {b['data_rate']}, {b['airtime_s'] * 1e3:.3f} ms on air for 32 B ((89 + 8 n) / rate) "
            f"+ {b['ramp_up_s'] * 1e6:.0f} us TX ramp-up "
            f"(sender deaf {(b['airtime_s'] + b['ramp_up_s']) * 1e3:.3f} ms); "
            f"ns-3 aloha: {NS3_ALOHA_AIRTIME_S * 1e3:.3f} ms. "
            f"Audible range {b['audible_range_m']:.0f} m: one collision domain."
        )
    imp = find(records, "import cosim.core.runner")
    if imp is not None:
        out.append(f"Cold `import cosim.core.runner` (excluded above): {imp['wall_s']:.3f} s wall, "
                   f"{imp['cpu_s']:.3f} s CPU.")
    out += ratio_lines(records)
    out += against_lines(records)
    out += swarm_lines(records)
    out += exponent_lines(records)
    pipe, world = find(records, "n5_quincunx pipeline"), find(records, "n5_quincunx world only")
    if pipe is not None and world is not None:
        out.append(
            f"n5_quincunx: whole pipeline {pipe['sim_s_per_wall_s']:.1f} sim-s/wall-s "
            f"({pipe['sim_s_per_cpu_s']:.1f} sim-s/CPU-s); World without recorder {world['sim_s_per_wall_s']:.1f} "
            f"sim-s/wall-s ({world['sim_s_per_cpu_s']:.1f} sim-s/CPU-s); recorder + HDF5 + provenance = "
            f"{1 - world['cpu_s'] / pipe['cpu_s']:.0%} of the pipeline's CPU."
        )
    numpy_world = find(records, "n5_quincunx world only (numpy)")
    if world is not None and numpy_world is not None:
        out.append(f"n5_quincunx World, compiled kernels ({world.get('code', '?')}) vs every NumPy reference path: "
                   f"{numpy_world['cpu_s'] / world['cpu_s']:.2f}x less CPU ({numpy_world['cpu_s']:.3f} / "
                   f"{world['cpu_s']:.3f} CPU-s, medians).")
    return out


SWARM_TARGETS = (("kinematic+radio one domain", None, 1.0), ("kinematic+radio range-limited", 1000, 20.0),
                 ("kinematic+radio range-limited", None, 1.0))
"""(scenario, N or None for the largest measured, real-time factor per CPU-s wanted): issues 8 and 19."""
RSS_TARGET_MIB, RESULT_TARGET_MIB_PER_MIN = 4096, 2048


def swarm_lines(records: list[Record]) -> list[str]:
    """The issue-8 / 19 targets: real-time factor, peak RSS, result size per simulated minute."""
    out = []
    for label, n, target in SWARM_TARGETS:
        rs = [r for r in records if r["scenario"] == label and "skipped" not in r and "against" not in r
              and (n is None or r["N"] == n)]
        if not rs:
            continue
        r = max(rs, key=lambda x: x["N"])
        rate = r["sim_s_per_cpu_s"]
        per_min = r["output_bytes"] / 2**20 * 60.0 / r["sim_s"]
        out.append(f"{label}, N = {r['N']}, {r['sim_s']:g} s: {rate:.2f}x real time per CPU-s "
                   f"({r['sim_s_per_wall_s']:.2f}x wall; "
                   f"target >= {target:g}x: {'met' if rate >= target else 'NOT met'}), "
                   f"peak RSS {r['peak_rss_mib']:.0f} MiB (< {RSS_TARGET_MIB}), result {r['output_bytes'] / 2**20:.1f} "
                   f"MiB = {per_min:.0f} MiB per simulated minute (< {RESULT_TARGET_MIB_PER_MIN}).")
    return out


def against_lines(records: list[Record]) -> list[str]:
    """Per case run in both checkouts (``--against``): sim-s per CPU-s here and there, and their ratio."""
    out = []
    for there in (r for r in records if "against" in r and "skipped" not in r):
        here = find(records, there["scenario"], there.get("N"), there.get("fidelity"))
        if here is not None:
            out.append(f"{there['scenario']}, N = {there.get('N')}: {here['sim_s_per_cpu_s']:,.1f} sim-s/CPU-s here "
                       f"vs {there['sim_s_per_cpu_s']:,.1f} at {there['against']} "
                       f"({here['sim_s_per_cpu_s'] / there['sim_s_per_cpu_s']:.2f}x; CPU s {here['cpu_s']:.3f} "
                       f"vs {there['cpu_s']:.3f}, medians).")
    return out


def ratio_lines(records: list[Record]) -> list[str]:
    """fast/reference speed-ups and cosim-vs-ns-3 CPU-second ratios, measured in this run."""
    out = []
    for n in NODES:
        fast, ref = find(records, "broadcast", n, "physical"), find(records, "broadcast", n, "reference")
        if fast is not None and ref is not None:
            same = all(fast[k] == ref[k] for k in OUTCOME_KEYS)
            out.append(f"N = {n}: fast/reference speed-up {ref['cpu_s'] / fast['cpu_s']:.1f}x in CPU "
                       f"({ref['cpu_s']:.2f} / {fast['cpu_s']:.3f} CPU-s); outcomes "
                       f"{'identical' if same else 'DIFFER'}; delivery ratio {fast['delivery_ratio']:.4f} "
                       f"(fast) / {ref['delivery_ratio']:.4f} (reference).")
        for model in ("aloha", "simple"):
            peer = find(records, "broadcast", n, f"ns-3 {model}")
            if fast is not None and peer is not None:
                r = peer["cpu_s"] / fast["cpu_s"]
                verdict = f"cosim {r:.1f}x faster" if r >= 1 else f"cosim {1 / r:.1f}x slower"
                out.append(f"N = {n}: cosim physical {fast['sim_s_per_cpu_s']:,.1f} sim-s/CPU-s vs ns-3 {model} "
                           f"{peer['sim_s_per_cpu_s']:,.1f}: CPU {fast['cpu_s']:.3f} s vs {peer['cpu_s']:.3f} s, "
                           f"{verdict}.")
    return out


def check_outcomes(records: list[Record]) -> list[str]:
    """Problems where the fast (compiled) and the reference medium disagree (they must not)."""
    problems = []
    for n in NODES:
        fast, ref = find(records, "broadcast", n, "physical"), find(records, "broadcast", n, "reference")
        if fast is None or ref is None:
            continue
        for key in OUTCOME_KEYS:
            if fast[key] != ref[key]:
                problems.append(f"N = {n}: {key} differs: physical {fast[key]} vs reference {ref[key]}")
    return problems


# -- provenance of a run -------------------------------------------------------------------

def _loadavg() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def _git(*args: str, root: Path = ROOT) -> str:
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=False).stdout.strip()


def meta(argv: list[str]) -> Record:
    """Date, machine, versions, git state and load: what the numbers depend on."""
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    return {
        "date_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"), "cpu": cpu,
        "nproc": os.cpu_count(), "platform": platform.platform(),
        "python": platform.python_version(),
        "packages": {p: metadata.version(p) for p in ("simpy", "numpy", "h5py", "pydantic", "cosim")},
        "git_commit": _git("rev-parse", "HEAD"), "git_dirty_files": _git("status", "--porcelain").splitlines(),
        "loadavg_start": _loadavg(), "argv": argv,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the cases, print the table and ratios, write the JSON; 1 if fast and reference disagree."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the reference medium at N = 200")
    ap.add_argument("--out", type=Path, default=HERE / "out" / "results.json")
    ap.add_argument("--ns3", type=Path, help="JSON lines of benchmarks/ns3/broadcast.py to merge in")
    ap.add_argument("--sim-s", type=float, default=60.0, help="simulated seconds of the broadcast cases")
    ap.add_argument("--seed", type=int, default=1, help="positions and phases of the broadcast cases")
    ap.add_argument("--only", action="append", metavar="TEXT",
                    help="run only the cases whose scenario, N, fidelity contain TEXT, e.g. 'broadcast 200 physical' "
                         "(repeatable)")
    ap.add_argument("--repeats", type=int, default=1, help="run every case at least this often (the median is kept)")
    ap.add_argument("--against", type=Path, metavar="CHECKOUT",
                    help="another checkout with its own .venv: every case runs there too, right after here")
    a = ap.parse_args(argv)
    info = meta(sys.argv if argv is None else argv)
    cases = [c for c in plan(a.quick, a.sim_s, a.seed) if not a.only or any(t in c.name for t in a.only)]
    cases = [dataclasses.replace(c, repeat=max(c.repeat, a.repeats)) for c in cases]
    records = [r for case in cases for r in run_case(case, a.against)]
    if a.ns3 is not None:
        records += ns3_records(a.ns3)
    records = [r if "skipped" in r else derive(r) for r in records]
    info["loadavg_end"] = _loadavg()
    problems = check_outcomes(records)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"meta": info, "records": records, "problems": problems}, indent=1) + "\n")
    print(f"{info['date_utc']}, {info['cpu']} x {info['nproc']}, Python {info['python']}, "
          f"load {info['loadavg_start']} -> {info['loadavg_end']}\n")
    print(table(table_order(records)) + "\n")
    print("\n".join(f"* {line}" for line in summary(records)))
    png = plot(records, a.out.with_name("scaling.png"))
    print(f"\nJSON: {a.out}" + (f"; scaling plot: {png}" if png else ""))
    for p in problems:
        print(f"FAST AND REFERENCE DISAGREE: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
