"""Headline metrics of one complete result file (``cosim summary``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from scipy.ndimage import median_filter

from cosim.analysis.connectivity import connectivity_from_links, connectivity_summary
from cosim.analysis.formation import CODES, Formation, classify_codes, polygon_error
from cosim.analysis.metrics import (
    order_parameter,
    overlapping_frames,
    pairwise_distance_stats,
    settle_time,
    slot_uniformity,
)
from cosim.analysis.windows import FIDELITY_COUNTS, OUTCOME_COUNTS
from cosim.core.state import Status
from cosim.io.results import open_dataset, open_radio, read_attrs, read_provenance

SYNC_THRESHOLD = 0.99
SLOT_THRESHOLD = 0.5
WINDOW_S = 10.0
MAX_LINK_ROWS = 2_000_000  # networkx over more links per file would dominate `cosim summary`


def summarize(path: str | Path, radio: xr.Dataset | None = None) -> dict[str, Any]:
    """Compute the run's headline metrics; refuses files that are not complete results.

    ``radio``: the file's frame log if the caller has opened it already (:func:`open_radio`).
    """
    attrs = read_attrs(path)
    ds, radio = open_dataset(path), open_radio(path) if radio is None else radio
    t = ds["time"].values
    present = ds["status"].values == Status.FLYING
    r = order_parameter(ds["phase"].values, present)
    sync_s = settle_time(t, r >= SYNC_THRESHOLD)
    tx_settle_s = _tx_settle_time(str(attrs.get("tx_schedule", "")), t, ds, present, sync_s)
    out: dict[str, Any] = {
        "file": str(path),
        **({"status": f"ABORTED flight: {attrs.get('error_message', '')}"} if attrs["status"] == "aborted" else {}),
        "duration_s": float(attrs.get("duration_s", t[-1] if t.size else 0.0)),
        "n_agents": int(ds.sizes["agent"]),
        "n_present_final": int(present[-1].sum()) if t.size else 0,
        "order_parameter_final": _num(r[-1]) if t.size else None,
        "sync_time_s": _num(sync_s),
        "tx_schedule": str(attrs.get("tx_schedule", "")),
        "tx_settle_time_s": _num(tx_settle_s),
    }
    out.update(_distance_summary(t, ds, present))
    out.update(_formation_summary(ds, present))
    out.update(_formation_class_summary(t, ds, present, float(attrs.get("landing_start_s", math.inf))))
    out.update(_radio_summary(radio, tx_settle_s))
    out.update(_connectivity_summary(radio))
    return out


def formation_as_estimate_bias(path: str | Path) -> dict[str, Any]:
    """The formation metrics of a placement-error run read as a swarm with constant estimate biases.

    A drone whose position estimate is off by a constant ``b`` flies, in its
    estimates, exactly the run of a drone that estimates exactly and starts
    ``b`` off its spot: it acts on estimates only, and a command moves
    estimate and truth alike. Its truth is that run minus ``b``. So a run whose
    drones were placed ``d`` off their spots (``formation.placement_error_m``)
    is, minus ``d``, the true run of a swarm placed exactly whose estimates are
    off by ``d``. Returns ``formation_final``, ``pentagon_time_s``,
    ``distance_am_std_m`` and ``distance_am_gm_ratio`` of those positions, as
    :func:`summarize` does for the run itself.
    """
    # imported here: the scenario loads numba, ~1.5 CPU-s that `cosim summary` does not need
    from cosim.config.models import SimConfig
    from cosim.core.scenario import formation_positions

    attrs, ds = read_attrs(path), open_dataset(path)
    cfg = SimConfig.model_validate_json(read_provenance(path)["config_resolved_json"])
    spots = formation_positions(cfg.formation.model_copy(update={"placement_error_m": 0.0}), np.random.default_rng(0))
    n = len(spots)
    offset = np.zeros(ds["position"].shape[1:])
    offset[:n, :2] = ds["position"].values[0, :n, :2] - spots[:, :2]
    shifted = ds.assign(position=ds["position"] - offset)
    out = _formation_class_summary(ds["time"].values, shifted, ds["status"].values == Status.FLYING,
                                   float(attrs.get("landing_start_s", math.inf)))
    return {k: out[k] for k in ("formation_final", "pentagon_time_s", "distance_am_std_m", "distance_am_gm_ratio")}


def _connectivity_summary(radio: xr.Dataset) -> dict[str, Any]:
    """Who-hears-whom per link window (components, diameter, hidden terminals), from the link table."""
    status = str(radio.attrs.get("link_table", "absent"))
    out: dict[str, Any] = {"link_table": status}
    if "link_window" not in radio or radio.sizes["link"] > MAX_LINK_ROWS:
        return out
    out.update(connectivity_summary(connectivity_from_links(radio)))
    return out


def _tx_settle_time(schedule: str, t: np.ndarray, ds: xr.Dataset, present: np.ndarray, sync_s: float) -> float:
    """When the transmit schedule reached its steady state.

    dual_phase: hidden phases evenly spread (the 1 s running median of the slot
    uniformity below 0.5 from then on: a lost pulse makes DESYNC misjudge one
    neighbour and one slot wobble for a cycle, which is not a failure to settle);
    primary_phase: the primary phases synchronised; periodic_random: stationary from the start.
    """
    if schedule == "dual_phase":
        uniformity = slot_uniformity(ds["hidden_phase"].values, present)
        window = max(1, int(round(1.0 / float(np.median(np.diff(t)))))) if t.size > 1 else 1
        # "reflect": at the ends the window holds real samples only, not one sample repeated
        smoothed = median_filter(np.nan_to_num(uniformity, nan=np.inf), size=window, mode="reflect")
        return settle_time(t, smoothed < SLOT_THRESHOLD)
    if schedule == "primary_phase":
        return sync_s
    return float(t[0]) if t.size else math.nan


def _distance_summary(t: np.ndarray, ds: xr.Dataset, present: np.ndarray) -> dict[str, Any]:
    window = t >= (t[-1] - WINDOW_S) if t.size else np.zeros(0, dtype=bool)
    if not window.any():
        return {}
    stats = pairwise_distance_stats(ds["position"].values[window], present[window])
    if np.isnan(stats["am"]).all():  # never two drones flying at once: no pairwise distance to report
        names = ("mean_distance_am_m", "mean_distance_gm_m", "distance_min_m", "distance_max_m")
        return {"distance_window_s": WINDOW_S, **dict.fromkeys(names)}
    return {
        "distance_window_s": WINDOW_S,
        "mean_distance_am_m": _num(np.nanmean(stats["am"])),
        "mean_distance_gm_m": _num(np.nanmean(stats["gm"])),
        "distance_min_m": _num(np.nanmin(stats["min"])),
        "distance_max_m": _num(np.nanmax(stats["max"])),
    }


def _formation_summary(ds: xr.Dataset, present: np.ndarray) -> dict[str, Any]:
    if ds.sizes["time"] == 0 or present[-1].sum() < 3:
        return {"formation_radial_error": None, "formation_angle_error_deg": None}
    xy = ds["position"].values[-1, present[-1], :2]
    radial, angular = polygon_error(xy)
    return {"formation_radial_error": float(radial), "formation_angle_error_deg": float(angular)}


def _formation_class_summary(t: np.ndarray, ds: xr.Dataset, present: np.ndarray, landing_s: float) -> dict[str, Any]:
    """The formation when swarming ends (the landing's start, else the last sample) and what led to it.

    ``pentagon_time_s``: from when the pentagon holds until then (only samples
    since the set of flying drones last changed count). ``distance_am_std_m`` and
    ``distance_am_gm_ratio``: the standard deviation of the arithmetic mean
    distance and the mean AM/GM ratio over the ``WINDOW_S`` before then.
    """
    out: dict[str, Any] = dict.fromkeys(
        ("formation_final", "formation_time_s", "pentagon_time_s", "distance_am_std_m", "distance_am_gm_ratio"))
    end = int(np.searchsorted(t, landing_s, side="right")) if t.size else 0
    if end == 0 or present[end - 1].sum() < 4:
        return out
    flying = present[end - 1]
    changed = np.flatnonzero((present[:end] != flying).any(axis=1))
    start = int(changed[-1]) + 1 if changed.size else 0
    xy = ds["position"].values[start:end][:, flying, :2]
    codes = classify_codes(xy)
    held = settle_time(t[start:end], codes == CODES.index(Formation.PENTAGON))
    recent = ds["position"].values[start:end][t[start:end] >= t[end - 1] - WINDOW_S][:, flying]
    stats = pairwise_distance_stats(recent, np.ones(recent.shape[:2], dtype=bool))
    out.update(formation_final=CODES[int(codes[-1])].value, formation_time_s=float(t[end - 1]),
               pentagon_time_s=_num(held), distance_am_std_m=float(np.std(stats["am"])),
               distance_am_gm_ratio=float(np.mean(stats["am"] / stats["gm"])))
    return out


def _radio_summary(radio: xr.Dataset, settle_s: float) -> dict[str, Any]:
    start = radio["tx_start"].values
    overlapped = overlapping_frames(start, radio["tx_end"].values)
    out: dict[str, Any] = {"n_frames": int(start.size)}
    windows = {"all": np.ones(start.size, dtype=bool)}
    if not math.isnan(settle_s):
        windows["before_settle"] = start < settle_s
        windows["after_settle"] = start >= settle_s
    for name, mask in windows.items():
        names = (*OUTCOME_COUNTS, *(k for k in FIDELITY_COUNTS if f"n_{k}" in radio))
        counts = {k: int(radio[f"n_{k}"].values[mask].sum()) for k in names}
        receptions = sum(counts.values())
        out[f"frames_{name}"] = int(mask.sum())
        out[f"frames_overlapping_fraction_{name}"] = float(overlapped[mask].mean()) if mask.any() else None
        out[f"receptions_{name}"] = receptions
        for k in ("delivered", "collided"):
            out[f"{k}_fraction_{name}"] = counts[k] / receptions if receptions else None
        out[f"collisions_{name}"] = counts["collided"]
    return out


def _num(value: float | np.floating[Any]) -> float | None:
    value = float(value)
    return None if math.isnan(value) else value
