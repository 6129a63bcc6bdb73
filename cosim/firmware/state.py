"""The firmware's typed state: what every kernel of :mod:`cosim.firmware.kernels` reads and writes.

NamedTuples of arrays (numba takes them as one argument each, field by field
typed): :class:`Drones`, the per-drone state, written in place; :class:`Params`,
the run's constants, built once from the config. The slotted rule's state is
:class:`cosim.firmware.slotted.Slots`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from cosim.config.models import CouplingStart, SetpointMode, SimConfig, Smoothing, TxSchedule
from cosim.core.state import BoolArray, FloatArray

IntArray = NDArray[np.int64]

# schedule codes: the midpoint family (the built-in midpoint rule or a user's) and the slotted rule of dual_phase;
# USER: a user's firmware.tx_schedule
PRIMARY, PERIODIC, HIDDEN_DESYNC, SLOTTED, USER = 0, 1, 2, 3, 4
SMOOTHING_CODES = {Smoothing.NONE: 0, Smoothing.EXPONENTIAL: 1, Smoothing.MOVING_AVERAGE: 2}
SETPOINT_CODES = {SetpointMode.VELOCITY: 0, SetpointMode.POSITION: 1, SetpointMode.POSITION_STEP: 2}


class Drones(NamedTuple):
    """Per-drone firmware state, shapes ``(n,)`` unless noted; times in s, phases in rad.

    Phases are stored as their value at a reference time (``theta0`` at
    ``theta_t``, ``psi0`` at ``psi_t``) and advance at ``omega`` and
    ``2 pi / tx_period`` in between. A transmit timer is live while it carries
    its drone's ``token``.
    """

    theta0: FloatArray
    theta_t: FloatArray
    omega: FloatArray
    psi0: FloatArray
    psi_t: FloatArray
    tx_period: FloatArray
    swarm_from: FloatArray
    last_heard: FloatArray
    prev_heard: FloatArray
    last_fire: FloatArray
    prev_fire: FloatArray
    slot_s: FloatArray
    awaiting_next: BoolArray
    token: IntArray
    last_sender: IntArray
    velocity_xy: FloatArray  # (n, 2) m/s
    carrot_xy: FloatArray  # (n, 2) m
    smoothed: FloatArray  # (n, 2) model units
    smooth_gain: FloatArray
    smooth_count: IntArray
    smooth_ring: FloatArray  # (n, window, 2) for the moving average, else (n, 1, 2)


def new_drones(n: int, window: int) -> Drones:
    """Every drone switched off: phases at 0, nothing heard or fired, setpoints at rest."""
    floats = {name: np.zeros(n) for name in Drones._fields[:12]}
    d = Drones(**floats, awaiting_next=np.zeros(n, dtype=np.bool_), token=np.zeros(n, dtype=np.int64),
               last_sender=np.zeros(n, dtype=np.int64), velocity_xy=np.zeros((n, 2)), carrot_xy=np.zeros((n, 2)),
               smoothed=np.zeros((n, 2)), smooth_gain=np.ones(n), smooth_count=np.zeros(n, dtype=np.int64),
               smooth_ring=np.zeros((n, window, 2)))
    d.swarm_from[:] = np.inf
    for times in (d.last_heard, d.prev_heard, d.last_fire, d.prev_fire):
        times[:] = -np.inf
    return d


class Params(NamedTuple):
    """The run's firmware constants (SI; gains already times ``length_scale_m``)."""

    coupling_k: float
    smoothing_alpha: float
    position_step: float
    max_lead_m: float
    velocity_step: float
    max_speed_m_s: float
    desync_alpha: float
    dither_fraction: float
    schedule: int
    smoothing: int
    setpoint: int
    window: int
    couple_when_swarming: bool
    law: FloatArray  # the swarming law's coefficients (a, b, j, length_scale_m, min_distance_m)


def params(cfg: SimConfig, slotted: bool) -> Params:
    """The constants of ``cfg``; ``slotted``: dual_phase runs the slotted rule."""
    sw, fw = cfg.swarming, cfg.firmware
    schedule = USER if not isinstance(fw.tx_schedule, TxSchedule) else {
        TxSchedule.PRIMARY_PHASE: PRIMARY, TxSchedule.PERIODIC_RANDOM: PERIODIC,
        TxSchedule.DUAL_PHASE: SLOTTED if slotted else HIDDEN_DESYNC}[fw.tx_schedule]
    law = np.array([sw.a, sw.b, sw.j, sw.length_scale_m, sw.min_distance_m])
    return Params(cfg.oscillator.coupling_k, sw.smoothing_alpha, sw.position_gain * sw.length_scale_m, sw.max_lead_m,
                  sw.velocity_gain_per_s * sw.length_scale_m, sw.max_speed_m_s, fw.desync_alpha,
                  fw.desync_dither_fraction, schedule, SMOOTHING_CODES[sw.smoothing], SETPOINT_CODES[sw.setpoint],
                  sw.smoothing_window, cfg.oscillator.coupling_from == CouplingStart.SWARMING, law)
