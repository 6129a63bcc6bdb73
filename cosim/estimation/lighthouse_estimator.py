"""Lighthouse V2 + on-board EKF for every drone: the thin SimPy shell around the batched filter.

One kernel process ticks at the prediction rate (100 Hz). Each tick

1. resets the filter of every drone that has just started flying (the
   Crazyflie resets its estimator before take-off): position at the take-off
   spot, as swarm tools set ``kalman.initialX/Y/Z``, the firmware's initial
   covariance, the true attitude, the outlier gate open;
2. for each base station whose rotor swept since the last tick, measures all
   drones that see it at once: field of view, deck facing the station, no
   other drone in the way, the firmware's random throttle to 50 samples/s per
   drone; eight noisy angles per drone; outlier gate; one joint update;
3. samples every drone's IMU and predicts all flying drones at once (folding
   in the updates first).

Sweep times are exact (each rotor has its channel's period and a random
phase) and the truth is taken where the drone was at the sweep, but, as in the
firmware, the update lands on the state of the last prediction (up to 10 ms
older) before the next prediction carries it on: in motion the estimate leads
the truth by the speed times 0..10 ms (5 ms on average).

Timing: the dynamics step at ``t`` leaves the truth of ``t + step_s`` in the
state. The tick that estimates the instant ``T`` needs that truth (the IMU over
the step that ends at ``T``, the sweeps up to ``T``), so it runs at the end of
the dynamics instant ``T - step_s``, after every other event there
(:class:`_Late`). Between two dynamics steps the truth and the estimate are then
of the same instant, and anything that reads both (the recorder's samples) sees
them side by side; the firmware reads the estimate of the instant the radio
takes its positions from. The first tick (``T = 0``) runs first at ``t = 0``.

Drones that do not fly are neither predicted nor measured; their estimate
stays where it was. With ``sweep.geometry_error_*`` the drones use slightly
wrong base-station poses (drawn once per run) while the light follows the true ones.
"""

from __future__ import annotations

import numpy as np
import simpy
from simpy.events import NORMAL, EventPriority

from cosim.config.models import SimConfig
from cosim.core.jit import Bound, code_name, use_compiled
from cosim.core.rng import stream
from cosim.core.state import FloatArray, Status, SwarmState
from cosim.core.world_record import NumericalError
from cosim.estimation.draws import Draws
from cosim.estimation.ekf import POS, VEL, EkfParams
from cosim.estimation.imu import Imu, rotation
from cosim.estimation.kernels import Filter, Gate, ImuState, Sweeps, Throttle, Truth, tick
from cosim.estimation.lighthouse import (
    _GATE_ACCEPT,
    _GATE_WINDOW,
    GATE_UNIT_S,
    GATE_WINDOW_MAX,
    GATE_WINDOW_MIN,
    MIN_Q_DENOMINATOR,
    TAN_TILTS,
    BaseStation,
    deck_sensors,
    perturbed,
)
from cosim.io.recorder import Variable

THROTTLE_EVALUATION_S = 0.1  # lighthouse_throttle.c: evaluationIntervalMs
LATE = EventPriority(NORMAL + 1)  # SimPy priority: after the normal events of the same instant


class _Late(simpy.events.Timeout):
    """A timeout that fires after every normal event scheduled for its instant (SimPy orders by priority first)."""

    def __init__(self, env: simpy.Environment, delay: float) -> None:
        # Timeout's own initialisation, at priority LATE instead of NORMAL
        self.env, self.callbacks, self._value, self._delay, self._ok = env, [], None, delay, True
        env.schedule(self, LATE, delay)


