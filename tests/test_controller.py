"""The firmware-like cascaded PID: gains, tick matrices, velocity loop, watchdog, failure modes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.config.flight import ControllerConfig, DisturbanceConfig, PowerDistribution, QuadrotorConfig
from cosim.config.models import DynamicsConfig, DynamicsKind, FailMode
from cosim.core.jit import interpreted
from cosim.core.state import Status, SwarmState
from cosim.dynamics.controller import Gains, Watchdog, controller_tick, watchdog_phase
from cosim.dynamics.quadrotor import QuadrotorDynamics
from cosim.dynamics.quadrotor_kernel import _advance_ticks, motor_commands, velocity_pid
from cosim.dynamics.quadrotor_state import Params
from cosim.dynamics.rigid_body import LAYOUT, Airframe, euler_zyx
from cosim.estimation.truth import TruthEstimator

CALM = DisturbanceConfig(gust_std_m_s=0.0, thrust_noise_fraction=0.0)


def _pwm_to_thrust(pwm: float) -> float:
    """Foerster 2015's identified PWM -> thrust map of one motor, N."""
    return 2.130295e-11 * pwm ** 2 + 1.032633e-6 * pwm + 5.484560e-4


def test_defaults_are_the_firmware_gains_converted_to_si() -> None:
    """ControllerConfig's SI defaults follow from the firmware table by the documented conversion."""
    c, q = ControllerConfig(), QuadrotorConfig()
    slope = 2 * 2.130295e-11 * 36000 + 1.032633e-6  # N per PWM unit per motor, at the thrust base
    per_deg = 180.0 / math.pi
    d = q.arm_m * math.sin(math.pi / 4)
    roll_pitch = 2 * d * slope * per_deg  # legacy mixer: half the command on each motor, four motors
    yaw = 4 * q.torque_to_thrust_m * slope * per_deg
    np.testing.assert_allclose(c.rate_kp_n_m_s, [250 * roll_pitch, 250 * roll_pitch, 120 * yaw], rtol=1e-5)
    np.testing.assert_allclose(c.rate_ki_n_m, [500 * roll_pitch, 500 * roll_pitch, 16.7 * yaw], rtol=1e-5)
    np.testing.assert_allclose(c.rate_kd_n_m_s2, [2.5 * roll_pitch, 2.5 * roll_pitch, 0.0], rtol=1e-5)
    int16 = 32767 * math.pi / 180.0  # saturateSignedInt16 on each rate-loop output, in the same units
    np.testing.assert_allclose(c.rate_output_limit_n_m, [int16 * roll_pitch, int16 * roll_pitch, int16 * yaw],
                               rtol=1e-5)
    assert c.power_distribution == PowerDistribution.CAP
    assert c.velocity_xy_kp_rad_s_per_m == pytest.approx(math.radians(25), rel=1e-5)
    assert c.velocity_xy_ki_rad_per_m == pytest.approx(math.radians(1), rel=1e-5)
    assert c.velocity_z_kp_n_s_per_m == pytest.approx(25 * 1000 * 4 * slope, rel=1e-5)
    assert c.velocity_z_ki_n_per_m == pytest.approx(15 * 1000 * 4 * slope, rel=1e-5)
    assert c.thrust_base_n == pytest.approx(4 * _pwm_to_thrust(36000), rel=1e-5)
    assert c.thrust_min_n == pytest.approx(4 * _pwm_to_thrust(20000), rel=1e-5)
    assert q.max_thrust_per_motor_n == pytest.approx(_pwm_to_thrust(65535), rel=1e-3)


def test_impossible_controller_settings_are_refused() -> None:
    """The watchdog must level before it cuts; the minimum thrust must be below the base."""
    with pytest.raises(ValueError, match="watchdog_level_s"):
        ControllerConfig(watchdog_level_s=2.0, watchdog_cutoff_s=1.0)
    with pytest.raises(ValueError, match="thrust_min_n"):
        ControllerConfig(thrust_min_n=0.3)
    with pytest.raises(ValueError, match="cannot lift"):
        QuadrotorConfig(max_thrust_per_motor_n=0.05)


