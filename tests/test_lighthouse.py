"""Lighthouse V2 geometry: base stations, sweep angles and their Jacobian, visibility, outlier gate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.config.estimation import BaseStationConfig, LighthouseConfig
from cosim.estimation.ekf import linearize
from cosim.estimation.imu import quat_exp, rotation
from cosim.estimation.kernels import visible
from cosim.estimation.lighthouse import (
    _GATE_ACCEPT,
    _GATE_WINDOW,
    GATE_UNIT_S,
    GATE_WINDOW_MAX,
    GATE_WINDOW_MIN,
    TILTS_RAD,
    BaseStation,
    deck_sensors,
    gate_reference,
    sweep_angles,
    sweep_linearization,
    to_rotor_frame,
)

STATIONS = [BaseStation.from_config(b) for b in LighthouseConfig().base_stations]


def _plane_point(alpha: float, tilt: float, along: float, up: float) -> np.ndarray:
    """A point on the light plane of tilt ``tilt`` at rotor angle ``alpha``, built from the plane itself.

    At ``alpha`` the untilted plane contains the rotor axis and ``u = (cos a, sin a, 0)``; tilting turns
    it about ``u`` by ``tilt``, so its normal is ``cos t (-sin a, cos a, 0) + sin t (0, 0, 1)``.
    """
    u = np.array([math.cos(alpha), math.sin(alpha), 0.0])
    normal = math.cos(tilt) * np.array([-math.sin(alpha), math.cos(alpha), 0.0]) + math.sin(tilt) * np.array([0, 0, 1])
    return along * u + up * np.cross(normal, u)


@pytest.mark.parametrize("plane", [0, 1])
@pytest.mark.parametrize("alpha", [-1.2, -0.3, 0.0, 0.4, 1.1])
@pytest.mark.parametrize(("along", "up"), [(3.0, 0.0), (2.0, 0.8), (4.0, -1.5), (0.5, 0.3)])
def test_sweep_angle_matches_the_plane_that_contains_the_point(plane: int, alpha: float, along: float,
                                                               up: float) -> None:
    """Every point of the tilted light plane at rotor angle alpha is predicted at alpha."""
    point = _plane_point(alpha, TILTS_RAD[plane], along, up)
    assert sweep_angles(point)[plane] == pytest.approx(alpha, abs=1e-12)


def test_sweep_angles_closed_forms() -> None:
    """In the rotor plane both angles are the azimuth; on the x axis they are asin(z tan t / x)."""
    np.testing.assert_allclose(sweep_angles(np.array([2.0, 1.0, 0.0])), [math.atan2(1, 2)] * 2, atol=1e-15)
    x, z = 3.0, 0.9
    expected = [math.asin(z * math.tan(-math.pi / 6) / x), math.asin(z * math.tan(math.pi / 6) / x)]
    np.testing.assert_allclose(sweep_angles(np.array([x, 0.0, z])), expected, atol=1e-15)
    assert TILTS_RAD.tolist() == [-math.pi / 6, math.pi / 6]  # the firmware's -t30, +t30


def test_sweep_gradient_matches_finite_differences() -> None:
    """The closed-form Jacobian of mm_sweep_angles.c equals central differences in the rotor frame."""
    rng = np.random.default_rng(3)
    local = np.column_stack([rng.uniform(1.0, 4.0, 50), rng.uniform(-2.0, 2.0, 50), rng.uniform(-1.5, 1.5, 50)])
    alpha, gradient, r, ok = sweep_linearization(local)
    assert ok.all()
    np.testing.assert_allclose(alpha, sweep_angles(local), atol=1e-15)
    np.testing.assert_allclose(r[:, 0], np.hypot(local[:, 0], local[:, 1]))
    h = 1e-6
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        numeric = (sweep_angles(local + step) - sweep_angles(local - step)) / (2 * h)
        np.testing.assert_allclose(gradient[:, :, axis], numeric, rtol=1e-6, atol=1e-8)


def test_world_jacobian_matches_finite_differences_with_attitude_and_station_pose() -> None:
    """H = d alpha / d p in the world frame, through sensor offsets, drone attitude and station pose."""
    rng = np.random.default_rng(4)
    m = 6
    position = np.column_stack([rng.uniform(-1.5, 1.5, m), rng.uniform(-1.5, 1.5, m), rng.uniform(0.3, 2.0, m)])
    R = rotation(quat_exp(rng.normal(0.0, 0.3, (m, 3))))
    sensors = deck_sensors(0.030, 0.015)
    for station in STATIONS:
        lin = linearize(position, R, station, sensors)
        h = 1e-6
        for axis in range(3):
            step = np.zeros(3)
            step[axis] = h
            numeric = (linearize(position + step, R, station, sensors).alpha
                       - linearize(position - step, R, station, sensors).alpha) / (2 * h)
            np.testing.assert_allclose(lin.H[:, :, axis], numeric, rtol=1e-6, atol=1e-8)


def test_default_stations_face_the_room_centre() -> None:
    """Orthonormal, upright, looking at (0, 0, 1); rotor periods from the channel table."""
    for station, cfg in zip(STATIONS, LighthouseConfig().base_stations):
        R = station.rotation
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
        assert np.linalg.det(R) == pytest.approx(1.0)
        assert R[2, 1] == pytest.approx(0.0, abs=1e-15)  # no roll: the left axis stays horizontal
        local = to_rotor_frame(np.array(cfg.look_at_m), station)
        np.testing.assert_allclose(local[1:], [0.0, 0.0], atol=1e-12)
        assert local[0] > 0.0
    assert STATIONS[0].period_s == pytest.approx(959000 / 48e6)
    assert STATIONS[1].period_s == pytest.approx(957000 / 48e6)
    assert 1 / BaseStation.from_config(BaseStationConfig(position_m=[1, 1, 2], channel=16)).period_s == \
        pytest.approx(54.1, abs=0.02)


def test_deck_sensors_are_the_firmware_rectangle() -> None:
    """lighthouse_position_est.c: (+-0.015, +-0.0075, 0) m, back-left first."""
    expected = [[-0.015, 0.0075, 0], [-0.015, -0.0075, 0], [0.015, 0.0075, 0], [0.015, -0.0075, 0]]
    np.testing.assert_allclose(deck_sensors(0.030, 0.015), expected)


def _facing(position: np.ndarray, station: BaseStation) -> np.ndarray:
    """Attitudes (n, 3, 3) whose deck normal (third column) points at the station."""
    z = station.position - position
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = np.cross(np.where(np.abs(z[:, [2]]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]]), z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=2)


def _seen(position: np.ndarray, station: BaseStation, R: np.ndarray | None = None,
          present: np.ndarray | None = None, occluder_radius_m: float = 0.0) -> list[bool]:
    """:func:`cosim.estimation.kernels.visible` of flying drones at ``position`` (n, 3)."""
    cfg = LighthouseConfig().sweep
    n = len(position)
    R = _facing(position, station) if R is None else R
    present = np.ones(n, bool) if present is None else present
    return visible(position, R, np.ones(n, bool), present, station.position, station.rotation,
                   0.5 * cfg.horizontal_fov_rad, 0.5 * cfg.vertical_fov_rad, occluder_radius_m).tolist()


def test_field_of_view_is_150_by_110_degrees() -> None:
    """Azimuth within +-75 deg and elevation within +-55 deg of the station's front."""
    def direction(az: float, el: float) -> np.ndarray:
        a, e = math.radians(az), math.radians(el)
        return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    station = STATIONS[0]
    local = np.array([direction(74, 0), direction(-76, 0), direction(0, 54), direction(0, -56), direction(-180, 0)])
    position = station.position + 2.0 * local @ station.rotation.T  # rotor frame -> world, 2 m out
    assert _seen(position, station) == [True, False, True, False, False]