class LighthouseEstimator:
    """Per-drone Lighthouse EKF estimates for the firmware and the controller.

    Parameters
    ----------
    cfg : the run; ``cfg.estimator.lighthouse`` configures it all.
    state : the true swarm state (read only).
    entropy : root seed; streams ``estimator.imu`` and ``estimator.lighthouse.{geometry,phase,noise,throttle}``.
    compiled : run :func:`cosim.estimation.kernels.tick` compiled (default: when numba is
        installed) or as plain Python.
    """

    def __init__(self, cfg: SimConfig, state: SwarmState, entropy: int, compiled: bool | None = None) -> None:
        lh = cfg.estimator.lighthouse
        n = state.n_agents
        self.state, self.cfg, self._ids = state, lh, cfg.agent_ids()
        self.compiled = use_compiled(compiled)
        self.params = EkfParams.from_config(lh.ekf, cfg.dynamics.gravity_m_s2)
        self.stations = [BaseStation.from_config(b) for b in lh.base_stations]
        geometry = stream(entropy, "estimator.lighthouse.geometry")
        # the poses the drones believe (exact unless a geometry error is configured)
        self._believed = [self._believe(s, geometry) for s in self.stations]
        self.sensors = deck_sensors(*lh.sweep.deck_size_m)
        self.imu = Imu(lh.imu, n, self.params.dt_s, stream(entropy, "estimator.imu"))
        phase = stream(entropy, "estimator.lighthouse.phase")
        next_sweep_s = np.array([phase.uniform(0.0, s.period_s) for s in self.stations])
        self._env: simpy.Environment | None = None
        self._step_s = cfg.dynamics.step_s
        self._time_s = 0.0
        # filter state of every drone; the prior before take-off is the formation spot
        self.x = np.zeros((n, 9))
        self.x[:, POS] = state.position
        self.P = np.tile(np.diag(self.params.P0), (n, 1, 1))
        self.q = state.attitude.copy()
        self.R = rotation(self.q)
        self._flying = np.zeros(n, dtype=bool)
        self._present = np.zeros(n, dtype=bool)
        self._status_seen = -1
        self._truth = Truth(np.zeros(1), state.attitude, state.acceleration, state.body_rate, state.position,
                            state.velocity, self._flying, self._present)
        self._tick = Bound(tick, self._tick_state(next_sweep_s, stream(entropy, "estimator.lighthouse.noise"),
                                                  stream(entropy, "estimator.lighthouse.throttle")), self.compiled)

    def _tick_state(self, next_sweep_s: FloatArray, noise: np.random.Generator,
                    throttle: np.random.Generator) -> tuple[Truth, ImuState, Sweeps, Throttle, Gate, Filter]:
        """The arguments of :func:`~cosim.estimation.kernels.tick`, made once (their arrays change in place)."""
        n, sweep, p, imu = self.state.n_agents, self.cfg.sweep, self.params, self.imu
        # at most this many sweeps fall into one tick
        sweeps = sum(int(p.dt_s // station.period_s) + 1 for station in self.stations)
        m = 2 * len(self.sensors)
        self._need = (12 * n, sweeps * n, sweeps * m * n)
        self._draws = (Draws(imu.rng.standard_normal, 64 * self._need[0]), Draws(throttle.random, 64 * self._need[1]),
                       Draws(noise.standard_normal, 64 * self._need[2]))
        normals, uniform, angles = self._draws
        imu_state = ImuState(normals.values, normals.at, imu.std, imu.accel_bias, imu.gyro_bias, np.empty((n, 3, 3)),
                             np.empty((n, 3)), np.empty((n, 3)))
        stations = Sweeps(next_sweep_s, np.array([s.period_s for s in self.stations]),
                          np.array([s.position for s in self.stations]), np.array([s.rotation for s in self.stations]),
                          np.array([s.position for s in self._believed]),
                          np.array([s.rotation for s in self._believed]), 0.5 * sweep.horizontal_fov_rad,
                          0.5 * sweep.vertical_fov_rad, sweep.occluder_radius_m, self.sensors, TAN_TILTS,
                          MIN_Q_DENOMINATOR, sweep.std_rad, angles.values, angles.at)
        # as after boot: the first sample finds a long quiet interval, so nothing is discarded at first
        th = Throttle(uniform.values, uniform.at, sweep.max_rate_hz, THROTTLE_EVALUATION_S, np.zeros(n),
                      np.full(n, -np.inf), np.full(n, -np.inf), np.zeros(n))
        self._gate = Gate(p.gate_m, 1.0 / p.sweep_var_rad2, np.full(n, GATE_WINDOW_MIN), np.zeros(n), _GATE_ACCEPT,
                          _GATE_WINDOW, GATE_WINDOW_MIN, GATE_WINDOW_MAX - GATE_WINDOW_MIN + 1, GATE_UNIT_S,
                          np.zeros(n), np.zeros(n))
        return self._truth, imu_state, stations, th, self._gate, Filter(self.x, self.P, self.q, self.R, p.dt_s,
                                                                         p.gravity_m_s2, p.Q)

    # -- the Estimator protocol ------------------------------------------------------------

    def position(self) -> FloatArray:
        """Position estimates, shape (n, 3), m (a live view: do not write)."""
        if self._status_seen != self.state.status_version:
            self._sync_status()
        return self.x[:, POS]

    def velocity(self) -> FloatArray:
        """Velocity estimates, world frame, shape (n, 3), m/s (a live view: do not write)."""
        if self._status_seen != self.state.status_version:
            self._sync_status()
        return self.x[:, VEL]

    def attach(self, env: simpy.Environment) -> None:
        """Tick at ``ekf.predict_rate_hz``: the estimate of ``T = k dt`` at the end of the instant ``T - step_s``.

        Times come from the tick count (no drift); when ``T - step_s`` is a whole number of
        dynamics steps it is computed as the dynamics compute their instants, so that the
        two land on the same floating-point time.
        """
        self._env = env
        dt, step = self.params.dt_s, self._step_s

        def at(k: int) -> float:
            raw = k * dt - step
            steps = round(raw / step)
            return steps * step if abs(steps * step - raw) <= 1e-9 * step else raw

        def tick(k: int) -> None:
            self._advance(k * dt)
            _Late(env, max(at(k + 1), 0.0) - env.now).callbacks.append(lambda _ev: tick(k + 1))

        env.timeout(0.0).callbacks.append(lambda _ev: tick(0))

    @property
    def time_s(self) -> float:
        """The instant the current estimates are of, s (that of the last prediction)."""
        return self._time_s

    # -- recording ----------------------------------------------------------------------------

    def recorded_variables(self) -> list[Variable]:
        """Estimates, variances and innovations, sampled with the truth."""
        return [
            Variable("position_est", ("agent", "axis"), "f8", "m", "EKF position estimate, world frame"),
            Variable("velocity_est", ("agent", "axis"), "f8", "m s-1", "EKF velocity estimate, world frame"),
            Variable("position_var", ("agent", "axis"), "f8", "m2", "EKF position variance (covariance diagonal)"),
            Variable("innovation_rms", ("agent",), "f8", "rad",
                     "RMS of the sweep-angle innovations fused since the previous sample (0 if none)"),
            Variable("fused_angles", ("agent",), "i4", "1", "sweep angles fused since the previous sample"),
        ]

    def attrs(self) -> dict[str, str]:
        """Which code ran the tick: compiled or as plain Python (they agree to rounding)."""
        return {"estimator_tick_code": code_name(self.compiled)}

    def record(self) -> dict[str, np.ndarray]:
        """Current values of :meth:`recorded_variables`; restarts the innovation statistics."""
        g = self._gate
        rms = np.sqrt(g.innovation_sq / np.maximum(g.innovation_n, 1.0))
        fused = g.innovation_n.astype(np.int32)
        g.innovation_sq[:] = 0.0
        g.innovation_n[:] = 0.0
        return {"position_est": self.x[:, POS].copy(), "velocity_est": self.x[:, VEL].copy(),
                "position_var": self.P[:, range(3), range(3)].copy(), "innovation_rms": rms,
                "fused_angles": fused}

    # -- the tick -----------------------------------------------------------------------------

    def _believe(self, station: BaseStation, rng: np.random.Generator) -> BaseStation:
        """The pose of ``station`` the drones use: off by the configured geometry error, if any."""
        sweep = self.cfg.sweep
        if sweep.geometry_error_m == 0.0 and sweep.geometry_error_rad == 0.0:
            return station
        return perturbed(station, rng.normal(0.0, sweep.geometry_error_m, 3),
                         rng.normal(0.0, sweep.geometry_error_rad, 3))

    def _now(self) -> float:
        return 0.0 if self._env is None else float(self._env.now)

    def _sync_status(self) -> None:
        """Reset the filters of drones that have just started flying."""
        s = self.state
        self._status_seen = s.status_version
        flying = s.status == Status.FLYING
        started = np.flatnonzero(flying & ~self._flying)
        if started.size:
            self.x[started] = 0.0
            self.x[started, POS] = s.position[started]
            self.P[started] = np.diag(self.params.P0)
            self.q[started] = s.attitude[started] / np.linalg.norm(s.attitude[started], axis=1)[:, None]
            self.R[started] = rotation(self.q[started])
            self._gate.window[started] = GATE_WINDOW_MIN
            self._gate.opening_s[started] = self._now()
        self._flying[:] = flying
        self._present[:] = s.status != Status.ABSENT  # who can block a line of sight

    def _advance(self, t: float) -> None:
        """The tick that estimates the instant ``t``: one call of :func:`~cosim.estimation.kernels.tick`."""
        self._time_s = t
        if self._status_seen != self.state.status_version:
            self._sync_status()
        for draws, k in zip(self._draws, self._need, strict=True):
            draws.reserve(k)
        self._truth.t[0] = t
        try:
            finite = self._tick()
        except ArithmeticError as exc:  # e.g. ZeroDivisionError: a singular innovation in the joint update
            raise self._failure(t, f"{type(exc).__name__} in the filter ({exc})") from None
        if not finite:
            raise self._failure(t, "the filter diverged")

    def _failure(self, t: float, why: str) -> NumericalError:
        """The run's end at ``t``: the first drone whose filter state, else covariance, is not finite.

        If both are finite (an exception before any value went bad), the flying drone whose
        estimate is farthest from its truth: the kernel does not say which drone it was updating.
        """
        for quantity, values in (("EKF state", self.x), ("EKF covariance", self.P.reshape(len(self.P), -1))):
            bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
            if bad.size:
                return NumericalError(f"t = {t:.6g} s: {quantity} of agent {self._ids[bad[0]]} is not finite ({why})")
        error = np.where(self._flying, np.linalg.norm(self.x[:, POS] - self.state.position, axis=1), -1.0)
        worst = int(np.argmax(error))
        return NumericalError(f"t = {t:.6g} s: EKF update of agent {self._ids[worst]} failed, its estimate "
                              f"{error[worst]:.3g} m from the truth (the farthest); {why}")
