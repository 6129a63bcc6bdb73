"""The outcome map of a formation sweep: outcome probabilities per cell and smoothing variant.

Reads the summary table of ``cosim sweep`` (one row per run, with
``formation_final`` from :func:`cosim.analysis.summary.summarize`) and
groups it by cell (the varied keys other than the smoothing) and variant
(the smoothing keys). Pure functions on pandas frames.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from functools import reduce
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from cosim.analysis.formation import Formation

if TYPE_CHECKING:
    from pydantic import BaseModel

SMOOTHING_KEYS = ("swarming.smoothing", "swarming.smoothing_alpha", "swarming.smoothing_window")
VARIANTS = ("none", "EMA 0.8", "EMA 0.2", "MA 10", "MA 20")
# The paper's single flight per condition: no smoothing stayed in the quincunx, every smoothing formed the pentagon
PAPER = {"none": Formation.QUINCUNX, "EMA 0.8": Formation.PENTAGON, "EMA 0.2": Formation.PENTAGON,
         "MA 10": Formation.PENTAGON, "MA 20": Formation.PENTAGON}
# A run's outcome: its formation when the landing starts, or crashed (fewer than four drones still
# flying then, so summarize() classifies no formation: formation_final is missing)
OUTCOMES = (*(f.value for f in Formation), "crashed")
Z_95 = 1.959963984540054


def wilson_interval(k: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n`` (95 % by default)."""
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k={k}, n={n}")
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return (0.0 if k == 0 else centre - half), (1.0 if k == n else centre + half)


def variant_label(smoothing: str, alpha: float, window: int) -> str:
    """The paper's name of a smoothing condition: ``none``, ``EMA 0.8``, ``MA 10``..."""
    if smoothing == "none":
        return "none"
    if smoothing == "exponential":
        return f"EMA {alpha:g}"
    if smoothing == "moving_average":
        return f"MA {int(window)}"
    raise ValueError(f"unknown swarming.smoothing {smoothing!r}")


def label_runs(table: pd.DataFrame, sweep: str, base: BaseModel | None = None) -> pd.DataFrame:
    """The complete runs of one sweep's table, with ``sweep``, ``cell`` and ``variant`` columns.

    ``cell`` names the varied keys other than the smoothing whose values differ
    from ``base`` (the sweep's base config; default: the sweep's first grid
    point) as ``key=value`` (last part of the dotted key, joined by ``, ``),
    ``base`` where none does.
    """
    missing = [k for k in SMOOTHING_KEYS if k not in table.columns]
    if missing:
        raise ValueError(f"sweep {sweep!r} does not vary the smoothing: no column {missing}")
    cell_keys = [k for k in _varied_keys(table) if k not in SMOOTHING_KEYS]
    first = table.loc[table["point"] == table["point"].min(), cell_keys].iloc[0]
    reference = first.to_dict() if base is None else {k: reduce(getattr, k.split("."), base) for k in cell_keys}
    done = table[table["status"] == "complete"].copy()
    done["sweep"] = sweep
    done["variant"] = [variant_label(*row) for row in done[list(SMOOTHING_KEYS)].itertuples(index=False)]
    done["cell"] = [_cell_label(dict(zip(cell_keys, row, strict=True)), reference) for row in
                    done[cell_keys].itertuples(index=False)]
    return done


def _cell_label(values: dict[str, object], reference: Mapping[str, object]) -> str:
    changed = [f"{key.rsplit('.', 1)[-1]}={value}" for key, value in values.items() if value != reference[key]]
    return ", ".join(changed) or "base"


def outcome_map(runs: pd.DataFrame) -> pd.DataFrame:
    """Outcome probabilities per (sweep, cell, variant), with 95 % Wilson intervals.

    Columns: ``n``; for each outcome of :data:`OUTCOMES` ``p_<name>``, ``lo_<name>``, ``hi_<name>``;
    ``where`` (:func:`where`); ``left_quincunx`` (pentagon or ring, i.e. the centre drone went out) with its
    interval; ``pentagon_time_median_s`` over the runs that end in the pentagon;
    ``am_std_median_m`` and ``am_gm_median`` (the AM distance's fluctuation and
    the AM/GM ratio over the last window); ``sync_time_median_s``. Rows keep the
    runs' order of appearance.
    """
    keys = ["sweep", "cell", "variant"]
    rows = []
    for key, group in runs.groupby(keys, sort=False):
        final = group["formation_final"].fillna("").astype(str).replace("", "crashed")
        unknown = sorted(set(final) - set(OUTCOMES))
        if unknown:
            raise ValueError(f"{key}: formation_final {unknown} is none of {OUTCOMES}")
        n = len(group)
        row: dict[str, object] = dict(zip(keys, key, strict=True)) | {"where": where(*key[:2]), "n": n}
        for outcome in OUTCOMES:
            row.update(_share(outcome, int((final == outcome).sum()), n))
        row.update(_share("left_quincunx", int(final.isin([Formation.PENTAGON, Formation.RING]).sum()), n))
        times = group.loc[final == Formation.PENTAGON.value, "pentagon_time_s"]
        row["pentagon_time_median_s"] = float(times.median()) if len(times) else math.nan
        row["am_std_median_m"] = float(group["distance_am_std_m"].median())
        row["am_gm_median"] = float(group["distance_am_gm_ratio"].median())
        row["sync_time_median_s"] = float(group["sync_time_s"].median())
        rows.append(row)
    return pd.DataFrame(rows)