def test_tick_matrices_equal_the_textbook_pid() -> None:
    """One tick of the matrix form gives the PID equations' motor commands and new controller state."""
    af = Airframe.from_config(QuadrotorConfig(), 9.81)
    g = Gains.from_config(ControllerConfig(), af, 0.01)
    h = 0.002
    A, P = controller_tick(LAYOUT, g, h)
    z = np.random.default_rng(3).normal(size=(4, LAYOUT.width)) * 0.1
    L = LAYOUT
    e, e_prev, omega = z[:, L.e], z[:, L.e_prev], z[:, L.omega]
    i_att = z[:, L.i_att] + h * e
    omega_sp = g.attitude_kp * e + g.attitude_ki * i_att + g.attitude_kd * (e - e_prev) / h
    r = omega_sp - omega
    i_rate = z[:, L.i_rate] + h * r
    tau = g.rate_kp * r + g.rate_ki * i_rate + g.rate_kd * (r - z[:, L.rate_err_prev]) / h
    np.testing.assert_allclose(z @ P, np.concatenate((z[:, L.thrust_sp], tau), axis=1), rtol=1e-12, atol=1e-15)
    new = z @ A
    np.testing.assert_allclose(new[:, L.i_att], i_att, rtol=1e-12)
    np.testing.assert_allclose(new[:, L.i_rate], i_rate, rtol=1e-12)
    np.testing.assert_allclose(new[:, L.e_prev], e, rtol=1e-12)
    np.testing.assert_allclose(new[:, L.rate_err_prev], r, rtol=1e-12)


def test_motors_off_map_is_the_ticks_with_zero_commands() -> None:
    """``TickMaps.off`` (one product) gives the fast state of the saturated tick-by-tick path at a zero motor limit."""
    dyn = QuadrotorDynamics(DynamicsConfig(model=DynamicsKind.QUADROTOR), SwarmState.empty(1), 1, print)
    rng = np.random.default_rng(4)
    for _ in range(5):
        z = rng.normal(size=LAYOUT.width) * 0.1
        z[LAYOUT.f] = rng.uniform(0.02, 0.1, 4)  # spinning motors, to spin down
        ticked = z.copy()
        scratch = np.empty(LAYOUT.width), np.empty(4 * dyn.maps.ticks), np.empty(4)
        interpreted(_advance_ticks)(ticked, dyn.params, 0.0, *scratch)
        assert np.all(ticked[LAYOUT.f_cmd] == 0.0) and np.all(ticked[LAYOUT.f] < z[LAYOUT.f])
        np.testing.assert_allclose(z @ dyn.maps.off, ticked, rtol=1e-12, atol=1e-15)


def _params(**update: object) -> Params:
    """The quadrotor step's constants (default config), with ``update`` replaced."""
    state = SwarmState.empty(1)
    return QuadrotorDynamics(DynamicsConfig(model=DynamicsKind.QUADROTOR), state, 1, print).params._replace(**update)


def _commands(f: np.ndarray, f_high: float, p: Params) -> np.ndarray:
    """The step's motor commands for the demand (thrust, torques) that mixes to ``f`` (4,)."""
    af = Airframe.from_config(QuadrotorConfig(), 9.81)
    out = np.empty(4)
    motor_commands(af.allocation @ f, 0, p, f_high, out)
    return out


def test_cap_keeps_the_motor_differences_and_clamp_does_not() -> None:
    """powerDistributionCap lowers all four by the excess (torques kept); clamping cuts the high motor alone."""
    free = np.full(3, np.inf)  # no torque limit: the motor commands alone
    capped, clamped = _params(cap=True, torque_limit=free), _params(cap=False, torque_limit=free)
    f = np.array([0.20, 0.10, 0.05, -0.02])
    np.testing.assert_allclose(_commands(f, 0.16, capped), [0.16, 0.06, 0.01, 0.0], atol=1e-15)  # 0.04 off each
    ok = np.array([0.05, 0.06, 0.07, 0.08])
    np.testing.assert_allclose(_commands(ok, 0.16, capped), ok, atol=1e-15)  # nothing to fit
    np.testing.assert_allclose(_commands(f, 0.16, clamped), [0.16, 0.10, 0.05, 0.0], atol=1e-15)
    np.testing.assert_array_equal(_commands(ok, 0.0, capped), 0.0)  # motors off: a limit of 0 stops every motor


