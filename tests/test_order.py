"""O'Keeffe's order parameters, radii and state classification on synthetic data with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from cosim.analysis.order import (
    R_RMS_OVER_R,
    StateSignature,
    classify_state,
    late_signature,
    mean_speed,
    okeeffe_scales,
    phase_rate,
    phase_spread,
    phase_wave_order,
    radius_stats,
    rotation_fraction,
    s_order,
    spatial_angle,
    state_signature,
    static_disc_radius,
)

TWO_PI = 2.0 * np.pi


def _ring(n: int, radius: float = 1.0, centre: tuple[float, float] = (0.0, 0.0), turn: float = 0.0) -> np.ndarray:
    """Positions (n, 3) evenly on a circle, rotated by ``turn`` rad."""
    phi = TWO_PI * np.arange(n) / n + turn
    return np.column_stack((centre[0] + radius * np.cos(phi), centre[1] + radius * np.sin(phi), np.zeros(n)))


def test_phase_wave_order_of_the_three_archetypes() -> None:
    """theta = phi gives S- = 1, theta = -phi gives S+ = 1, equal phases give S = 0 (even with an offset centre)."""
    n = 12
    pos = _ring(n, 2.0, centre=(5.0, -3.0))[None]
    phi = spatial_angle(pos)
    np.testing.assert_allclose(np.cos(phi[0]), np.cos(TWO_PI * np.arange(n) / n), atol=1e-12)
    w_plus, w_minus = phase_wave_order(pos, np.mod(phi + 0.3, TWO_PI))
    assert abs(w_plus[0]) == pytest.approx(0.0, abs=1e-12) and abs(w_minus[0]) == pytest.approx(1.0)
    assert np.angle(w_minus[0]) == pytest.approx(-0.3)
    w_plus, w_minus = phase_wave_order(pos, -phi)
    assert abs(w_plus[0]) == pytest.approx(1.0) and abs(w_minus[0]) == pytest.approx(0.0, abs=1e-12)
    assert s_order(pos, -phi)[0] == pytest.approx(1.0)
    assert s_order(pos, np.full((1, n), 1.7))[0] == pytest.approx(0.0, abs=1e-12)


def test_absent_agents_are_ignored_by_centroid_and_order() -> None:
    """Agents masked out (wherever they are) change neither the centroid nor S."""
    n = 8
    pos = np.concatenate((_ring(n), [[40.0, 40.0, 0.0], [-7.0, 3.0, 0.0]]))[None]
    phase = np.concatenate((TWO_PI * np.arange(n) / n, [1.0, 2.0]))[None]
    present = np.array([[True] * n + [False, False]])
    assert s_order(pos, phase, present)[0] == pytest.approx(1.0)
    assert radius_stats(pos, present)["r_max"][0] == pytest.approx(1.0)
    assert np.isnan(s_order(pos, phase, np.zeros_like(present))[0])


def test_rotation_fraction_counts_agents_that_went_round() -> None:
    """A ring turning 1.25 cycles has gamma = 1; 0.25 cycles, gamma = 0; half the agents turning, 0.5."""
    turns = np.linspace(0.0, 1.25 * TWO_PI, 200)
    pos = np.stack([_ring(10, turn=a) for a in turns])
    assert rotation_fraction(pos) == 1.0
    assert rotation_fraction(pos[:40]) == 0.0
    half = pos.copy()
    half[:, 1::2, :] = pos[0, 1::2, :]  # odd agents stay put (two pentagons: the centroid stays at 0)
    assert rotation_fraction(half) == 0.5
    present = np.ones(pos.shape[:2], dtype=bool)
    present[5, :5] = False  # agents absent at some sample do not count
    assert rotation_fraction(pos, present) == 1.0
    assert np.isnan(rotation_fraction(pos, np.zeros_like(present)))


def test_phase_rate_and_mean_speed() -> None:
    """theta = (2 pi f + w) t gives rate w in the rotating frame; speeds add in quadrature, in the given units."""
    t = np.linspace(0.0, 10.0, 101)
    f, w = 0.7, np.array([0.5, -0.25])
    phase = np.mod(np.outer(t, TWO_PI * f + w), TWO_PI)
    np.testing.assert_allclose(phase_rate(t, phase, f), np.broadcast_to(w, phase.shape), atol=1e-9)
    velocity = np.broadcast_to([3.0, 4.0, 0.0], (t.size, 2, 3))
    rate = np.zeros((t.size, 2))
    np.testing.assert_allclose(mean_speed(velocity, rate), 5.0)
    np.testing.assert_allclose(mean_speed(velocity, rate + 12.0), 13.0)
    np.testing.assert_allclose(mean_speed(velocity, rate, length_scale_m=10.0, time_scale_s=2.0), 1.0)
    with pytest.raises(ValueError, match="at least 2 samples"):
        phase_rate(t[:1], phase[:1])


def test_radius_stats_and_analytic_discs() -> None:
    """Ring of radius 2 about any centre: r_rms = r_max = 2; the analytic disc radii of oscillators.md 1.4."""
    stats = radius_stats(_ring(7, 2.0, centre=(1.0, 1.0))[None])
    assert stats["r_rms"][0] == pytest.approx(2.0) and stats["r_max"][0] == pytest.approx(2.0)
    assert static_disc_radius(1.0, 1.0) == pytest.approx(1.1578, abs=1e-4)
    assert static_disc_radius(1.0, 1.0, 0.1) == pytest.approx(1.0525, abs=1e-4)
    assert static_disc_radius(1.0, 3.0, 0.8) == pytest.approx(1.930, abs=1e-3)
    assert R_RMS_OVER_R * static_disc_radius(1.0, 1.0) == pytest.approx(0.7821, abs=1e-4)
    assert okeeffe_scales(1.0, 3.0) == (3.0, 3.0) and okeeffe_scales(2.0, 1.0) == (0.5, 0.25)
    with pytest.raises(ValueError, match="a=0.0"):
        okeeffe_scales(0.0, 1.0)
    with pytest.raises(ValueError, match="j=-1.0"):
        static_disc_radius(1.0, 1.0, -1.0)


def test_phase_spread() -> None:
    """Shortest arc holding all phases, across the 0 / 2 pi seam; absent agents ignored."""
    phase = np.array([[0.1, 0.2, TWO_PI - 0.1], [1.0, 1.0, 1.0], [0.0, np.pi, 0.5]])
    present = np.array([[True, True, True], [True, True, True], [True, False, True]])
    np.testing.assert_allclose(phase_spread(phase, present), [0.3, 0.0, 0.5], atol=1e-12)
    assert phase_spread(phase)[2] == pytest.approx(np.pi)
    assert np.isnan(phase_spread(phase, np.zeros_like(present))[0])


@pytest.mark.parametrize(
    ("sig", "state"),
    [
        (StateSignature(z=1.0, s=0.01, gamma=0.0, speed=1e-4), "static_sync"),
        (StateSignature(z=0.01, s=0.02, gamma=0.0, speed=5e-3), "static_async"),
        (StateSignature(z=0.05, s=0.99, gamma=0.0, speed=4e-4), "static_phase_wave"),
        (StateSignature(z=0.01, s=0.99, gamma=0.0, speed=8e-3), "splintered_phase_wave"),
        (StateSignature(z=0.01, s=0.8, gamma=0.6, speed=0.2), "active_phase_wave"),
        (StateSignature(z=0.5, s=0.5, gamma=0.0, speed=0.0), "unclassified"),
    ],
)
def test_classify_state_from_signatures(sig: StateSignature, state: str) -> None:
    """The published signatures name the five states; anything else is unclassified."""
    assert classify_state(sig) == state


def test_state_signature_of_a_rigidly_turning_phase_wave() -> None:
    """A ring with theta = phi turning one cycle in 10 s: S = 1, Z = 0, gamma = 1, <v> from the turn rate."""
    t = np.linspace(0.0, 12.0, 241)
    n, radius, rate = 16, 2.0, TWO_PI / 10.0
    pos = np.stack([_ring(n, radius, turn=rate * tk) for tk in t])
    phase = np.mod(spatial_angle(pos), TWO_PI)
    velocity = np.stack([_ring(n, radius * rate, turn=rate * tk + np.pi / 2) for tk in t])
    sig = state_signature(t, pos, velocity, phase, a=1.0, b=1.0)
    assert sig.s == pytest.approx(1.0) and sig.z == pytest.approx(0.0, abs=1e-12) and sig.gamma == 1.0
    assert sig.speed == pytest.approx(np.hypot(radius * rate, rate), rel=1e-6)


def test_late_signature_reads_the_last_part_of_a_result() -> None:
    """Equal phases for 0-5 s, then theta = phi for 5-10 s: the last half is a pure phase wave."""
    t = np.linspace(0.0, 10.0, 101)
    n = 12
    pos = np.stack([_ring(n, 1.5)] * t.size)
    phase = np.where((t >= 5.0)[:, None], np.mod(spatial_angle(pos), TWO_PI), 1.0)
    ds = xr.Dataset({"position": (("time", "agent", "axis"), pos),
                     "velocity": (("time", "agent", "axis"), np.zeros_like(pos)),
                     "phase": (("time", "agent"), phase)}, coords={"time": t})
    attrs = {"swarmalator_a": 1.0, "swarmalator_b": 1.0, "natural_frequency_hz": [0.0] * n}
    late = late_signature(ds, attrs, fraction=0.5)
    assert late.s == pytest.approx(1.0) and late.z == pytest.approx(0.0, abs=1e-12) and late.gamma == 0.0
    whole = late_signature(ds, attrs, fraction=1.0)
    assert whole.z == pytest.approx(50 / 101) and whole.s == pytest.approx(51 / 101)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="fraction"):
            late_signature(ds, attrs, fraction=bad)
    with pytest.raises(ValueError, match="need 2"):
        late_signature(ds, attrs, fraction=0.001)
