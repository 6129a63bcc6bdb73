"""Issue 3's "more drones lose stability without smoothing": the firmware-level finding and its margins.

Without smoothing every pulse makes the position setpoint jump, and the firmware's D terms kick:
the rate loop's int16 output limit is reached in a sizeable share of its ticks, never with a
moving average of 20. Yet no crash criterion comes close: the margins below are those measured
by ``benchmarks/stability_margins.py`` (6 seeds, 37 s each, in the issue 3 notes), pinned here
on a short run as fractions of the limits a drone would have to reach to fall.
"""

from __future__ import annotations

import math

import pytest

from benchmarks.stability_margins import GYRO_RANGE_DEG_S, run
from cosim.config.flight import QuadrotorConfig

SHORT = ["duration_s=8", "takeoff.landing_s=0"]
EKF_GATE_M = 0.05  # outlierFilterLighthouse.c: |r angle error| < 5 cm


@pytest.mark.slow
def test_the_rate_loop_saturates_only_without_smoothing_and_no_drone_nears_a_crash() -> None:
    none, ma = run("flight_no_smoothing", 1, SHORT, 5.0), run("flight_ma_20", 1, SHORT, 5.0)
    assert none["torque_limited_ticks"] > 0.05 and ma["torque_limited_ticks"] == 0.0
    assert none["rms_tilt_deg"] > 1.5 * ma["rms_tilt_deg"]
    quad = QuadrotorConfig()
    max_tw = 4 * quad.max_thrust_per_motor_n / (quad.mass_kg * 9.81)
    for r in (none, ma):
        assert r["crashes"] == []
        assert r["max_tilt_deg"] < math.degrees(quad.flip_tilt_rad) / 3
        assert r["peak_rate_deg_s"] < GYRO_RANGE_DEG_S / 5
        assert r["longest_below_0.5g_s"] == 0.0  # the supervisor's tumble test never starts counting
        assert r["integrator_at_limit_steps"] == 0.0  # no windup
        assert 0.8 < r["tw_min"] and r["tw_max"] < max_tw / 2
        assert r["max_ekf_error_m"] < EKF_GATE_M / 2
        assert r["closest_m"] > 2 * 2 * quad.rotor_radius_m  # twice the rotor-contact distance
    # the battery drains alike: the induced-power proxies differ by under 1 %
    assert abs(none["power_over_hover"] - ma["power_over_hover"]) < 0.01
