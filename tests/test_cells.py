"""Near neighbours by cells, and the two loops that use them, against brute force over every pair.

The references here look at all pairs with NumPy (O(n^2)); the kernels look only at the drones in
the cells around each one (:mod:`cosim.dynamics.cells`), so they must find the same pairs.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim.config.estimation import LighthouseConfig
from cosim.core.state import FloatArray
from cosim.dynamics.cells import ascending, neighbours, sort_into_cells
from cosim.dynamics.quadrotor_kernel import pairs
from cosim.dynamics.rigid_body import LAYOUT
from cosim.estimation.kernels import visible
from cosim.estimation.lighthouse import BaseStation

ROTOR, TAN_CONE, GAIN, DT, DV = 0.069, 0.2, 0.5, 0.01, 1.0 / 0.027


def _clustered(rng: np.random.Generator, n: int, spread_m: float) -> FloatArray:
    """``n`` points in a few tight clusters (pairs well inside and well outside any reach), (n, 3) m."""
    centres = rng.uniform(-spread_m, spread_m, (max(n // 8, 1), 3))
    return centres[rng.integers(0, len(centres), n)] + rng.normal(0.0, 0.15, (n, 3))


@pytest.mark.parametrize("seed", range(4))
def test_neighbours_hold_every_point_closer_than_the_side(seed: int) -> None:
    """Each used point's list has every other used point within the side along both axes, and no unused one."""
    rng = np.random.default_rng(seed)
    xy = _clustered(rng, 300, 5.0)[:, :2]
    use = rng.random(300) < 0.8
    side_min = 0.4
    grid = sort_into_cells(xy[:, 0].copy(), xy[:, 1].copy(), use, side_min)
    side = grid[2]
    assert side >= side_min
    out = np.empty(300, dtype=np.int64)
    for i in np.flatnonzero(use):
        listed = set(out[:neighbours(int(i), grid, out)].tolist())
        close = np.all(np.abs(xy - xy[i]) < side, axis=1) & use
        close[i] = False
        assert set(np.flatnonzero(close).tolist()) <= listed
        assert i not in listed and use[list(listed)].all()


def test_cells_stay_few_for_spread_out_points() -> None:
    """Points far apart for the side grow the side: at most about 8 cells per used point."""
    xy = np.array([[0.0, 0.0], [1e4, 0.0], [0.0, 1e4], [1e4, 1e4]])
    _, _, side, nx, ny, _, _, _ = sort_into_cells(xy[:, 0].copy(), xy[:, 1].copy(), np.ones(4, bool), 1e-3)
    assert nx * ny <= 8 * 4 + 1 and side > 1e3


def test_ascending_sorts_the_prefix() -> None:
    a = np.array([5, 3, 9, 1, 7, 0], dtype=np.int64)
    ascending(a, 5)
    assert a.tolist() == [1, 3, 5, 7, 9, 0]


def _pairs_reference(position: FloatArray, live: np.ndarray, thrust: FloatArray,
                     collide2: float) -> tuple[list[tuple[int, int]], FloatArray]:
    """Every pair by NumPy: the colliding pairs (i < j, row-major) and each drone's downwash dv_z."""
    d = position[None, :, :] - position[:, None, :]
    dxy2 = d[..., 0] ** 2 + d[..., 1] ** 2
    both = live[:, None] & live[None, :] & ~np.eye(len(position), dtype=bool)
    hits = [(int(i), int(j)) for i, j in np.argwhere(np.triu(both & (dxy2 + d[..., 2] ** 2 < collide2), 1))]
    radius = ROTOR + d[..., 2] * TAN_CONE
    jets = both & (d[..., 2] > 0.0) & (dxy2 < radius ** 2)
    push = np.where(jets, (ROTOR / radius) ** 2 * thrust[None, :], 0.0).sum(axis=1)
    return hits, -GAIN * push * DV


@pytest.mark.parametrize("seed", range(6))
def test_pairs_find_the_collisions_and_jets_of_brute_force(seed: int) -> None:
    """Collisions (same pairs, same order) and downwash (to rounding) as a check of every pair."""
    rng = np.random.default_rng(seed)
    n = 200
    position = _clustered(rng, n, 3.0)
    position[:, 2] = np.abs(position[:, 2])
    live = rng.random(n) < 0.9
    z = np.zeros((n, LAYOUT.width))
    z[:, LAYOUT.f] = rng.uniform(0.05, 0.1, (n, 4))
    collide2 = 0.14 ** 2
    dv, hits = np.zeros((n, 3)), np.zeros((n * (n - 1) // 2, 2), np.int64)
    count = pairs(position, np.zeros((n, 3)), z, live, dv, np.array([-np.inf]), hits, DT, collide2, ROTOR, TAN_CONE,
                  GAIN, DV)
    want_hits, want_dv = _pairs_reference(position, live, z[:, LAYOUT.f].sum(axis=1), collide2)
    assert count > 0 and [tuple(h) for h in hits[:count].tolist()] == want_hits
    assert np.count_nonzero(want_dv) > 0
    np.testing.assert_allclose(dv[:, 2], want_dv, rtol=1e-12, atol=0.0)


def _visible_reference(position: FloatArray, R: FloatArray, station: BaseStation, half_h: float, half_v: float,
                       r: float) -> list[bool]:
    """The visibility test with occlusion over every pair, in NumPy."""
    v = position - station.position
    d = np.linalg.norm(v, axis=1)
    local = v @ station.rotation
    facing = -np.einsum("ik,ik->i", v, R[:, :, 2]) > 0.0
    in_view = (np.abs(np.arctan2(local[:, 1], local[:, 0])) <= half_h) & (
        np.abs(np.arctan2(local[:, 2], np.hypot(local[:, 0], local[:, 1]))) <= half_v)
    along = (v @ v.T) / d[:, None]  # along[i, j]: j's distance along the ray to i
    blocks = (along > 0.0) & (along < d[:, None]) & (d[None, :] ** 2 - along ** 2 < r * r)
    np.fill_diagonal(blocks, False)
    return (facing & in_view & ~blocks.any(axis=1)).tolist()


@pytest.mark.parametrize("seed", range(4))
def test_occlusion_finds_the_blockers_of_brute_force(seed: int) -> None:
    """A crowd in front of a station, dense enough that many lines of sight are blocked: the same drones seen."""
    rng = np.random.default_rng(seed)
    cfg = LighthouseConfig()
    station = BaseStation.from_config(cfg.base_stations[seed % 2])
    n = 400
    position = _clustered(rng, n, 1.5) * np.array([1.0, 1.0, 0.3]) + np.array([0.0, 0.0, 1.0])
    R = np.tile(np.eye(3), (n, 1, 1))
    half_h, half_v, r = 0.5 * cfg.sweep.horizontal_fov_rad, 0.5 * cfg.sweep.vertical_fov_rad, 0.07
    seen = visible(position, R, np.ones(n, bool), np.ones(n, bool), station.position, station.rotation, half_h,
                   half_v, r).tolist()
    want = _visible_reference(position, R, station, half_h, half_v, r)
    assert seen == want
    unblocked = _visible_reference(position, R, station, half_h, half_v, 0.0)
    assert 0 < sum(want) < sum(unblocked) - 20  # many blocked
