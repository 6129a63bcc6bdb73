"""The Lighthouse EKF tick, written once: every drone's IMU sample, sweeps and prediction in one call.

:func:`tick` does a whole estimator tick of every drone: the IMU sample, every sweep
due (visibility, the firmware's throttle, the deck's angles, the outlier gate, one
joint update) and the prediction (:mod:`cosim.estimation.filter_kernels`). Its state
travels in named tuples (:class:`Truth`, :class:`ImuState`, :class:`Sweeps`,
:class:`Throttle`, :class:`Gate`, :class:`Filter`). The random numbers are NumPy's,
drawn a block at a time (:class:`cosim.estimation.draws.Draws`) and read in order.
The filterpy EKF (:class:`cosim.estimation.ekf.ReferenceEkf`) is the reference of
the filter maths (``tests/test_ekf.py``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from cosim.core.jit import jit
from cosim.core.state import BoolArray, FloatArray
from cosim.dynamics.cells import Grid, neighbours, sort_into_cells
from cosim.estimation.filter_kernels import imu_sample, joint_update, predict

IntArray = NDArray[np.int64]


class Truth(NamedTuple):
    """What the estimator reads of the true swarm at the tick's instant ``t[0]`` (s); shapes (n, ...).

    attitude (n, 4), acceleration (n, 3) m/s^2, body_rate (n, 3) rad/s, position (n, 3) m, velocity (n, 3) m/s;
    flying: who is estimated, present: who can block a line of sight.
    """

    t: FloatArray
    attitude: FloatArray
    acceleration: FloatArray
    body_rate: FloatArray
    position: FloatArray
    velocity: FloatArray
    flying: BoolArray
    present: BoolArray


class ImuState(NamedTuple):
    """The IMU: its standard normals (a :class:`~cosim.estimation.draws.Draws` block and cursor), the standard
    deviations (4,) of white accel, white gyro and the two bias steps, the biases (n, 3), and what a sample
    fills: the true attitude matrices ``R_true`` (n, 3, 3), specific force ``f`` and body rate ``omega`` (n, 3)."""

    normals: FloatArray
    normals_at: IntArray
    std: FloatArray
    accel_bias: FloatArray
    gyro_bias: FloatArray
    R_true: FloatArray
    f: FloatArray
    omega: FloatArray


class Sweeps(NamedTuple):
    """The base stations (B) and the deck: next sweep times (B,) s, rotor periods (B,) s, true and believed
    poses (B, 3) m and (B, 3, 3), half fields of view (rad), the occluder radius (m; 0: no occlusion), the
    sensors (k, 3) m, the planes' tilt tangents (2,), the singularity bound, the angle noise (rad) and its
    standard normals (a draws block and cursor)."""

    next_sweep: FloatArray
    periods: FloatArray
    true_position: FloatArray
    true_rotation: FloatArray
    believed_position: FloatArray
    believed_rotation: FloatArray
    half_hfov: float
    half_vfov: float
    occluder_radius: float
    sensors: FloatArray
    tan_tilts: FloatArray
    min_q_den: float
    std_rad: float
    noise: FloatArray
    noise_at: IntArray


class Throttle(NamedTuple):
    """``lighthouse_throttle.c`` per drone: its uniforms (a draws block and cursor), the kept rate (Hz), the
    evaluation interval (s), and per drone the samples since the last evaluation, its time, the next one's
    and the discard probability."""

    uniform: FloatArray
    uniform_at: IntArray
    max_rate_hz: float
    interval_s: float
    n_samples: FloatArray
    evaluated_s: FloatArray
    next_evaluation_s: FloatArray
    discard: FloatArray


class Gate(NamedTuple):
    """The outlier gate (``r * angle error < gate_m``, m) with the window tables of
    :mod:`cosim.estimation.lighthouse`, the angles' weight (rad^-2) and, per drone, the window,
    its opening time (s) and the innovation statistics since the last sample."""

    gate_m: float
    weight: float
    window: IntArray
    opening_s: FloatArray
    accept: NDArray[np.bool_]
    next_window: IntArray
    window_min: int
    n_windows: int
    unit_s: float
    innovation_sq: FloatArray
    innovation_n: FloatArray


class Filter(NamedTuple):
    """The EKF of every drone: state ``x`` (n, 9), covariance ``P`` (n, 9, 9), attitude ``q`` (n, 4) and its
    matrix ``R`` (n, 3, 3); the prediction interval (s), gravity (m/s^2) and process noise ``Q`` (9,)."""

    x: FloatArray
    P: FloatArray
    q: FloatArray
    R: FloatArray
    dt: float
    gravity: float
    Q: FloatArray


@jit
def throttle(sampled: BoolArray, uniform: FloatArray, now_s: float, th: Throttle) -> bool:
    """``lighthouse_throttle.c``: drops from ``sampled`` (n,) in place; whether any sample is kept.

    ``uniform`` (n,) are the stream's draws for this call. The rate of the last evaluation
    interval sets the discard probability ``1 - max_rate / rate`` (the first interval,
    infinitely long, gives 0).
    """
    count, evaluated_s, next_evaluation_s, discard = th.n_samples, th.evaluated_s, th.next_evaluation_s, th.discard
    kept = False
    for i in range(sampled.shape[0]):
        if not sampled[i]:
            continue
        count[i] += 1.0
        if now_s > next_evaluation_s[i]:
            discard[i] = max(0.0, 1.0 - th.max_rate_hz * (now_s - evaluated_s[i]) / count[i])
            evaluated_s[i] = now_s
            count[i] = 0.0
            next_evaluation_s[i] = now_s + th.interval_s
        sampled[i] = uniform[i] >= discard[i]
        kept = kept or sampled[i]
    return kept


@jit
def visible(position: FloatArray, R: FloatArray, flying: BoolArray, present: BoolArray,
            station_position: FloatArray, station_rotation: FloatArray, half_hfov: float, half_vfov: float,
            occluder_radius: float) -> BoolArray:
    """Which flying drones see the station: deck facing it, in its field of view, no present drone
    (a sphere of ``occluder_radius``, m; 0: none) on the line of sight; (n,) bool.

    A drone j within ``r`` of the line of sight to drone i, in front of i, is seen from the
    station an angle ``theta < asin(r / |v_j|)`` away from i, so their unit directions differ by
    ``2 sin(theta / 2) = sin(theta) / cos(theta / 2)`` or less along each axis: only the drones in the
    cells around i's (:mod:`cosim.dynamics.cells`, that bound for the nearest drone plus 0.1 % for
    the side, over the directions' rotor-frame y and z) are tested.
    """
    n = position.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    v = np.empty((n, 3))
    d = np.empty(n)
    for i in range(n):
        for k in range(3):
            v[i, k] = position[i, k] - station_position[k]
        d[i] = math.sqrt(v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2])
    rr = occluder_radius * occluder_radius
    grid = _directions(v, d, flying, present, station_rotation, occluder_radius)
    near = np.empty(n, dtype=np.int64)
    for i in range(n):
        if not flying[i]:
            continue
        if -(v[i, 0] * R[i, 0, 2] + v[i, 1] * R[i, 1, 2] + v[i, 2] * R[i, 2, 2]) <= 0.0:
            continue
        lx = v[i, 0] * station_rotation[0, 0] + v[i, 1] * station_rotation[1, 0] + v[i, 2] * station_rotation[2, 0]
        ly = v[i, 0] * station_rotation[0, 1] + v[i, 1] * station_rotation[1, 1] + v[i, 2] * station_rotation[2, 1]
        lz = v[i, 0] * station_rotation[0, 2] + v[i, 1] * station_rotation[1, 2] + v[i, 2] * station_rotation[2, 2]
        if abs(math.atan2(ly, lx)) > half_hfov or abs(math.atan2(lz, math.hypot(lx, ly))) > half_vfov:
            continue
        blocked = False
        if occluder_radius > 0.0:
            for at in range(neighbours(i, grid, near)):
                j = near[at]
                if not present[j]:
                    continue
                along = (v[i, 0] * v[j, 0] + v[i, 1] * v[j, 1] + v[i, 2] * v[j, 2]) / d[i]
                if along > 0.0 and along < d[i] and d[j] * d[j] - along * along < rr:
                    blocked = True
                    break
        out[i] = not blocked
    return out


@jit
def _directions(v: FloatArray, d: FloatArray, flying: BoolArray, present: BoolArray, station_rotation: FloatArray,
                occluder_radius: float) -> Grid:
    """The cells of the drones' unit directions from the station (``v`` (n, 3), ``d`` (n,)), its frame's y, z."""
    n = v.shape[0]
    d_min = math.inf
    for j in range(n):
        if present[j]:
            d_min = min(d_min, d[j])
    u = np.zeros((n, 2))
    use = np.empty(n, dtype=np.bool_)
    for i in range(n):
        use[i] = (flying[i] or present[i]) and occluder_radius > 0.0
        if use[i] and d[i] > 0.0:
            for a in range(2):
                u[i, a] = (v[i, 0] * station_rotation[0, 1 + a] + v[i, 1] * station_rotation[1, 1 + a]
                           + v[i, 2] * station_rotation[2, 1 + a]) / d[i]
    sin_max = min(occluder_radius / max(d_min, 1e-300), 1.0)  # of the widest angle a blocker can be off the line
    return sort_into_cells(u[:, 0], u[:, 1], use, 1.001 * sin_max / math.cos(0.5 * math.asin(sin_max)))


@jit
def _sensor_local(p: FloatArray, R: FloatArray, s: FloatArray, station_position: FloatArray,
                  station_rotation: FloatArray, out: FloatArray) -> None:
    """Rotor-frame position (3,) of the body-frame sensor ``s`` of a drone at ``p`` with attitude ``R``."""
    w0 = p[0] + R[0, 0] * s[0] + R[0, 1] * s[1] + R[0, 2] * s[2] - station_position[0]
    w1 = p[1] + R[1, 0] * s[0] + R[1, 1] * s[1] + R[1, 2] * s[2] - station_position[1]
    w2 = p[2] + R[2, 0] * s[0] + R[2, 1] * s[1] + R[2, 2] * s[2] - station_position[2]
    for k in range(3):
        out[k] = w0 * station_rotation[0, k] + w1 * station_rotation[1, k] + w2 * station_rotation[2, k]


@jit
def sweep_update(position: FloatArray, R_true: FloatArray, measured: BoolArray, normals: FloatArray, now_s: float,
                 b: int, sw: Sweeps, gate: Gate, filt: Filter) -> None:
    """One sample of station ``b`` for the ``measured`` drones, in place: gate, joint update, statistics.

    The deck's true angles (from the drones' true ``position`` and ``R_true`` and the station's true pose)
    plus ``sw.std_rad`` times the standard ``normals`` (n, 8), against the prediction at the estimate (from
    the believed pose); the outlier gate by its tables; one
    :func:`~cosim.estimation.filter_kernels.joint_update`.
    """
    x, P, R_est, sensors = filt.x, filt.P, filt.R, sw.sensors
    true_position, true_rotation = sw.true_position[b], sw.true_rotation[b]
    believed_position, believed_rotation = sw.believed_position[b], sw.believed_rotation[b]
    tan_tilts, std_rad, min_q_den, gate_m = sw.tan_tilts, sw.std_rad, sw.min_q_den, gate.gate_m
    window, opening_s, innovation_sq, innovation_n = gate.window, gate.opening_s, gate.innovation_sq, gate.innovation_n
    n = x.shape[0]
    n_sensors = sensors.shape[0]
    m = 2 * n_sensors
    loc = np.empty(3)
    true = np.empty(3)
    y = np.empty(m)
    H = np.empty((m, 3))
    W = np.empty(m)
    rdist = np.empty(m)
    okk = np.empty(m, dtype=np.bool_)
    work = np.empty((9, 16))
    for i in range(n):
        if not measured[i]:
            continue
        for s in range(n_sensors):
            _sensor_local(position[i], R_true[i], sensors[s], true_position, true_rotation, true)
            r_true = math.sqrt(true[0] * true[0] + true[1] * true[1])
            az_true = math.atan2(true[1], true[0])
            _sensor_local(x[i, 0:3], R_est[i], sensors[s], believed_position, believed_rotation, loc)
            lx, ly, lz = loc[0], loc[1], loc[2]
            r2 = lx * lx + ly * ly
            r = math.sqrt(r2)
            az = math.atan2(ly, lx)
            for k in range(2):
                j = 2 * s + k
                alpha_true = az_true + math.asin(min(max(true[2] * tan_tilts[k] / r_true, -1.0), 1.0))
                z_tan = lz * tan_tilts[k]
                alpha = az + math.asin(min(max(z_tan / r, -1.0), 1.0))
                q_den = r2 - z_tan * z_tan
                okk[j] = q_den > min_q_den
                Qk = tan_tilts[k] / math.sqrt(max(q_den, min_q_den))
                zQ = lz * Qk
                g0, g1, g2 = (-ly - lx * zQ) / r2, (lx - ly * zQ) / r2, Qk
                for c in range(3):  # the gradient back to the world frame
                    H[j, c] = g0 * believed_rotation[c, 0] + g1 * believed_rotation[c, 1] + g2 * believed_rotation[c, 2]
                y[j] = alpha_true + std_rad * normals[i, j] - alpha
                rdist[j] = r
        # the outlier gate: one table lookup
        pattern = 0
        for j in range(m):
            if abs(rdist[j] * y[j]) < gate_m:
                pattern += 1 << j
        row = (gate.n_windows if now_s < opening_s[i] else 0) + (window[i] - gate.window_min)
        window[i] = gate.next_window[row, pattern]
        opening_s[i] = now_s + window[i] * gate.unit_s
        fused = 0
        for j in range(m):
            W[j] = gate.weight if (gate.accept[row, pattern, j] and okk[j]) else 0.0
            if W[j] != 0.0:
                innovation_sq[i] += y[j] * y[j]
                fused += 1
        innovation_n[i] += fused
        if fused:  # with no angle the update changes nothing
            joint_update(x[i], P[i], y, H, W, work)


@jit
def tick(truth: Truth, imu: ImuState, sw: Sweeps, th: Throttle, gate: Gate, filt: Filter) -> bool:
    """One estimator tick at ``truth.t[0]`` for every drone, in place; whether ``filt.x`` and ``filt.P`` stay finite.

    The IMU sample (12 n standard normals); for each station ``b`` every sweep with
    ``next_sweep[b] <= t`` (then moved on by its period), measured where the drones were at
    the sweep: visibility, the throttle (n uniforms), and if any sample is kept the angles'
    noise (8 n standard normals) and the update; finally the prediction of the flying
    drones. The draw cursors move past what was read; the caller makes sure enough values
    are left.
    """
    t, flying = truth.t[0], truth.flying
    n = truth.attitude.shape[0]
    start = imu.normals_at[0]
    imu.normals_at[0] += 12 * n
    normals = imu.normals[start:start + 12 * n].reshape((4, n, 3))
    imu_sample(truth.attitude, truth.acceleration, truth.body_rate, normals, imu.std, imu.accel_bias, imu.gyro_bias,
               filt.gravity, imu.R_true, imu.f, imu.omega)
    any_flying = False
    for i in range(n):
        any_flying = any_flying or flying[i]
    m = 2 * sw.sensors.shape[0]
    at_sweep = np.empty((n, 3))
    occluder = sw.occluder_radius if n > 1 else 0.0
    for b in range(sw.next_sweep.shape[0]):
        while sw.next_sweep[b] <= t:
            if any_flying:
                t_sweep = sw.next_sweep[b]
                for i in range(n):  # where the drones were when the light passed
                    for k in range(3):
                        at_sweep[i, k] = truth.position[i, k] - truth.velocity[i, k] * (t - t_sweep)
                measured = visible(at_sweep, imu.R_true, flying, truth.present, sw.true_position[b],
                                   sw.true_rotation[b], sw.half_hfov, sw.half_vfov, occluder)
                start = th.uniform_at[0]
                th.uniform_at[0] += n
                if throttle(measured, th.uniform[start:start + n], t_sweep, th):
                    start = sw.noise_at[0]
                    sw.noise_at[0] += m * n
                    sweep_update(at_sweep, imu.R_true, measured, sw.noise[start:start + m * n].reshape((n, m)), t, b,
                                 sw, gate, filt)
            sw.next_sweep[b] += sw.periods[b]
    if any_flying:
        predict(filt.x, filt.P, filt.q, filt.R, imu.f, imu.omega, flying, filt.dt, filt.gravity, filt.Q)
    return _all_finite(filt.x) and _all_finite(filt.P)


@jit
def _all_finite(a: FloatArray) -> bool:
    """Whether no value of ``a`` is NaN or infinite."""
    for v in a.flat:
        if not math.isfinite(v):
            return False
    return True
