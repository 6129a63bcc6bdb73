"""The firmware's cascaded PID controller and its setpoint watchdog, for all drones at once.

velocity (once per dynamics step, 100 Hz) -> attitude (500 Hz) -> body rate (500 Hz)
-> mixer -> motor saturation, as in the Crazyflie firmware's ``controller_pid.c``,
with the gains converted to SI (:class:`cosim.config.flight.ControllerConfig`).

The velocity loop runs on the drones' estimates and gives a tilt and a collective
thrust setpoint. The 500 Hz loops are linear between saturations, so one tick of
them is a matrix on the fast state (:func:`controller_tick`), written out from the
textbook PID equations; only the saturations are applied between ticks, in the
firmware's order: each rate-loop output (torque) to its int16 range, then the mixer,
then the power distribution's fit of the four motor commands into [0, full thrust]
(:func:`distribute`). The firmware clamps its PID integrators every tick; here they
are clamped once per step.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from cosim.config.flight import ControllerConfig, PowerDistribution
from cosim.core.state import FloatArray
from cosim.dynamics.rigid_body import Airframe, FastState, select

TWO_PI = 2.0 * np.pi


class Watchdog(IntEnum):
    """What the firmware does with the last setpoint it received (``commander.c``)."""

    FRESH = 0
    """Setpoints arrive (or the last one is younger than ``watchdog_level_s``): fly it."""
    LEVEL = 1
    """Level attitude, keep the last climb rate."""
    CUT = 2
    """Motors off."""


def watchdog_phase(elapsed_s: FloatArray, cfg: ControllerConfig) -> NDArray[np.int8]:
    """Watchdog phase per drone after ``elapsed_s`` (n,) seconds without a fresh setpoint."""
    return ((elapsed_s >= cfg.watchdog_level_s).astype(np.int8) + (elapsed_s >= cfg.watchdog_cutoff_s))


@dataclass(frozen=True)
class Gains:
    """Controller constants as arrays, from :class:`ControllerConfig`.

    velocity : (6, 3) the velocity PID as a matrix: ``(error, integral) @ velocity`` gives
        the x, y tilt demands (rad) and the thrust correction (N).
    integrate : (6, 6) ``(error, integral) @ integrate = (error, integral + dt error)``.
    output_low, output_high, output_offset : (3,) limits of (roll, pitch, thrust) and the
        thrust base added to the PID output (rad, rad, N).
    attitude_* and rate_* : (3,) per roll, pitch, yaw axis.
    integrator_low, integrator_high : (6,) attitude then rate integrator limits.
    """

    velocity: FloatArray
    integrate: FloatArray
    output_low: FloatArray
    output_high: FloatArray
    output_offset: FloatArray
    attitude_kp: FloatArray
    attitude_ki: FloatArray
    attitude_kd: FloatArray
    rate_kp: FloatArray
    rate_ki: FloatArray
    rate_kd: FloatArray
    integrator_low: FloatArray
    integrator_high: FloatArray

    @classmethod
    def from_config(cls, cfg: ControllerConfig, airframe: Airframe, dt: float) -> Gains:
        """The gains of ``cfg`` on ``airframe`` (which sets the thrust limit), velocity loop every ``dt`` s."""
        kp = [cfg.velocity_xy_kp_rad_s_per_m] * 2 + [cfg.velocity_z_kp_n_s_per_m]
        ki = [cfg.velocity_xy_ki_rad_per_m] * 2 + [cfg.velocity_z_ki_n_per_m]
        integrate = np.eye(6)
        integrate[:3, 3:] = dt * np.eye(3)
        limit = np.array([*cfg.attitude_i_limit_rad_s, *cfg.rate_i_limit_rad])
        return cls(
            velocity=np.vstack((np.diag(kp), np.diag(ki))), integrate=integrate,
            output_low=np.array([-cfg.max_tilt_rad, -cfg.max_tilt_rad, cfg.thrust_min_n]),
            output_high=np.array([cfg.max_tilt_rad, cfg.max_tilt_rad, 4.0 * airframe.f_max]),
            output_offset=np.array([0.0, 0.0, cfg.thrust_base_n]),
            attitude_kp=np.asarray(cfg.attitude_kp_per_s, dtype=float),
            attitude_ki=np.asarray(cfg.attitude_ki_per_s2, dtype=float),
            attitude_kd=np.asarray(cfg.attitude_kd, dtype=float),
            rate_kp=np.asarray(cfg.rate_kp_n_m_s, dtype=float),
            rate_ki=np.asarray(cfg.rate_ki_n_m, dtype=float),
            rate_kd=np.asarray(cfg.rate_kd_n_m_s2, dtype=float),
            integrator_low=-limit, integrator_high=limit,
        )

    @property
    def thrust_base(self) -> float:
        """Feed-forward collective thrust, N."""
        return float(self.output_offset[2])

    @property
    def velocity_ki_z(self) -> float:
        """Integral gain of the climb-rate loop, N/m."""
        return float(self.velocity[5, 2])


def controller_tick(layout: FastState, gains: Gains, h: float) -> tuple[FloatArray, FloatArray]:
    """One 500 Hz tick of the attitude and rate PIDs and the mixer, as matrices on the fast state.

    With the firmware's PID form (integrate, then ``Kp e + Ki int e + Kd (e - e_prev) / h``)::

        i_att' = i_att + h e
        omega_sp = Kp_a e + Ki_a i_att' + Kd_a (e - e_prev) / h
        r = omega_sp - omega
        i_rate' = i_rate + h r
        tau = Kp_r r + Ki_r i_rate' + Kd_r (r - rate_err_prev) / h
        f_cmd = mixer (thrust_sp, tau)   (when nothing saturates)

    Every quantity is a linear map of the fast state ``z`` (a (width, k) matrix here).

    Returns
    -------
    A : (width, width) with ``z @ A`` giving the new i_att, e_prev, i_rate, rate_err_prev
        (zero elsewhere: the plant fills the other columns).
    P : (width, 4) with ``z @ P`` the collective thrust setpoint (N) and the rate loop's
        torques (N m) before saturation: ``(z @ P) @ mixer.T`` are the motor commands.
    """
    def sel(block: slice) -> FloatArray:
        return select(layout, block)

    e, e_prev, omega = sel(layout.e), sel(layout.e_prev), sel(layout.omega)
    i_att = sel(layout.i_att) + h * e
    omega_sp = gains.attitude_kp * e + gains.attitude_ki * i_att + (gains.attitude_kd / h) * (e - e_prev)
    r = omega_sp - omega
    i_rate = sel(layout.i_rate) + h * r
    tau = gains.rate_kp * r + gains.rate_ki * i_rate + (gains.rate_kd / h) * (r - sel(layout.rate_err_prev))
    P = np.concatenate((sel(layout.thrust_sp), tau), axis=1)
    A = np.zeros((layout.width, layout.width))
    A[:, layout.i_att] = i_att
    A[:, layout.e_prev] = e
    A[:, layout.i_rate] = i_rate
    A[:, layout.rate_err_prev] = r
    return A, P


@dataclass(frozen=True)
class TickMaps:
    """The 500 Hz ticks of one step as matrices on the fast state.

    Each step starts by zeroing the step accumulators (phi, s, impulse): ``first``.
    ``free`` is a tick where nothing saturates; its powers compose ticks.

    first : (width, width) the reset.
    tick : (width, width) one tick, once the saturated motor commands are in ``f_cmd``.
    off : (width, width) the reset and all ``ticks`` ticks with the motor commands zero (motors off).
    demand : (width, 4) one tick's thrust setpoint and torques before saturation (:func:`controller_tick`).
    step, demands : the reset and all ``ticks`` free ticks (width, width), and every tick's
        demand on the way (width, 4 ticks).
    rest, rest_demands : indexed by r = 1 .. ticks, r free ticks and their demands (entry 0 unused).
    mixer_t : (4, 4) ``demand @ mixer_t`` are the motor commands, N.
    torque_limit : (3,) the rate loop's output limits, N m.  cap : power distribution by
        :attr:`~cosim.config.flight.PowerDistribution.CAP` (else per-motor clamping).
    f_cmd : the columns of the motor commands.  ticks : ticks per step.
    """

    first: FloatArray
    tick: FloatArray
    off: FloatArray
    demand: FloatArray
    step: FloatArray
    demands: FloatArray
    rest: tuple[FloatArray, ...]
    rest_demands: tuple[FloatArray, ...]
    mixer_t: FloatArray
    torque_limit: FloatArray
    cap: bool
    f_cmd: slice
    ticks: int

    @classmethod
    def build(cls, plant_tick: FloatArray, layout: FastState, gains: Gains, mixer: FloatArray,
              h: float, ticks: int, cfg: ControllerConfig) -> TickMaps:
        """Compose the controller with ``plant_tick`` (:func:`~cosim.dynamics.rigid_body.plant_tick_matrix`)."""
        control, demand = controller_tick(layout, gains, h)
        tick = plant_tick + control
        first = np.eye(layout.width)
        first[layout.step_accumulators, layout.step_accumulators] = 0.0
        load = np.eye(layout.width)  # z @ load puts the unsaturated commands into f_cmd
        load[:, layout.f_cmd] = demand @ mixer.T
        free = load @ tick
        silent = np.eye(layout.width)  # z @ silent zeroes the commands in f_cmd
        silent[layout.f_cmd, layout.f_cmd] = 0.0
        off = first @ np.linalg.matrix_power(silent @ tick, ticks)
        powers = [np.eye(layout.width)]
        for _ in range(ticks):
            powers.append(powers[-1] @ free)
        rest_demands = [np.concatenate([p @ demand for p in powers[:max(r, 1)]], axis=1) for r in range(ticks + 1)]
        return cls(first, tick, off, demand, first @ powers[ticks], first @ rest_demands[ticks],
                   tuple(powers), tuple(rest_demands), np.ascontiguousarray(mixer.T),
                   np.asarray(cfg.rate_output_limit_n_m, dtype=float),
                   cfg.power_distribution == PowerDistribution.CAP, layout.f_cmd, ticks)
