"""Stability margins of the paper's smoothing study at full fidelity (issue 3: "more drones lose stability").

For each ``configs/paper/flight_{no_smoothing,ema_0_8,ma_20}.toml`` and seed, one World run, its
quadrotor step run as plain Python (so that the firmware's saturations can be counted tick by tick);
statistics from ``--from`` to the landing, per 10 ms step, from the true state, each set beside
the firmware or physics limit it would have to reach for a drone to fall:

- crashes (collision, flip past 60 deg, ground impact);
- tilt (max, RMS) against the flip limit and the 20 deg tilt limit;
- the share of 2 ms ticks with a rate-loop output at its int16 limit, with a motor command
  lowered by ``powerDistributionCap`` (or clamped at full thrust) and with one at zero, and
  with one outside the PWM range [0, 65535] in the firmware's units (see ``PWM_SLOPE``);
- the share of steps with the horizontal velocity setpoint at the firmware's limit, and the
  largest jump of a velocity setpoint between steps;
- the share of steps with an attitude or rate integrator at its limit (windup);
- peak body rate against the BMI088's 2000 deg/s range; collective thrust over weight;
- the supervisor's tumble test (body-z specific force below 0.5 g for 1 s, below -0.2 g for
  0.1 s: ``SUPERVISOR_TUMBLE_CHECK_*``): the longest run below each;
- the largest altitude error, EKF position error and yaw error;
- the closest approach of two drone centres, and the smallest vertical separation of a pair
  less than 0.12 m apart horizontally (Crazyswarm's downwash ellipsoid);
- the induced-power proxy mean(sum f^1.5) (battery drain), relative to hover;
- the spread of the arithmetic-mean pairwise distance (the paper's figure).

Usage::

    python benchmarks/stability_margins.py --seeds 3 [--set dynamics.controller.power_distribution=clamp ...]

prints one JSON line per run and the per-smoothing mean (min, max) of every number.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import Any

import numpy as np

from cosim.config.loader import load_config
from cosim.core.jit import Bound, interpreted
from cosim.core.world import World
from cosim.dynamics import quadrotor_kernel, quadrotor_state

CONFIGS = ("flight_no_smoothing", "flight_ema_0_8", "flight_ma_20")
GYRO_RANGE_DEG_S = 2000.0  # BMI088 range set by the firmware (sensors_bmi088_bmp388.c)
DOWNWASH_XY_M = 0.12  # Crazyswarm's downwash ellipsoid, horizontal radius
# The firmware mixes in PWM units; the model in newtons, linearised at the thrust base PWM 36000
# with Foerster's slope (cosim/config/flight.py). A model command f (N) is the firmware's PWM
# 36000 + (f - f(36000)) / slope, so its PWM range [0, 65535] is this range of f:
PWM_SLOPE = 2 * 2.130295e-11 * 36000 + 1.032633e-6
F_BASE = 2.130295e-11 * 36000 ** 2 + 1.032633e-6 * 36000 + 5.484560e-4
PWM_LOW_N, PWM_HIGH_N = F_BASE - 36000 * PWM_SLOPE, F_BASE + (65535 - 36000) * PWM_SLOPE


class _TickCounter:
    """Wraps the quadrotor step's :func:`~cosim.dynamics.quadrotor_kernel.motor_commands` (as plain Python)
    to count the saturated ticks of each drone."""

    def __init__(self) -> None:
        self.torque = self.capped = self.zero = self.pwm_low = self.pwm_high = 0
        self.inner = interpreted(quadrotor_kernel.motor_commands)
        self.f_max = 0.0
        self.active = False  # counting: the step lies in the statistics' window

    def __call__(self, u: np.ndarray, at: int, p: quadrotor_state.Params, f_high: float, f: np.ndarray) -> None:
        if self.active:
            demand = u[at:at + 4]
            self.torque += int((np.abs(demand[1:]) > p.torque_limit).any())
            raw = np.concatenate((demand[:1], np.clip(demand[1:], -p.torque_limit, p.torque_limit))) @ p.mixer_t
            self.capped += int((raw > self.f_max).any())
            self.zero += int((raw < 0.0).any())
            self.pwm_low += int((raw < PWM_LOW_N).any())
            self.pwm_high += int((raw > PWM_HIGH_N).any())
        self.inner(u, at, p, f_high, f)


def _observer(world: World, t0: float, t1: float, stats: dict[str, Any],
              counter: _TickCounter) -> Callable[..., None]:
    dyn, s, est = world.dynamics, world.state, world.estimator
    g, m = world.cfg.dynamics.gravity_m_s2, dyn.airframe.mass
    n = s.n_agents
    low, neg = np.zeros(n), np.zeros(n)
    iu = np.triu_indices(n, 1)
    hover = 4 * (m * g / 4) ** 1.5
    v_max = world.cfg.swarming.max_speed_m_s
    last = np.zeros((n, 3))
    inner = dyn.step

    def step(command: np.ndarray, estimate: Any) -> None:
        counter.active = t0 <= dyn.time_s + world.cfg.dynamics.step_s <= t1
        inner(command, estimate)
        jump = float(np.abs(command[:, :2] - last[:, :2]).max())
        last[:] = command
        if not counter.active:
            return
        stats["jump"] = max(stats["jump"], jump)
        stats["vsp_limit"] += int((np.hypot(command[:, 0], command[:, 1]) >= 0.999 * v_max).sum())
        q = s.attitude
        r22 = 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)
        tilt = np.degrees(np.arccos(np.clip(r22, -1, 1)))
        bz = np.column_stack([2 * (q[:, 1] * q[:, 3] + q[:, 0] * q[:, 2]), 2 * (q[:, 2] * q[:, 3] - q[:, 0] * q[:, 1]),
                              r22])
        acc_z = (bz * (s.acceleration + [0.0, 0.0, g])).sum(axis=1) / g
        low[:] = np.where(acc_z < 0.5, low + 0.01, 0.0)
        neg[:] = np.where(acc_z < -0.2, neg + 0.01, 0.0)
        d = s.position[:, None] - s.position[None]
        dist = np.linalg.norm(d, axis=2)[iu]
        dxy = np.hypot(d[:, :, 0], d[:, :, 1])[iu]
        close = dxy < DOWNWASH_XY_M
        f = dyn.z[:, 18:22]
        ints = dyn.z[:, 9:15]
        wound = np.isclose(np.abs(ints), dyn.gains.integrator_high, rtol=0, atol=1e-12).any(axis=1)
        yaw_err = np.abs((dyn.yaw_setpoint - np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]),
                                                        1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2)) + np.pi)
                         % (2 * np.pi) - np.pi)
        for key, value in (("tilt", tilt.max()), ("rate", np.degrees(np.abs(s.body_rate)).max()),
                           ("low_run", low.max()), ("neg_run", neg.max()),
                           ("tw_max", f.sum(axis=1).max() / (m * g)),
                           ("z_err", np.abs(s.position[:, 2] - world.cfg.takeoff.altitude_m).max()),
                           ("ekf_err", np.linalg.norm(est.position() - s.position, axis=1).max()),
                           ("yaw_err", np.degrees(yaw_err).max())):
            stats[key] = max(stats[key], float(value))
        stats["tw_min"] = min(stats["tw_min"], float(f.sum(axis=1).min() / (m * g)))
        stats["near"] = min(stats["near"], float(dist.min()))
        if close.any():
            stats["dz_close"] = min(stats["dz_close"], float(np.abs(d[:, :, 2][iu][close]).min()))
        stats["tilt2"] += float(tilt @ tilt)
        stats["wound"] += int(wound.sum())
        stats["power"] += float((np.maximum(f, 0.0) ** 1.5).sum(axis=1).mean() / hover)
        stats["steps"] += n
        stats["samples"] += 1
        stats["am"].append(float(dist.mean()))

    return step


def run(name: str, seed: int, overrides: list[str], t0: float) -> dict[str, Any]:
    """One run of ``configs/paper/<name>.toml``: the numbers of the module docstring."""
    cfg = load_config(f"configs/paper/{name}.toml", [f"seed={seed}", *overrides]).config
    world = World(cfg, seed)
    t1 = cfg.duration_s - cfg.takeoff.landing_s
    crashes: list[tuple[float, int, str]] = []
    world.add_event_sink(lambda t, agent, kind, detail: crashes.append((round(t, 2), agent, str(detail)))
                         if kind == "crash" else None)
    stats: dict[str, Any] = {k: 0.0 for k in ("tilt", "rate", "low_run", "neg_run", "tw_max", "z_err", "ekf_err",
                                              "yaw_err", "tilt2", "power")}
    stats.update(tw_min=np.inf, near=np.inf, dz_close=np.inf, wound=0, steps=0, samples=0, am=[], jump=0.0,
                 vsp_limit=0)
    counter = _TickCounter()
    counter.f_max = world.dynamics.airframe.f_max
    world.dynamics.step = _observer(world, t0, t1, stats, counter)  # type: ignore[method-assign]
    dyn = world.dynamics
    # the step as plain Python, with the plain Params (the compiled step's structref has no Python fields)
    dyn._step = Bound(quadrotor_kernel.step, (*dyn._step.args[:3], dyn.params), compiled=False)
    ticks_source = interpreted(quadrotor_kernel._advance_ticks).__globals__  # what its motor_commands names
    ticks_source["motor_commands"] = counter
    try:
        world.run(cfg.duration_s)
    finally:
        ticks_source["motor_commands"] = counter.inner
    ticks, steps = world.dynamics.maps.ticks * max(stats["steps"], 1), max(stats["steps"], 1)
    tick_shares = {"torque_limited_ticks": counter.torque, "capped_ticks": counter.capped,
                   "zero_motor_ticks": counter.zero, "pwm_below_0_ticks": counter.pwm_low,
                   "pwm_above_65535_ticks": counter.pwm_high}
    return {
        "config": name, "seed": seed, "crashes": crashes,
        "max_tilt_deg": round(stats["tilt"], 2), "rms_tilt_deg": round(float(np.sqrt(stats["tilt2"] / steps)), 2),
        **{key: round(count / ticks, 5) for key, count in tick_shares.items()},
        "vsp_at_limit_steps": round(stats["vsp_limit"] / steps, 4), "max_vsp_jump_m_s": round(stats["jump"], 3),
        "integrator_at_limit_steps": round(stats["wound"] / steps, 5), "peak_rate_deg_s": round(stats["rate"], 1),
        "tw_min": round(stats["tw_min"], 3), "tw_max": round(stats["tw_max"], 3),
        "longest_below_0.5g_s": round(stats["low_run"], 2), "longest_below_-0.2g_s": round(stats["neg_run"], 2),
        "max_z_error_m": round(stats["z_err"], 4), "max_ekf_error_m": round(stats["ekf_err"], 4),
        "max_yaw_error_deg": round(stats["yaw_err"], 2), "closest_m": round(stats["near"], 3),
        "min_dz_within_0.12m_m": None if np.isinf(stats["dz_close"]) else round(stats["dz_close"], 3),
        "power_over_hover": round(stats["power"] / stats["samples"], 4),
        "am_std_mm": round(1000 * float(np.std(stats["am"])), 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--from", dest="t0", type=float, default=20.0, help="start of the statistics, s")
    parser.add_argument("--set", dest="overrides", action="append", default=[], help="config override KEY=VALUE")
    parser.add_argument("--configs", nargs="*", default=list(CONFIGS))
    args = parser.parse_args()
    rows = []
    for name in args.configs:
        for seed in range(1, args.seeds + 1):
            row = run(name, seed, args.overrides, args.t0)
            rows.append(row)
            print(json.dumps(row), flush=True)
    for name in args.configs:
        sub = [r for r in rows if r["config"] == name]
        numbers = {k: [r[k] for r in sub if isinstance(r[k], float | int) and not isinstance(r[k], bool)]
                   for k in sub[0] if k not in ("config", "seed", "crashes")}
        summary = {k: (round(float(np.mean(v)), 4), min(v), max(v)) for k, v in numbers.items() if v}
        print(json.dumps({"config": name, "crashes": sum(len(r["crashes"]) for r in sub), **summary}))


if __name__ == "__main__":
    main()
