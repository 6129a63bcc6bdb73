"""Lighthouse V2 geometry: base stations, deck sensors, sweep angles, visibility, outlier gate.

Pure functions on arrays. Frames: world (z up), body (x forward, y left, z
up) and rotor. For LH2 the rotor frame is the base-station frame (``R_r = I``
in the firmware's ``s_r = R_r R_bs^-1 (p_cf - p_bs + R_cf s_cf)``): x points
out of the station's front, z along its rotor axis.

The measurement model is the firmware's (``mm_sweep_angles.c``,
``docs/functional-areas/lighthouse/kalman_measurement_model.md``): a sensor at
``(x, y, z)`` in the rotor frame is hit by the light plane of tilt ``t`` at the
rotor angle ``alpha = atan2(y, x) + asin(z tan t / sqrt(x^2 + y^2))``, and
``d alpha / d(x, y, z) = ((-y - x z Q) / r^2, (x - y z Q) / r^2, Q)`` with
``Q = tan t / sqrt(r^2 - (z tan t)^2)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cosim.config.estimation import BaseStationConfig
from cosim.core.state import BoolArray, FloatArray
from cosim.estimation.imu import quat_exp, rotation

TILTS_RAD = np.array([-math.pi / 6.0, math.pi / 6.0])
"""Tilts ``t`` of the two LH2 light planes (``t30 = M_PI / 6``, first plane ``-t30``)."""
TAN_TILTS = np.tan(TILTS_RAD)
CYCLE_PERIOD_TICKS = (959000, 957000, 953000, 949000, 947000, 943000, 941000, 939000,
                      937000, 929000, 919000, 911000, 907000, 901000, 893000, 887000)
"""LH2 rotor periods per channel 1..16 in ticks of 48 MHz (``pulse_processor_v2.c``)."""
MIN_Q_DENOMINATOR = 1e-4
"""The firmware skips an update when ``r^2 - (z tan t)^2`` is below this (singularity), m^2."""


@dataclass(frozen=True)
class BaseStation:
    """A base station: where it is, how it is turned, how fast its rotor spins.

    Attributes
    ----------
    position : shape (3,), m, world frame.
    rotation : shape (3, 3), rotor frame to world (columns: forward, left, rotor axis).
    period_s : rotor revolution, s; one sweep sample per revolution.
    """

    position: FloatArray
    rotation: FloatArray
    period_s: float

    @classmethod
    def from_config(cls, cfg: BaseStationConfig) -> BaseStation:
        """Upright station at ``cfg.position_m`` pitched so that its front faces ``cfg.look_at_m``."""
        position = np.array(cfg.position_m, dtype=float)
        forward = np.array(cfg.look_at_m, dtype=float) - position
        forward /= np.linalg.norm(forward)
        up = np.array([0.0, 0.0, 1.0]) - forward[2] * forward
        up /= np.linalg.norm(up)
        rotation = np.column_stack([forward, np.cross(up, forward), up])
        return cls(position, rotation, CYCLE_PERIOD_TICKS[cfg.channel - 1] / 48e6)


def perturbed(station: BaseStation, position_error_m: FloatArray, rotation_error_rad: FloatArray) -> BaseStation:
    """``station`` moved by ``position_error_m`` (3,) and turned by the rotation vector ``rotation_error_rad`` (3,)."""
    turn = rotation(quat_exp(np.asarray(rotation_error_rad, dtype=float)[None]))[0]
    return BaseStation(station.position + position_error_m, turn @ station.rotation, station.period_s)


def deck_sensors(length_m: float, width_m: float) -> FloatArray:
    """The deck's four sensors in the body frame, shape (4, 3), m (``lighthouse_position_est.c`` order)."""
    h, w = length_m / 2.0, width_m / 2.0
    return np.array([[-h, w, 0.0], [-h, -w, 0.0], [h, w, 0.0], [h, -w, 0.0]])


def sensor_positions(position: FloatArray, R: FloatArray, sensors: FloatArray) -> FloatArray:
    """World positions ``p + R s`` of every sensor, shape (m, k, 3), m.

    Parameters
    ----------
    position : drone positions, shape (m, 3), m.
    R : drone attitudes, shape (m, 3, 3), body to world.
    sensors : sensor positions in the body frame, shape (k, 3), m.
    """
    return position[:, None, :] + (R @ sensors.T).swapaxes(1, 2)


def to_rotor_frame(points: FloatArray, station: BaseStation) -> FloatArray:
    """World points (..., 3) in the station's rotor frame, ``R_bs^T (p - p_bs)``, same shape."""
    return (points - station.position) @ station.rotation