def test_rate_outputs_saturate_before_the_mixer() -> None:
    """A D-term kick asks for more torque than the int16 range: the motors get the limited torque."""
    af = Airframe.from_config(QuadrotorConfig(), 9.81)
    limit = np.array(ControllerConfig().rate_output_limit_n_m)
    demand = np.array([0.3, 3.0 * limit[0], -0.5 * limit[1], -0.05 * limit[2]])
    f = np.empty(4)
    motor_commands(demand, 0, _params(), af.f_max, f)
    torques = (af.allocation @ f)[1:]
    np.testing.assert_allclose(torques, [limit[0], -0.5 * limit[1], -0.05 * limit[2]], rtol=1e-9)
    assert f.min() > 0.0 and f.max() < af.f_max  # the limited torques fit: nothing else saturates


def test_mixer_inverts_the_allocation_and_matches_the_firmware_signs() -> None:
    """Equal motors give pure thrust; a roll command raises the left motors M3, M4 (firmware mixer)."""
    af = Airframe.from_config(QuadrotorConfig(), 9.81)
    np.testing.assert_allclose(af.mixer @ af.allocation, np.eye(4), atol=1e-12)
    f = af.mixer @ np.array([0.28, 1e-4, 0.0, 0.0])
    assert f[2] > f[0] and f[3] > f[1] and f[2] == pytest.approx(f[3])
    f = af.mixer @ np.array([0.28, 0.0, 0.0, 1e-5])
    assert f[0] > f[1] and f[2] > f[3]  # yaw: M1 and M3 up, as the firmware's "+ yaw" motors


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.0])
def test_velocity_loop_tilts_towards_the_velocity_error(yaw: float) -> None:
    """A velocity error tilts the thrust axis towards it, whatever the heading; thrust rises with climb demand."""
    p, pid, sp = _params(), np.zeros(6), np.empty(3)
    velocity_pid(np.array([0.2, 0.0, 0.1]), np.zeros(3), pid, yaw, p, sp)
    roll, pitch, thrust = sp
    # thrust axis of R = Rz(yaw) Ry(pitch) Rx(roll), to first order: tilt (pitch, -roll) turned by yaw
    axis = np.array([math.cos(yaw) * pitch + math.sin(yaw) * roll, math.sin(yaw) * pitch - math.cos(yaw) * roll])
    np.testing.assert_allclose(axis, [0.2 * 0.436332 * (1 + 0.01 * 0.04), 0.0], rtol=1e-3, atol=1e-12)
    assert thrust > p.thrust_base
    assert pid[3] == pytest.approx(0.002)  # integral of the x error over one 10 ms step


def test_velocity_loop_limits_tilt_and_thrust() -> None:
    """Large errors saturate at the 20 deg tilt limit and the thrust range."""
    af = Airframe.from_config(QuadrotorConfig(), 9.81)
    p, up, down = _params(), np.empty(3), np.empty(3)
    velocity_pid(np.array([5.0, -5.0, 20.0]), np.zeros(3), np.zeros(6), 0.0, p, up)
    velocity_pid(np.array([0.0, 0.0, -20.0]), np.zeros(3), np.zeros(6), 0.0, p, down)
    np.testing.assert_allclose(np.abs(up[:2]), math.radians(20.0))
    assert up[2] == pytest.approx(4 * af.f_max) and down[2] == pytest.approx(ControllerConfig().thrust_min_n)


def test_watchdog_phases() -> None:
    """Fresh below 0.5 s, level from 0.5 s, motors cut from 2 s."""
    phases = watchdog_phase(np.array([0.0, 0.49, 0.5, 1.99, 2.0, 9.0]), ControllerConfig())
    assert phases.tolist() == [Watchdog.FRESH, Watchdog.FRESH, Watchdog.LEVEL, Watchdog.LEVEL, Watchdog.CUT,
                               Watchdog.CUT]


# -- failure modes in flight --------------------------------------------------------------


def _hovering(n: int = 1) -> tuple[QuadrotorDynamics, SwarmState, list[tuple[int, str]]]:
    """``n`` drones hovering at 1 m, 1 m apart, in calm air; crashes are collected in the list."""
    state = SwarmState.empty(n)
    state.position[:, 0] = np.arange(n) * 1.0
    state.position[:, 2] = 1.0
    crashes: list[tuple[int, str]] = []
    dyn = QuadrotorDynamics(DynamicsConfig(model=DynamicsKind.QUADROTOR, disturbances=CALM), state, 5,
                            lambda i, cause: crashes.append((i, cause)))
    for i in range(n):
        state.set_status(i, Status.FLYING)
        dyn.revive(i)
    return dyn, state, crashes