def updated_map(committed: pd.DataFrame, fresh: pd.DataFrame) -> pd.DataFrame:
    """The ``committed`` outcome map with every sweep in ``fresh`` taken from ``fresh``.

    Rows are keyed by (sweep, cell, variant). A committed row of a sweep that
    ``fresh`` has is replaced in place by its fresh row, or dropped if ``fresh``
    lacks its key; rows of other sweeps are kept; fresh rows new to the map
    follow, in their order.
    """
    keys = ["sweep", "cell", "variant"]
    if fresh.duplicated(keys).any():
        raise ValueError(f"fresh rows repeat a key: {fresh.loc[fresh.duplicated(keys), keys].to_dict('records')}")
    by_key = {tuple(k): i for i, k in enumerate(fresh[keys].itertuples(index=False))}
    present, used = set(fresh["sweep"]), set()
    rows = []
    for record in committed.to_dict("records"):
        key = tuple(record[k] for k in keys)
        if record["sweep"] not in present:
            rows.append(record)
        elif key in by_key:
            rows.append(fresh.iloc[by_key[key]].to_dict())
            used.add(key)
    rows += [fresh.iloc[i].to_dict() for key, i in by_key.items() if key not in used]
    return pd.DataFrame(rows, columns=fresh.columns if len(fresh.columns) else committed.columns)


def where(sweep: str, cell: str) -> str:
    """Short name of a cell: the sweep's name after ``paper_outcomes_`` (``iid`` for none), the cell's first key."""
    return f"{sweep.removeprefix('paper_outcomes').strip('_') or 'iid'}: {cell.split(', ')[0]}"


def markdown(table: pd.DataFrame) -> str:
    """The outcome map as the Markdown table of docs/paper_outcomes.md, one row per cell and variant."""
    shares = (*OUTCOMES, "left_quincunx")
    lines = ["| cell | variant | n | " + " | ".join(s.replace("_", " ") for s in shares)
             + " | pentagon from (median s) | AM std (median mm) | AM/GM | sync (median s) |",
             "|---" * (len(shares) + 7) + "|"]
    for r in table.to_dict("records"):
        cells = [r["where"], r["variant"], str(r["n"]),
                 *(f"{r[f'p_{s}']:.2f} [{r[f'lo_{s}']:.2f}, {r[f'hi_{s}']:.2f}]" for s in shares),
                 _fixed(r["pentagon_time_median_s"], 1), _fixed(1e3 * r["am_std_median_m"], 1),
                 _fixed(r["am_gm_median"], 4), _fixed(r["sync_time_median_s"], 1)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fixed(value: float, digits: int) -> str:
    return "-" if math.isnan(value) else f"{value:.{digits}f}"


def paper_likelihood(table: pd.DataFrame, lenient: bool = False) -> pd.DataFrame:
    """Per (sweep, cell): the probability of the paper's five single-flight observations.

    ``p_all_five`` is the product over the five variants of the share of what
    the paper saw (:data:`PAPER`), ``p_upper`` the product of their 95 % upper
    bounds, ``weakest`` the variant of the smallest share. ``lenient`` counts
    a ring as the pentagon (a visual judgement of a flight would). A cell that
    lacks variants multiplies those it has (``n_variants``): an upper bound.
    """
    out = []
    for (sweep, cell), group in table.groupby(["sweep", "cell"], sort=False):
        probs, uppers = {}, []
        for variant, seen in PAPER.items():
            row = group[group["variant"] == variant]
            if not row.empty:
                name = "left_quincunx" if lenient and seen == Formation.PENTAGON else seen.value
                probs[variant] = float(row[f"p_{name}"].iloc[0])
                uppers.append(float(row[f"hi_{name}"].iloc[0]))
        out.append({"sweep": sweep, "cell": cell, "n_variants": len(probs),
                    "p_all_five": float(np.prod(list(probs.values()))), "p_upper": float(np.prod(uppers)),
                    "weakest": min(probs, key=probs.__getitem__), "p_weakest": min(probs.values())})
    return pd.DataFrame(out, columns=["sweep", "cell", "n_variants", "p_all_five", "p_upper", "weakest", "p_weakest"])


def _share(name: str, k: int, n: int) -> dict[str, float]:
    lo, hi = wilson_interval(k, n)
    return {f"p_{name}": k / n, f"lo_{name}": lo, f"hi_{name}": hi}


def _varied_keys(table: pd.DataFrame) -> Sequence[str]:
    """The table's config-key columns (dotted names) that take more than one value."""
    return [c for c in table.columns if "." in c and not c.startswith("summary.") and table[c].nunique() > 1]


def markdown_likelihood(table: pd.DataFrame) -> str:
    """Per cell, the probability of the paper's five flights, strict and lenient, as a Markdown table.

    A cell that lacks variants shows its upper bound as ``<= P (k of 5)``.
    """
    strict, lenient = paper_likelihood(table), paper_likelihood(table, lenient=True)
    lines = ["| cell | P(paper's five) | its 95 % bound | weakest (its P) | P lenient | its 95 % bound | "
             "weakest lenient (its P) |", "|---|---|---|---|---|---|---|"]
    for s, le in zip(strict.to_dict("records"), lenient.to_dict("records"), strict=True):
        part = "" if s["n_variants"] == len(PAPER) else f" ({s['n_variants']} of {len(PAPER)})"
        bound = "" if not part else "<= "
        lines.append(f"| {where(s['sweep'], s['cell'])}{part} | {bound}{s['p_all_five']:.4f} | {s['p_upper']:.4f} | "
                     f"{s['weakest']} ({s['p_weakest']:.2f}) | {bound}{le['p_all_five']:.4f} | {le['p_upper']:.4f} | "
                     f"{le['weakest']} ({le['p_weakest']:.2f}) |")
    return "\n".join(lines)
