"""Compiled per-drone loop of one quadrotor step, equal to the NumPy path to rounding.

:meth:`cosim.dynamics.quadrotor.QuadrotorDynamics.step` is the reference: at a
handful of drones its cost is the ~60 NumPy calls per 10 ms step, not the
arithmetic. :func:`controlled_dv` does the same maths drone by drone (velocity
PID, attitude error, the 500 Hz ticks with their saturation, thrust, drag,
gravity) and :func:`integrate` the end of the step (attitude turn, position,
velocity). The roles of drones that do not fly (setpoints, levelling, motors
off, frozen) are set and applied around them as in the reference; the random
draws and the pairwise terms stay in NumPy. Tested against the reference in
``tests/test_quadrotor.py``.
"""

from __future__ import annotations

import math

import numpy as np

from cosim.estimation.kernels import rotation_into
from cosim.jit import AVAILABLE, jit

__all__ = ["AVAILABLE", "controlled_dv", "integrate"]


@jit
def _advance_ticks(z: np.ndarray, step: np.ndarray, commands: np.ndarray, first: np.ndarray, tick: np.ndarray,
                   command: np.ndarray, rest: np.ndarray, rest_commands: np.ndarray, ticks: int, f_high: float,
                   f_cmd0: int, buf: np.ndarray, u: np.ndarray) -> None:
    """:func:`cosim.dynamics.controller.run_ticks` for one drone's fast state ``z`` (width,), in place."""
    width = z.shape[0]
    if _free(z, commands, 4 * ticks, f_high, u):
        _times(z, step, buf)
        return
    _times(z, first, buf)
    for left in range(ticks - 1, -1, -1):
        for c in range(4):
            acc = 0.0
            for k in range(width):
                acc += z[k] * command[k, c]
            z[f_cmd0 + c] = min(max(acc, 0.0), f_high)
        _times(z, tick, buf)
        if left and _free(z, rest_commands[left], 4 * left, f_high, u):
            _times(z, rest[left], buf)
            return


@jit
def _free(z: np.ndarray, commands: np.ndarray, k: int, f_high: float, u: np.ndarray) -> bool:
    """Whether every motor command ``z @ commands[:, :k]`` lies in [0, f_high]."""
    for c in range(k):
        acc = 0.0
        for r in range(z.shape[0]):
            acc += z[r] * commands[r, c]
        if acc < 0.0 or acc > f_high:
            return False
    return True


@jit
def _times(z: np.ndarray, A: np.ndarray, buf: np.ndarray) -> None:
    """``z = z @ A`` in place (``buf`` is scratch of the same length)."""
    width = z.shape[0]
    for c in range(width):
        acc = 0.0
        for r in range(width):
            acc += z[r] * A[r, c]
        buf[c] = acc
    z[:] = buf