def _fly(dyn: QuadrotorDynamics, state: SwarmState, seconds: float, command: np.ndarray) -> np.ndarray:
    """Step ``seconds`` under a fixed command; returns the positions, tilts (deg) and thrusts per step."""
    est = TruthEstimator(state)
    rows = []
    for _ in range(round(seconds / dyn.cfg.step_s)):
        dyn.step(command, est)
        tilt = np.degrees(np.arccos(np.clip(1 - 2 * (state.attitude[:, 1] ** 2 + state.attitude[:, 2] ** 2), -1, 1)))
        rows.append(np.column_stack((state.position, tilt, dyn.record()["motor_thrust_total"])))
    return np.array(rows)


def test_watchdog_holds_then_levels_then_cuts_the_motors() -> None:
    """With setpoints gone, the last one is flown 0.5 s, then the drone levels, then at 2 s it falls."""
    dyn, state, crashes = _hovering()
    moving = np.array([[0.4, 0.0, 0.0]])
    _fly(dyn, state, 2.0, moving)
    state.set_status(0, Status.FAILED)
    dyn.fail(0, FailMode.FALL)
    log = _fly(dyn, state, 3.0, np.zeros((1, 3)))  # the firmware's commands no longer reach it
    tilt, thrust, z = log[:, 0, 3], log[:, 0, 4], log[:, 0, 2]
    assert tilt[:45].max() < 1.0 and log[45, 0, 0] - log[0, 0, 0] > 0.15  # still flying the last setpoint
    assert tilt[49] < 1.0 and tilt[60:190].max() < 0.5  # level after 0.5 s (it was level already)
    assert abs(z[190] - 1.0) < 0.05 and thrust[190] > 0.2  # holds its climb rate (zero) until 2 s
    assert thrust[205] < 0.5 * thrust[190] and z[-1] == 0.0  # motors cut, down on the floor
    assert crashes == [(0, "ground_impact")]


def test_watchdog_levels_a_tilted_drone() -> None:
    """A drone failing while accelerating sideways is tilted; 0.5 s later the watchdog levels it."""
    dyn, state, _ = _hovering()
    _fly(dyn, state, 0.3, np.array([[1.0, 0.0, 0.0]]))
    state.set_status(0, Status.FAILED)
    dyn.fail(0, FailMode.FALL)
    log = _fly(dyn, state, 1.5, np.zeros((1, 3)))
    tilt = log[:, 0, 3]
    assert tilt[:45].max() > 3.0  # the held setpoint keeps it accelerating
    assert tilt[100:].max() < 0.5  # levelled within half a second of the 0.5 s mark


def test_land_failure_descends_and_cuts_the_motors_on_the_floor() -> None:
    """Mode land: down at landing_speed_m_s, no crash, motors off once down."""
    dyn, state, crashes = _hovering()
    state.set_status(0, Status.FAILED)
    dyn.fail(0, FailMode.LAND)
    log = _fly(dyn, state, 5.0, np.zeros((1, 3)))
    vz = np.diff(log[:, 0, 2]) / 0.01
    assert np.median(vz[100:250]) == pytest.approx(-0.3, abs=0.02)
    assert log[-1, 0, 2] == 0.0 and log[-1, 0, 4] < 1e-3 and crashes == []


def test_revive_flies_again_from_the_floor() -> None:
    """A drone that landed after a failure takes off again once revived."""
    dyn, state, _ = _hovering()
    state.set_status(0, Status.FAILED)
    dyn.fail(0, FailMode.LAND)
    _fly(dyn, state, 5.0, np.zeros((1, 3)))
    state.set_status(0, Status.FLYING)
    dyn.revive(0)
    log = _fly(dyn, state, 3.0, np.array([[0.0, 0.0, 0.5]]))
    assert log[-1, 0, 2] > 0.8


def test_yaw_setpoint_is_held_by_default() -> None:
    """Drones hold the heading they started with."""
    dyn, state, _ = _hovering()
    _fly(dyn, state, 2.0, np.array([[0.3, 0.2, 0.0]]))
    assert abs(euler_zyx(state.attitude)[0, 2]) < 1e-3
