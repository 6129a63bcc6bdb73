"""The built-in pulse rules: phase response, swarming law and DESYNC step, each written once.

Each is a pure jittable function over the receivers of one pulse, arrays in
and arrays out, with the signature of its rule kind
(:mod:`cosim.firmware.rules`, where a user's rule plugs in the same way); the
firmware's kernels call it on the per-event path and in the swarm loop alike.
Phases are in radians, positions in metres; the swarming law works in model
units, ``length_scale_m`` metres each.
"""

from __future__ import annotations

import math

import numpy as np

from cosim.core.jit import jit
from cosim.core.state import FloatArray

TWO_PI = 2.0 * np.pi


def wrap_phase(theta: FloatArray, out: FloatArray | None = None) -> FloatArray:
    """Phase wrapped to [0, 2 pi) (into ``out`` if given)."""
    return np.mod(theta, TWO_PI, out=out)


@jit
def phase_at(phase0: FloatArray, rate: FloatArray, t_ref: FloatArray, t: float, out: FloatArray) -> FloatArray:
    """``phase0 + rate (t - t_ref)`` wrapped to [0, 2 pi), written into ``out`` (all shape (n,), rad, rad/s, s).

    One compiled loop (a sample calls it twice; four NumPy calls each cost more than the arithmetic):
    ``%`` by a positive float is ``np.mod``'s, bit for bit (fmod, plus 2 pi if negative, +0 for 0).
    """
    for i in range(out.shape[0]):
        out[i] = (phase0[i] + rate[i] * (t - t_ref[i])) % TWO_PI
    return out


@jit
def sine_response(theta_i: FloatArray, theta_j: FloatArray, coupling_k: FloatArray) -> FloatArray:
    """``firmware.phase_response = "sine"``: ``theta_i + K sin(theta_j - theta_i)`` (not wrapped).

    Parameters
    ----------
    theta_i : ndarray, shape (m,), the receivers' phases, rad.
    theta_j : ndarray, shape (m,), the sender's phase as each receiver reads it now, rad.
    coupling_k : ndarray, shape (m,), the coupling K each receiver applies (0 while it does not couple), rad.
    """
    out = np.empty(theta_i.size)
    for r in range(theta_i.size):  # element loops: see docs/architecture.md, "Writing a kernel"
        out[r] = theta_i[r] + coupling_k[r] * np.sin(theta_j[r] - theta_i[r])
    return out


@jit
def swarmalator_law(dx_m: FloatArray, dtheta: FloatArray, side: FloatArray, c: FloatArray) -> FloatArray:
    """``swarming.law = "swarmalator"``: the displacement ``u (A + J cos dtheta) - B u / |dx|``, model units.

    Parameters
    ----------
    dx_m : ndarray, shape (m, 2), sender minus receiver position, m.
    dtheta : ndarray, shape (m,), sender minus receiver phase, rad.
    side : ndarray, shape (m,), +1 or -1: the direction (along x) in which coincident drones separate,
        opposite for the two drones of a pair.
    c : ndarray, shape (5,), ``swarming.a, b, j, length_scale_m, min_distance_m`` (distances below
        ``min_distance_m`` are clamped: the repulsion diverges at 0).

    Returns
    -------
    ndarray, shape (m, 2).
    """
    out = np.empty((dtheta.size, 2))
    for r in range(dtheta.size):
        dx, dy = dx_m[r, 0], dx_m[r, 1]
        dist = math.sqrt(dx * dx + dy * dy)
        magnitude = c[0] + c[2] * math.cos(dtheta[r]) - c[1] * c[3] / max(dist, c[4])
        if dist < 1e-9:  # coincident
            dx, dy, dist = side[r], 0.0, 1.0
        scale = magnitude / dist
        out[r, 0], out[r, 1] = dx * scale, dy * scale
    return out


@jit
def midpoint_shift(t_fire: FloatArray, t_prev: FloatArray, t_next: FloatArray, period_s: FloatArray,
                   alpha: float) -> FloatArray:
    """``firmware.desync_rule = "midpoint"`` (DESYNC): the hidden phase's advance, cycles (negative = delay).

    A drone that fired at ``t_fire`` between neighbours heard at ``t_prev`` and
    ``t_next`` moves a fraction ``alpha`` of the way to their midpoint.

    Parameters
    ----------
    t_fire, t_prev, t_next, period_s : ndarray, shape (m,), s.
    alpha : jump size in (0, 1].
    """
    out = np.empty(t_fire.size)
    for r in range(t_fire.size):
        out[r] = alpha * (t_fire[r] - 0.5 * (t_prev[r] + t_next[r])) / period_s[r]
    return out


def mirollo_strogatz_response(x: FloatArray, coupling_k: float) -> FloatArray:
    """Mirollo-Strogatz jump ``(sqrt(x) + K)^2`` for phases ``x`` in [0, 1], capped at 1 (fire)."""
    return np.minimum((np.sqrt(x) + coupling_k) ** 2, 1.0)