def test_the_default_room_is_seen_by_both_stations() -> None:
    """Every point of |x|, |y| <= 1.5 m, z in [0.2, 2] m is inside both fields of view."""
    g = np.linspace(-1.5, 1.5, 7)
    points = np.array([(x, y, z) for x in g for y in g for z in (0.2, 1.0, 2.0)])
    for station in STATIONS:
        assert all(_seen(points, station))


def test_deck_must_face_the_station() -> None:
    """A level drone sees a station above it; a flipped one does not."""
    position = np.zeros((2, 3))
    R = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0])])
    assert _seen(position, STATIONS[0], R) == [True, False]


def test_occlusion_by_a_drone_on_the_line_of_sight() -> None:
    """A drone on the ray blocks the one behind it; beside the ray, absent, or itself it does not."""
    station = STATIONS[1]  # at (2, 2, 2.5)
    target = np.array([0.0, 0.0, 1.0])
    ray = station.position - target
    on_ray = target + 0.3 * ray
    side = np.cross(ray, [0, 0, 1.0]) / np.linalg.norm(np.cross(ray, [0, 0, 1.0]))
    beside, behind = on_ray + 0.2 * side, target - 0.3 * ray
    position = np.array([target, on_ray, beside, behind])
    present = np.array([True, True, True, True])
    assert _seen(position, station, present=present, occluder_radius_m=0.07) == [False, True, True, False]
    present[1] = False
    assert _seen(position, station, present=present, occluder_radius_m=0.07) == [True, True, True, False]
    assert _seen(position, station, present=present) == [True, True, True, True]  # radius 0: no occlusion
    near_ray = on_ray + 0.05 * side
    assert not _seen(np.array([target, near_ray]), station, occluder_radius_m=0.07)[0]


