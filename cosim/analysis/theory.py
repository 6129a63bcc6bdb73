"""Closed-form channel expectations to hold simulations against.

Periodic beacons with random offsets (``tx_schedule = "periodic_random"``)
------------------------------------------------------------------------
Drone k sends one frame every ``T_k`` seconds with its own random offset; the
periods differ slightly, so over a run every relative offset is visited
uniformly (the frames of different drones are independent in time). A frame
is ``tau`` seconds on air after a ramp-up of ``rho`` seconds during which its
sender is already deaf.

At receiver r, a frame f from s is

* *receiver busy* if r's own deaf interval ``[t0, t0 + rho + tau]`` overlaps
  f's airtime: r must start within a window of ``rho + 2 tau``, so
  ``P_busy(r) = (rho + 2 tau) / T_r``;
* otherwise *collided* if any third drone k's airtime overlaps f's: k must
  start on air within ``2 tau`` of f, independently for each k, so
  ``P_coll(s, r) = (1 - P_busy(r)) (1 - prod_{k != s, r} (1 - 2 tau / T_k))``.

This is pure ALOHA's vulnerable window of two frame times, with the finite
number of interferers and the half-duplex receiver made explicit. The
expected fraction of receptions that collide weights each sender by its frame
rate ``1 / T_s``; a reception that is neither collided nor busy is delivered.

Perfect TDMA
------------
A collision-free schedule gives each sender a slot of ``rho + tau`` (the next
sender's ramp starts when the frame ends, so that it hears it): at most
``floor(T / (rho + tau))`` senders fit in the period ``T``, and with more
drones only that many frames per period can be delivered.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def periodic_random_collision_matrix(periods_s: FloatArray, airtime_s: float, ramp_s: float) -> FloatArray:
    """``P_coll[s, r]``: probability that a frame from s collides at r (diagonal 0).

    Parameters
    ----------
    periods_s : ndarray, shape (n,), transmit period of each drone, s.
    airtime_s : on-air time of one frame, s.
    ramp_s : TX ramp-up before the airtime, s.

    Returns
    -------
    ndarray, shape (n, n).
    """
    periods_s = _check_periods(periods_s, airtime_s, ramp_s)
    clear, busy = 1.0 - 2.0 * airtime_s / periods_s, (ramp_s + 2.0 * airtime_s) / periods_s
    # prod over k != s, r as the product of all divided by the two left out: every factor is > 0
    others = np.prod(clear) / np.outer(clear, clear)
    p = (1.0 - busy)[None, :] * (1.0 - others)
    np.fill_diagonal(p, 0.0)
    return p


def periodic_random_collision_fraction(periods_s: FloatArray, airtime_s: float, ramp_s: float) -> float:
    """Expected fraction of receptions that collide, senders weighted by their frame rates."""
    return _rate_weighted(periods_s, periodic_random_collision_matrix(periods_s, airtime_s, ramp_s))


def periodic_random_delivery_fraction(periods_s: FloatArray, airtime_s: float, ramp_s: float) -> float:
    """Expected fraction of receptions delivered (neither collided nor receiver busy), rate-weighted.

    In one collision domain without random loss a reception is delivered,
    collided or receiver busy, so this is ``1 - collided - busy``.
    """
    periods_s = _check_periods(periods_s, airtime_s, ramp_s)
    busy = np.broadcast_to(((ramp_s + 2.0 * airtime_s) / periods_s)[None, :], (periods_s.size,) * 2)
    coll = periodic_random_collision_matrix(periods_s, airtime_s, ramp_s)
    return 1.0 - _rate_weighted(periods_s, coll + busy)


def tdma_slots(period_s: float, airtime_s: float, ramp_s: float) -> int:
    """How many senders a perfect TDMA schedule fits into one period: ``floor(T / (rho + tau))``.

    A slot holds the sender's ramp and airtime; the next sender may start its
    ramp only when the frame has ended, or it would be deaf to it (half duplex).
    """
    if not (period_s > 0 and airtime_s > 0 and ramp_s >= 0):
        raise ValueError(f"need period_s > 0, airtime_s > 0, ramp_s >= 0, got {period_s}, {airtime_s}, {ramp_s}")
    return int(np.floor(period_s / (ramp_s + airtime_s) * (1 + 1e-12)))


def tdma_delivery_limit(n: FloatArray, period_s: float, airtime_s: float, ramp_s: float) -> FloatArray:
    """The best delivery ratio of ``n`` drones each offering one frame per period: ``min(1, slots / n)``.

    With more drones than slots a perfect schedule still delivers only
    ``slots`` frames per period, to everyone; the rest cannot be sent collision-free.
    """
    n = np.asarray(n, dtype=float)
    if np.any(n < 1):
        raise ValueError(f"n must be >= 1, got {n}")
    return np.minimum(1.0, tdma_slots(period_s, airtime_s, ramp_s) / n)


def _check_periods(periods_s: FloatArray, airtime_s: float, ramp_s: float) -> FloatArray:
    periods_s = np.asarray(periods_s, dtype=float)
    if periods_s.ndim != 1 or periods_s.size < 2:
        raise ValueError(f"periods_s must be 1-D with at least 2 drones, got shape {periods_s.shape}")
    if np.any(2 * airtime_s + ramp_s >= periods_s):
        raise ValueError(f"frames must be much shorter than the periods, got airtime {airtime_s} s, "
                         f"ramp {ramp_s} s, periods {periods_s}")
    return periods_s


def _rate_weighted(periods_s: FloatArray, p: FloatArray) -> float:
    """Mean of ``p[s, r]`` over ordered pairs s != r, each sender weighted by its frame rate."""
    rate = 1.0 / np.asarray(periods_s, dtype=float)
    weights = np.repeat(rate[:, None], rate.size, axis=1)
    np.fill_diagonal(weights, 0.0)
    return float((weights * p).sum() / weights.sum())


def periodic_random_expected(n: int, period_s: float, spread: float, airtime_s: float, ramp_s: float,
                             draws: int = 32, seed: int = 0) -> tuple[float, float]:
    """Collided and delivered fractions of ``n`` periodic_random drones, averaged over their periods.

    Each drone's period is ``period_s (1 + U(-spread, spread))``, as the
    scenario draws them (``firmware.tx_period_spread``); ``draws`` sets of
    periods from ``numpy.random.default_rng(seed)`` are averaged.

    Returns
    -------
    (collided, delivered) : expected fractions of receptions.
    """
    if n < 2 or draws < 1 or not 0 <= spread < 1:
        raise ValueError(f"need n >= 2, draws >= 1 and 0 <= spread < 1, got {n=}, {draws=}, {spread=}")
    rng = np.random.default_rng(seed)
    out = np.zeros(2)
    for _ in range(draws):
        periods = period_s * (1.0 + rng.uniform(-spread, spread, n))
        out += (periodic_random_collision_fraction(periods, airtime_s, ramp_s),
                periodic_random_delivery_fraction(periods, airtime_s, ramp_s))
    collided, delivered = out / draws
    return float(collided), float(delivered)
