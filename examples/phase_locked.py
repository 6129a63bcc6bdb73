"""A transmit schedule locked to the primary phase: ``firmware.tx_schedule = "phase_locked:half_cycle"``.

``primary_phase`` sends when theta wraps, so synchronised drones all send at
the flash (and collide); ``dual_phase`` sends on a hidden phase of its own.
This schedule sends once per primary cycle, when theta passes pi: half a cycle
after the flash. A pulse that moves theta past pi sends at once, so every pulse
carries a phase in [pi, pi + coupling_k]. The signature is that of every
schedule (:mod:`cosim.firmware.rules`): the phases at the drone's last firing
in, the delay from then to its next transmission out, s.
"""

import numpy as np

TWO_PI = 2.0 * np.pi


def half_cycle(psi, theta, omega, tx_period_s):
    """Delay until theta reaches pi, s; after a firing (psi = 0) not before half a cycle (one pulse per crossing)."""
    gap = np.mod(np.pi - theta, TWO_PI)
    gap = np.where((psi == 0.0) & (gap < np.pi), gap + TWO_PI, gap)
    return gap / omega