def test_gate_table_equals_the_firmware_filter_in_every_state() -> None:
    """The tick's gate tables == gate_reference (the C logic) for every window, state and pattern."""
    n_windows = GATE_WINDOW_MAX - GATE_WINDOW_MIN + 1
    now = 10.0
    for closed in (False, True):
        opening = now + (0.001 if closed else -0.001)
        for window in range(GATE_WINDOW_MIN, GATE_WINDOW_MAX + 1):
            row = closed * n_windows + window - GATE_WINDOW_MIN
            for pattern in range(256):
                good = [bool((pattern >> k) & 1) for k in range(8)]
                ref_accept, ref_window, _ = gate_reference(window, opening, now, good)
                assert _GATE_ACCEPT[row, pattern].tolist() == ref_accept
                assert _GATE_WINDOW[row, pattern] == ref_window


def test_gate_behaves_like_the_firmware() -> None:
    """Open after a reset; closed once good samples flow; re-opens after a run of bad ones."""
    good, bad = [True] * 8, [False] * 8
    accept, window, opening = gate_reference(GATE_WINDOW_MIN, 0.0, 0.0, bad)
    assert all(accept)  # just reset: the filter is open, everything passes
    t = 0.0
    for _ in range(10):
        t += 0.02
        _, window, opening = gate_reference(window, opening, t, good)
    assert window == GATE_WINDOW_MAX and opening == pytest.approx(t + GATE_WINDOW_MAX * GATE_UNIT_S)
    accept, window, opening = gate_reference(window, opening, t + 0.02, [False] * 5 + [True] + [False] * 2)
    # closed: outliers are rejected while the window (40 ms, -8 ms per bad angle) lasts, then it opens
    assert accept == [False] * 5 + [True, False, True]
    accept, window, opening = gate_reference(window, opening, t + 0.04, bad)
    assert all(accept)  # after a burst of bad angles the filter opens, so a lost estimate can recover


def test_config_refuses_inconsistent_stations() -> None:
    """A station cannot look straight down, and two stations cannot share a channel."""
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=r"look_at_m \[2.0, 2.0, 0.0\] must lie at least 1 mm to the side"):
        BaseStationConfig(position_m=[2.0, 2.0, 2.5], look_at_m=[2.0, 2.0, 0.0])
    with pytest.raises(ValidationError, match=r"channels must be unique, got \[3, 3\]"):
        LighthouseConfig(base_stations=[BaseStationConfig(position_m=[1, 1, 2], channel=3),
                                        BaseStationConfig(position_m=[1, 0, 2], channel=3)])
    with pytest.raises(ValidationError, match="deck_size_m must be non-negative"):
        LighthouseConfig.model_validate({"sweep": {"deck_size_m": [0.03, -0.01]}})