def sweep_angles(local: FloatArray) -> FloatArray:
    """Predicted sweep angles for both light planes (tilts :data:`TILTS_RAD`).

    The ``asin`` argument is clipped to [-1, 1], as the firmware's calibrated
    LH2 model does, so a point the plane cannot reach gets the plane's edge.

    Parameters
    ----------
    local : sensor positions in the rotor frame, shape (..., 3), m (not on the rotor axis).

    Returns
    -------
    Shape (..., 2), rad.
    """
    x, y, z = local[..., 0, None], local[..., 1, None], local[..., 2, None]
    return np.arctan2(y, x) + np.arcsin(np.minimum(np.maximum(z * TAN_TILTS / np.sqrt(x * x + y * y), -1.0), 1.0))


def sweep_linearization(local: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
    """Angles, gradients and what the outlier gate needs, in one pass.

    Parameters
    ----------
    local : sensor positions in the rotor frame, shape (..., 3), m.

    Returns
    -------
    alpha : shape (..., 2), rad, as :func:`sweep_angles`.
    gradient : ``d alpha / d local``, rotor frame, shape (..., 2, 3), rad/m.
    r : distance from the rotor axis, shape (..., 2), m (the same for both planes).
    ok : ``r^2 - (z tan t)^2`` above :data:`MIN_Q_DENOMINATOR`, shape (..., 2): the
        firmware's singularity test; the gradient is meaningless where it fails.
    """
    x, y, z = local[..., 0, None], local[..., 1, None], local[..., 2, None]
    r2 = x * x + y * y
    r = np.sqrt(r2)
    z_tan = z * TAN_TILTS
    alpha = np.arctan2(y, x) + np.arcsin(np.minimum(np.maximum(z_tan / r, -1.0), 1.0))
    q_den = r2 - z_tan * z_tan
    ok = q_den > MIN_Q_DENOMINATOR
    Q = TAN_TILTS / np.sqrt(np.maximum(q_den, MIN_Q_DENOMINATOR))
    zQ = z * Q
    gradient = np.empty((*alpha.shape, 3))  # filled in place: np.stack costs more than the maths here
    np.divide(-y - x * zQ, r2, out=gradient[..., 0])
    np.divide(x - y * zQ, r2, out=gradient[..., 1])
    gradient[..., 2] = Q
    return alpha, gradient, r.repeat(2, axis=-1), ok


# -- outlier filter (outlierFilterLighthouse.c) ----------------------------------------------
# The firmware keeps an opening window in ms, LH_MS_PER_FRAME = 1000 / 120 = 8 (integer): +4 per
# good angle, -8 per bad one, within [-16, 40]. The filter is closed (only good angles pass) while
# the time is before the last call's time plus the window. Here the window is counted in 4 ms units.

GATE_UNIT_S = 0.004
GATE_WINDOW_MIN, GATE_WINDOW_MAX = -4, 10
GATE_GOOD_STEP, GATE_BAD_STEP = 1, -2
N_ANGLES = 8  # 4 sensors x 2 planes: one sample's calls of the filter, in sensor-major order


def gate_reference(window: int, opening_s: float, now_s: float, good: Sequence[bool]) -> tuple[list[bool], int, float]:
    """The firmware's outlier filter, one call per angle, as written in C.

    Returns which angles pass, the new window (4 ms units) and the new opening time, s.
    """
    accept = []
    for g in good:
        step = GATE_GOOD_STEP if g else GATE_BAD_STEP
        window = min(GATE_WINDOW_MAX, max(GATE_WINDOW_MIN, window + step))
        closed = now_s < opening_s
        accept.append(bool(g) or not closed)
        opening_s = now_s + window * GATE_UNIT_S
    return accept, window, opening_s


def _gate_tables() -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """Outcome of :func:`gate_reference` for every (closed at first call, window, pattern of 8 angles).

    Rows ``closed * n_windows + (window - GATE_WINDOW_MIN)``, columns the pattern (bit ``k``: angle ``k``
    is good): which angles pass (rows, patterns, 8) and the new window (rows, patterns). The estimator's
    tick looks them up (:func:`cosim.estimation.kernels.sweep_update`).
    """
    n_windows = GATE_WINDOW_MAX - GATE_WINDOW_MIN + 1
    closed0, window, pattern = np.meshgrid([False, True], np.arange(GATE_WINDOW_MIN, GATE_WINDOW_MAX + 1),
                                           np.arange(2 ** N_ANGLES), indexing="ij")
    accept = np.zeros((*closed0.shape, N_ANGLES), dtype=bool)
    closed = closed0
    for k in range(N_ANGLES):
        good = (pattern >> k) & 1 == 1
        window = np.clip(window + np.where(good, GATE_GOOD_STEP, GATE_BAD_STEP), GATE_WINDOW_MIN, GATE_WINDOW_MAX)
        accept[..., k] = good | ~closed
        closed = window > 0  # the next call comes at the same instant: closed iff now < now + window
    return accept.reshape(2 * n_windows, 2 ** N_ANGLES, N_ANGLES), window.reshape(2 * n_windows, 2 ** N_ANGLES)


_GATE_ACCEPT, _GATE_WINDOW = _gate_tables()