@jit
def controlled_dv(q: np.ndarray, v_sp: np.ndarray, v_est: np.ndarray, pid: np.ndarray, z: np.ndarray,
                  yaw_sp_plus_pi: np.ndarray, velocity: np.ndarray, wind: np.ndarray, motor_noise: np.ndarray,
                  R0: np.ndarray, angles: np.ndarray, dv: np.ndarray, level: np.ndarray, off: np.ndarray,
                  f_high: np.ndarray, dt: float, kp: np.ndarray, ki: np.ndarray,
                  out_low: np.ndarray, out_high: np.ndarray, thrust_base: float, gyro_coef: np.ndarray,
                  step: np.ndarray, commands: np.ndarray, first: np.ndarray, tick: np.ndarray,
                  command: np.ndarray, rest: np.ndarray, rest_commands: np.ndarray, ticks: int,
                  i_low: np.ndarray, i_high: np.ndarray, inv_dt_mass: float, inv_mass: float, drag_dv: np.ndarray,
                  gravity_dv: float) -> None:
    """The controlled part of a step for every drone: fills ``R0`` (n, 3, 3), ``angles`` (n, 3), ``dv`` (n, 3).

    Advances ``pid`` (n, 6) and the fast state ``z`` (n, 37) in place; ``motor_noise``
    (n, 4) multiplies the motor thrusts first (zeros: none). Drones in ``level`` (n,)
    get no tilt setpoint, those in ``off`` no thrust setpoint; ``f_high`` (n,) are the
    motor limits, N. Column numbers are those of :data:`cosim.dynamics.rigid_body.LAYOUT`.
    """
    n = q.shape[0]
    width = z.shape[1]
    buf = np.empty(width)
    u = np.empty(3)
    for i in range(n):
        R = R0[i]
        rotation_into(q[i], R)
        roll = math.atan2(R[2, 1], R[2, 2])
        pitch = math.atan2(-R[2, 0], math.hypot(R[2, 1], R[2, 2]))
        yaw = math.atan2(R[1, 0], R[0, 0])
        angles[i, 0], angles[i, 1], angles[i, 2] = roll, pitch, yaw
        # velocity loop (controller.velocity_loop)
        for c in range(3):
            pid[i, c] = v_sp[i, c] - v_est[i, c]
            pid[i, 3 + c] += dt * pid[i, c]
            u[c] = kp[c] * pid[i, c] + ki[c] * pid[i, 3 + c]
        cy, sy = math.cos(yaw), math.cos(yaw - 0.5 * math.pi)
        ux, uy = u[0], u[1]
        u[0], u[1] = ux * sy - uy * cy, ux * cy + uy * sy
        u[2] += thrust_base
        for c in range(3):
            u[c] = min(max(u[c], out_low[c]), out_high[c])
        if level[i]:
            u[0] = u[1] = 0.0
        if off[i]:
            u[2] = 0.0
        zi = z[i]
        zi[0], zi[1] = u[0] - roll, u[1] - pitch
        e = (yaw_sp_plus_pi[i] - yaw) % (2.0 * math.pi)
        zi[2] = e - math.pi
        zi[29] = u[2]
        w0, w1, w2 = zi[15], zi[16], zi[17]
        zi[30], zi[31], zi[32] = gyro_coef[0] * w1 * w2, gyro_coef[1] * w2 * w0, gyro_coef[2] * w0 * w1
        for m in range(4):
            zi[18 + m] += zi[18 + m] * motor_noise[i, m]
        _advance_ticks(zi, step, commands, first, tick, command, rest, rest_commands, ticks, f_high[i], 33, buf, u)
        for k in range(6):
            zi[9 + k] = min(max(zi[9 + k], i_low[k]), i_high[k])
        impulse = zi[28]
        bx = zi[26] * inv_dt_mass * impulse
        by = -zi[25] * inv_dt_mass * impulse
        bz = impulse * inv_mass
        for r in range(3):
            dv[i, r] = R[r, 0] * bx + R[r, 1] * by + R[r, 2] * bz + drag_dv[r] * (wind[i, r] - velocity[i, r])
        dv[i, 2] += gravity_dv


@jit
def integrate(q: np.ndarray, phi: np.ndarray, dv: np.ndarray, position: np.ndarray, velocity: np.ndarray,
              acceleration: np.ndarray, body_rate: np.ndarray, omega: np.ndarray, dt: float) -> None:
    """End of the step, in place: turn ``q`` by ``phi`` (rotate_by_increment), then position and velocity."""
    for i in range(q.shape[0]):
        w, x, y, zq = q[i, 0], q[i, 1], q[i, 2], q[i, 3]
        px, py, pz = phi[i, 0], phi[i, 1], phi[i, 2]
        a = w - 0.5 * (x * px + y * py + zq * pz)
        b = x + 0.5 * (w * px + y * pz - zq * py)
        c = y + 0.5 * (w * py + zq * px - x * pz)
        d = zq + 0.5 * (w * pz + x * py - y * px)
        norm = math.sqrt(a * a + b * b + c * c + d * d)
        q[i, 0], q[i, 1], q[i, 2], q[i, 3] = a / norm, b / norm, c / norm, d / norm
        for k in range(3):
            acceleration[i, k] = dv[i, k] * (1.0 / dt)
            position[i, k] += dt * (velocity[i, k] + 0.5 * dv[i, k])
            velocity[i, k] += dv[i, k]
            body_rate[i, k] = omega[i, k]
