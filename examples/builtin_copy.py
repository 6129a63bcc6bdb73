"""The built-in rules written as user rules, the way a user would write them.

``firmware.phase_response = "builtin_copy:sine"``, ``swarming.law =
"builtin_copy:swarmalator"``, ``firmware.desync_rule = "builtin_copy:midpoint"``,
``firmware.tx_schedule = "builtin_copy:periodic"``: the result file is that of
``sine``, ``swarmalator``, ``midpoint`` and ``periodic_random`` bit for bit
(``tests/test_user_rules.py``; the schedule with ``firmware.tx_period_spread = 0``,
as a user's schedule gets no spread), at the built-ins' speed (``benchmarks/cases.py``
``world`` with these ``--set`` options, against the same case without them).
Whole-array NumPy is fine in a rule: cosim compiles it.
"""

import numpy as np


def sine(theta_i, theta_j, k):
    """``theta_i + k sin(theta_j - theta_i)``, shapes (m,), rad."""
    return theta_i + k * np.sin(theta_j - theta_i)


def swarmalator(dx_m, dtheta, side, c):
    """``u (A + J cos dtheta) - B u / |dx|`` in model units; coincident drones part along x by ``side``."""
    a, b, j, length_scale_m, min_distance_m = c[0], c[1], c[2], c[3], c[4]
    dist = np.sqrt(dx_m[:, 0] * dx_m[:, 0] + dx_m[:, 1] * dx_m[:, 1])
    magnitude = a + j * np.cos(dtheta) - b * length_scale_m / np.maximum(dist, min_distance_m)
    coincident = dist < 1e-9
    ux = np.where(coincident, side, dx_m[:, 0])
    uy = np.where(coincident, 0.0, dx_m[:, 1])
    scale = magnitude / np.where(coincident, 1.0, dist)
    out = np.empty((dtheta.size, 2))
    out[:, 0] = ux * scale
    out[:, 1] = uy * scale
    return out


def midpoint(t_fire, t_prev, t_next, period_s, alpha):
    """DESYNC: advance by ``alpha`` of the way to the neighbours' midpoint, in periods."""
    return alpha * (t_fire - 0.5 * (t_prev + t_next)) / period_s


def periodic(psi, theta, omega, tx_period_s):
    """``periodic_random``: send when the hidden phase reaches 2 pi (written as the built-in rounds it)."""
    return (2.0 * np.pi - psi) / (2.0 * np.pi / tx_period_s)
