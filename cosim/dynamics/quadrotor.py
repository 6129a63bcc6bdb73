"""6-DOF Crazyflie 2.1 flight: rigid body, firmware PID controller, disturbances, crashes.

:class:`QuadrotorDynamics` is the thin stateful shell over the pure maths in
:mod:`cosim.dynamics.rigid_body`, :mod:`cosim.dynamics.controller` and
:mod:`cosim.dynamics.disturbances`. Every ``step`` (``dynamics.step_s``, 100 Hz)
runs the velocity loop on the drones' estimates, then the 500 Hz attitude and
rate ticks with the plant, then advances attitude, velocity and position, and
finally applies ground contact and crash detection, for all drones at once.

What each drone does follows its status and failure mode
(:func:`cosim.dynamics.roles.make_plan`):

- flying: flies the firmware app's velocity setpoint;
- failed, ``land``: flies ``(0, 0, -landing_speed_m_s)``; its motors stop on the floor;
- failed, ``fall`` (setpoints stop): the watchdog holds the last setpoint, levels the
  drone after ``watchdog_level_s`` (keeping its climb rate) and cuts the motors after
  ``watchdog_cutoff_s``;
- crashed: motors off, it falls and rests on the floor;
- absent (not yet joined, or left): frozen where it is.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from cosim.config.models import DynamicsConfig, FailMode
from cosim.core.jit import Bound, code_name, use_compiled
from cosim.core.state import FloatArray, Status, SwarmState
from cosim.dynamics import PositionEstimate
from cosim.dynamics.controller import Gains, TickMaps
from cosim.dynamics.disturbances import Disturbances
from cosim.dynamics.quadrotor_kernel import step
from cosim.dynamics.quadrotor_state import Inputs, Params, Scratch, Swarm, params_struct, sparse_rows
from cosim.dynamics.rigid_body import LAYOUT, Airframe, euler_zyx, level_with_yaw, plant_tick_matrix
from cosim.dynamics.roles import Plan, make_plan
from cosim.io.recorder import Variable

CrashSink = Callable[[int, str], None]
_Z = LAYOUT

VARIABLES = (
    Variable("attitude_rpy", ("agent", "axis"), "f8", "rad", "true roll, pitch, yaw (ZYX Euler angles about x, y, z)"),
    Variable("body_rate", ("agent", "axis"), "f8", "rad s-1", "true body angular rate about body x, y, z"),
    Variable("motor_thrust_total", ("agent",), "f8", "N", "sum of the four motor thrusts"),
)


class QuadrotorDynamics:
    """Crazyflie 2.1 swarm flying the firmware's cascaded PID, integrated at ``cfg.step_s``.

    Parameters
    ----------
    cfg : dynamics config (``quadrotor``, ``controller``, ``disturbances`` sections).
    state : the swarm state, advanced in place.
    entropy : root seed of the disturbance streams.
    on_crash : ``on_crash(agent, cause)`` once per crash, cause ``ground_impact``, ``flip``
        or ``collision``; the drone's motors stop from then on.
    compiled : run :func:`cosim.dynamics.quadrotor_kernel.step` compiled (default: when numba is
        installed) or as plain Python.

    Raises
    ------
    ValueError
        If ``cfg.step_s`` is not a whole number of controller ticks.
    """

    def __init__(self, cfg: DynamicsConfig, state: SwarmState, entropy: int, on_crash: CrashSink,
                 compiled: bool | None = None) -> None:
        ticks = cfg.attitude_ticks()  # the config's rule: DynamicsConfig validates it
        self.cfg, self.state, self._on_crash = cfg, state, on_crash
        self.tick_s = cfg.step_s / ticks
        self.airframe = Airframe.from_config(cfg.quadrotor, cfg.gravity_m_s2)
        self.gains = Gains.from_config(cfg.controller, self.airframe, cfg.step_s)
        self.maps = TickMaps.build(plant_tick_matrix(_Z, self.airframe, self.tick_s), _Z, self.gains,
                                   self.airframe.mixer, self.tick_s, ticks, cfg.controller)
        n = state.n_agents
        self.z = np.zeros((n, _Z.width))
        self.velocity_pid = np.zeros((n, 6))  # velocity error and its integral, per axis
        self._yaw_sp_plus_pi = euler_zyx(state.attitude)[:, 2] + np.pi
        self.disturbances = Disturbances(cfg.disturbances, n, cfg.step_s, entropy)
        self.fail_mode: list[FailMode | None] = [None] * n
        self.crashed = np.zeros(n, dtype=bool)
        self.landed = np.zeros(n, dtype=bool)
        self._last_fresh = np.zeros(n)
        self._held = np.zeros((n, 3))  # the last setpoint of drones whose setpoints stopped
        self._last_command = self._held  # the command of the last step (not copied: see fail)
        self._steps = 0
        self._plan_key: tuple[int, int] = (-1, -1)
        self._plan_version = 0
        self._plan: Plan | None = None
        self.compiled = use_compiled(compiled)
        self._cos_flip = float(np.cos(cfg.quadrotor.flip_tilt_rad))
        self._swarm = Swarm(state.attitude, state.position, state.velocity, state.acceleration, state.body_rate,
                            self.z, self.velocity_pid, self.disturbances.gust, self._yaw_sp_plus_pi,
                            np.array([-np.inf]))
        level, off, frozen, live = (np.zeros(n, dtype=bool) for _ in range(4))
        self._inputs = Inputs(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 4)), level, off,
                              frozen, live, np.zeros(n))
        self._scratch = Scratch(np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)),
                                np.zeros((n * (n - 1) // 2, 2), dtype=np.int64), np.zeros(n, dtype=bool),
                                np.zeros(n, dtype=bool))
        self.params = self._params()
        kernel_params = params_struct(self.params) if self.compiled else self.params
        self._step = Bound(step, (self._swarm, self._inputs, self._scratch, kernel_params), self.compiled)

    # -- life cycle -------------------------------------------------------------------

    def fail(self, agent: int, mode: FailMode) -> None:
        """Agent ``agent``'s firmware has failed: from now on it lands or its setpoints stop."""
        self.fail_mode[agent] = mode
        self._last_fresh[agent] = (self._steps - 1) * self.cfg.step_s
        # the caller may refill its command buffer for the next step, but not before this
        self._held[agent] = self._last_command[agent]
        self._plan_version += 1

    def revive(self, agent: int) -> None:
        """Agent ``agent`` starts afresh: upright, at rest, controller reset (hovering if airborne)."""
        s = self.state
        self.fail_mode[agent] = None
        self.crashed[agent] = self.landed[agent] = False
        s.attitude[agent] = level_with_yaw(s.attitude[agent:agent + 1])[0]
        s.body_rate[agent] = 0.0
        s.velocity[agent] = 0.0
        self.set_yaw_setpoint(agent, float(euler_zyx(s.attitude[agent:agent + 1])[0, 2]))
        self.z[agent] = 0.0
        self.velocity_pid[agent] = 0.0
        if s.position[agent, 2] > 0.0:  # joining in the air: motors and thrust integrator at hover
            hover = self.airframe.hover_thrust_per_motor
            self.z[agent, _Z.f] = self.z[agent, _Z.f_cmd] = hover
            if self.gains.velocity_ki_z > 0.0:
                self.velocity_pid[agent, 5] = (4.0 * hover - self.gains.thrust_base) / self.gains.velocity_ki_z
        self._plan_version += 1

    def set_yaw_setpoint(self, agent: int, yaw_rad: float) -> None:
        """Make agent ``agent`` turn to and hold the heading ``yaw_rad`` (the firmware app never turns)."""
        if not np.isfinite(yaw_rad):
            raise ValueError(f"yaw_rad must be finite, got {yaw_rad}")
        self._yaw_sp_plus_pi[agent] = yaw_rad + np.pi

    @property
    def time_s(self) -> float:
        """The instant of the state the steps so far have left, s (``steps * step_s``)."""
        return self._steps * self.cfg.step_s

    @property
    def yaw_setpoint(self) -> FloatArray:
        """Heading each drone holds, (n,) rad (its heading when it started)."""
        return self._yaw_sp_plus_pi - np.pi

    # -- stepping -------------------------------------------------------------------------

    def step(self, command: FloatArray, estimate: PositionEstimate) -> None:
        """Advance all drones by ``cfg.step_s`` under the velocity ``command`` (n, 3), m/s, world frame."""
        plan = self._current_plan(self._steps * self.cfg.step_s)
        self._last_command = command
        inp, d = self._inputs, self.disturbances
        np.copyto(inp.v_sp, command if plan.simple else self._setpoints(command, plan))
        np.copyto(inp.v_est, estimate.velocity())
        kicks, noise = d.kicks(), d.motor_noise()
        if kicks is not None:
            np.copyto(inp.kick, kicks)
        if noise is not None:
            np.copyto(inp.motor_noise, noise)
        hits, below, flipped = self._step()
        if hits:
            for i, j in self._scratch.hits[:hits]:
                self._crash(int(i), "collision")
                self._crash(int(j), "collision")
        self._finish(plan, below, flipped)

    def _params(self) -> Params:
        """The constants of :func:`~cosim.dynamics.quadrotor_kernel.step`."""
        g, m, af, cfg = self.gains, self.maps, self.airframe, self.cfg
        forms, dt = af.gyro_forms, cfg.step_s
        return Params(
            gust_decay=self.disturbances.decay, dt=dt, kp=np.diag(g.velocity[:3]).copy(),
            ki=np.diag(g.velocity[3:]).copy(), out_low=g.output_low, out_high=g.output_high,
            thrust_base=g.thrust_base,
            gyro_coef=np.array([forms[5, 0], forms[6, 1], forms[1, 2]]),  # (1, 2), (2, 0), (0, 1) of omega omega^T
            squares=sparse_rows([m.step, m.first, m.tick, m.off, *m.rest[1:]]),
            demands=sparse_rows([m.demands, m.demand, *m.rest_demands[1:]]), mixer_t=m.mixer_t,
            torque_limit=m.torque_limit, cap=m.cap, ticks=m.ticks, i_low=g.integrator_low, i_high=g.integrator_high,
            inv_dt_mass=1.0 / (dt * af.mass), inv_mass=1.0 / af.mass, drag_dv=af.drag * (dt / af.mass),
            gravity_dv=-af.gravity * dt, wind_mean=self.disturbances.wind_mean,
            collide2=(2.0 * cfg.quadrotor.rotor_radius_m) ** 2, rotor=cfg.quadrotor.rotor_radius_m,
            tan_cone=float(np.tan(cfg.disturbances.downwash_half_angle_rad)),
            downwash_gain=cfg.disturbances.downwash_gain, downwash_dv=dt / af.mass,
            cos_flip=self._cos_flip, crash_speed=cfg.quadrotor.crash_speed_m_s)

    def _finish(self, plan: Plan, below: bool, flipped: bool) -> None:
        """Ground contact and flips after the step (an uncrashed drone ``below`` the floor, a live one ``flipped``)."""
        s = self.state
        if below:
            self._ground(plan)
        if flipped:
            self._flips(plan, self._scratch.R0[:, 2, 2])
        s.version += 1
        self._steps += 1

    def _current_plan(self, now: float) -> Plan:
        key = (self.state.status_version, self._plan_version)
        if self._plan is None or key != self._plan_key or now >= self._plan.until:
            crashed = self.crashed | (self.state.status == Status.CRASHED)
            self._plan = make_plan(self.state.status, crashed, self.fail_mode, self.landed, now - self._last_fresh,
                                   now, self.cfg.controller, self.airframe.f_max)
            self._plan_key = key
            self._swarm.margin[0] = -np.inf  # who counts in the pairs may have changed
            inp, plan = self._inputs, self._plan
            inp.level[:], inp.off[:], inp.frozen[:], inp.live[:] = plan.level, plan.off, plan.frozen, plan.live
            inp.f_high[:] = plan.f_high
        return self._plan

    def _setpoints(self, command: FloatArray, plan: Plan) -> FloatArray:
        """Velocity setpoints by role."""
        v_sp = np.where(plan.hold[:, None], self._held, command)
        v_sp[plan.land] = (0.0, 0.0, -self.cfg.landing_speed_m_s)
        return v_sp

    def _flips(self, plan: Plan, cos_tilt: FloatArray) -> None:
        for i in np.flatnonzero((cos_tilt < self._cos_flip) & plan.live):
            self._crash(int(i), "flip")

    def _ground(self, plan: Plan) -> None:
        """After the kernel stopped what reached the floor: too fast is a crash; upright drones level, landed cut."""
        on = np.flatnonzero(self._scratch.below)
        for i in np.flatnonzero(self._scratch.impact):
            self._crash(int(i), "ground_impact")
        upright = on[~self.crashed[on]]
        if upright.size:
            self.state.attitude[upright] = level_with_yaw(self.state.attitude[upright])
        landing = on[plan.land[on]]
        if landing.size:
            self.landed[landing] = True
            self._plan_version += 1

    def _crash(self, agent: int, cause: str) -> None:
        if self.crashed[agent]:
            return
        self.crashed[agent] = True
        self._plan_version += 1
        self._on_crash(agent, cause)

    # -- recording ----------------------------------------------------------------------

    def recorded_variables(self) -> list[Variable]:
        """Attitude (roll, pitch, yaw), body rates and total motor thrust of every drone."""
        return list(VARIABLES)

    def record(self) -> dict[str, FloatArray]:
        """Current values of :meth:`recorded_variables`, new arrays."""
        s = self.state
        return {
            "attitude_rpy": euler_zyx(s.attitude),
            "body_rate": s.body_rate.copy(),
            "motor_thrust_total": self.z[:, _Z.f].sum(axis=1),
        }

    def attrs(self) -> dict[str, Any]:
        """The full parameter set, as root attributes (``quadrotor_*``, ``controller_*``, ``disturbance_*``)."""
        cfg = self.cfg
        out: dict[str, Any] = {
            "quadrotor_integration": (
                f"fixed step {cfg.step_s} s; attitude/rate loops and motor lag exact per "
                f"{self.tick_s} s tick (linear between saturations); attitude by the step's rotation "
                "increment; velocity by the first-order tilted thrust impulse; trapezoidal position"
            ),
            "quadrotor_tick_s": self.tick_s,
            "quadrotor_step_code": code_name(self.compiled),
            "quadrotor_hover_thrust_per_motor_n": self.airframe.hover_thrust_per_motor,
            "quadrotor_collision_distance_m": 2.0 * cfg.quadrotor.rotor_radius_m,
        }
        for prefix, section in (("quadrotor", cfg.quadrotor), ("controller", cfg.controller),
                                ("disturbance", cfg.disturbances)):
            for key, value in section.model_dump().items():
                out[f"{prefix}_{key}"] = value
        return out
