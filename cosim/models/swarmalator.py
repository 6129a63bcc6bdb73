"""O'Keeffe, Hong & Strogatz (2017) swarmalators: the continuous reference model, in 2-D or 3-D.

``x_i' = (1/N) sum_{j != i} [u_ij (A + J cos(theta_j - theta_i)) - B u_ij / |x_j - x_i|]``,
``theta_i' = omega_i + (K/N) sum_{j != i} sin(theta_j - theta_i) / |x_j - x_i|``,
with ``u_ij = (x_j - x_i) / |x_j - x_i|`` (no self-propulsion: ``v_i = 0``). The
right-hand side is vectorised over all pairs; ``scipy.integrate.solve_ivp``
integrates it in segments with dense output, which the sampler evaluates at
``record.sample_rate_hz``. Units are SI (see :mod:`cosim.config.reference_models`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import simpy
from scipy.integrate import solve_ivp

from cosim.config.models import Model, SimConfig
from cosim.core import interrupt
from cosim.core.kernel import call_every, run_until
from cosim.core.rng import stream
from cosim.core.state import FloatArray, Status
from cosim.core.world import DRONE_VARIABLES
from cosim.core.world_record import NumericalError, check_finite
from cosim.firmware.coupling import TWO_PI, wrap_phase
from cosim.io.recorder import Recorder, Variable

VARIABLES = tuple(v for v in DRONE_VARIABLES if v.name in ("position", "velocity", "phase", "status"))
SEGMENT_SAMPLES = 64
"""Sample periods integrated per ``solve_ivp`` call (bounds the dense output kept in memory)."""


def swarmalator_rhs(
    x: FloatArray, theta: FloatArray, omega: FloatArray, a: float, b: float, j: float, k: float
) -> tuple[FloatArray, FloatArray]:
    """Velocities and phase rates of all swarmalators.

    Parameters
    ----------
    x : ndarray, shape (n, d), positions, m (d = 2 or 3).
    theta : ndarray, shape (n,), phases, rad.
    omega : ndarray, shape (n,), natural angular frequencies, rad/s.
    a, j : attraction and like-attracts-like strengths, m/s.
    b : repulsion strength, m^2/s.
    k : phase coupling, rad m/s.

    Returns
    -------
    xdot : ndarray, shape (n, d), m/s.
    thetadot : ndarray, shape (n,), rad/s.

    Notes
    -----
    Squared distances come from the Gram matrix of the positions about their
    centroid (one matrix product instead of an (n, n, d) difference array);
    the cancellation error, about 1e-16 r^2 for a swarm of radius r, only
    matters for pairs far closer than the repulsion lets them come. The
    pair sums are matrix products too:
    ``sum_j w_ij (x_j - x_i) = (W x)_i - x_i sum_j w_ij``, and
    ``cos`` / ``sin`` of phase differences come from outer products.
    """
    n = x.shape[0]
    xc = x - x.mean(axis=0)
    sq = np.einsum("id,id->i", xc, xc)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (xc @ xc.T)
    np.maximum(d2, np.finfo(float).tiny, out=d2)
    inv = 1.0 / np.sqrt(d2)
    np.fill_diagonal(inv, 0.0)  # no self term
    c, s = np.cos(theta), np.sin(theta)
    cos_d = np.outer(c, c) + np.outer(s, s)  # cos(theta_j - theta_i)
    sin_d = np.outer(c, s) - np.outer(s, c)  # sin(theta_j - theta_i), row i, column j
    w = inv * (a + j * cos_d - b * inv)
    xdot = (w @ xc - w.sum(axis=1)[:, None] * xc) / n
    thetadot = omega + (k / n) * np.einsum("ij,ij->i", sin_d, inv)
    return xdot, thetadot


class SwarmalatorModel:
    """O'Keeffe's swarmalators as a :class:`cosim.core.model.RunModel`, built from ``cfg.swarmalator``.

    Records position (z = 0 in 2-D), velocity, phase and status (always flying)
    under the drone model's names and units; it has no radio (no frames).

    Raises
    ------
    ValueError
        If ``cfg.model`` is not ``swarmalator``.
    """

    def __init__(self, cfg: SimConfig, entropy: int) -> None:
        if cfg.model != Model.SWARMALATOR:
            raise ValueError(f"SwarmalatorModel needs model = 'swarmalator', got {cfg.model.value!r}")
        self.cfg, self.p = cfg, cfg.swarmalator
        p = self.p
        self.ids = p.agent_ids()
        self.env = simpy.Environment()
        half = p.initial_box_m / 2
        x0 = stream(entropy, "swarmalator.position").uniform(-half, half, size=(p.n, p.dims))
        theta0 = stream(entropy, "swarmalator.phase").uniform(0.0, TWO_PI, size=p.n)
        spread = stream(entropy, "swarmalator.frequency").uniform(-1.0, 1.0, size=p.n) * p.frequency_spread_hz
        self.frequency_hz: FloatArray = p.natural_frequency_hz + spread
        self._omega = TWO_PI * self.frequency_hz
        self._nd = p.n * p.dims
        self._period_s = 1.0 / cfg.record.sample_rate_hz
        # segments end at the configured duration, however the run is sliced (cosim.core.runner.run_in_slices)
        self._horizon_s = cfg.duration_s
        self._dense: Callable[[float], FloatArray] | None = None
        self._t_start = self._t_end = 0.0
        self._y_end: FloatArray = np.concatenate((x0.ravel(), theta0))

    # -- the ODE -----------------------------------------------------------------------

    def rhs(self, _t: float, y: FloatArray) -> FloatArray:
        """``dy/dt`` of the state ``y = (x.ravel(), theta)``, shape (n (d + 1),)."""
        p = self.p
        interrupt.check()  # a stiff segment can take minutes: a recorded SIGINT / SIGTERM stops it here
        # an overflow or a coincidence shows as a non-finite state, which state() reports with agent and time
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            xdot, thetadot = swarmalator_rhs(
                y[: self._nd].reshape(p.n, p.dims), y[self._nd:], self._omega, p.a, p.b, p.j, p.k
            )
        return np.concatenate((xdot.ravel(), thetadot))

    def state(self, t: float) -> FloatArray:
        """The state vector at ``t`` (within the run's horizon), integrating further if needed.

        Raises
        ------
        NumericalError
            If the integrator fails or the state stops being finite, naming the agent, the quantity and the time.
        ValueError
            If ``t`` lies before the segment kept (the sampler only moves forward).
        """
        while t > self._t_end:
            t0 = self._t_end
            t1 = min(max(t, t0 + SEGMENT_SAMPLES * self._period_s), max(self._horizon_s, t))
            sol = solve_ivp(self.rhs, (t0, t1), self._y_end, method=self.p.method, rtol=self.p.rtol,
                            atol=self.p.atol, dense_output=True)
            if not sol.success or not np.isfinite(sol.y[:, -1]).all():
                raise self._blow_up(float(sol.t[-1]), sol.y[:, -1], str(sol.message))
            self._dense, self._t_start, self._t_end, self._y_end = sol.sol, t0, t1, sol.y[:, -1]
        if t == self._t_end or self._dense is None:
            return self._y_end
        if t < self._t_start:
            raise ValueError(f"state at t = {t} s is before the current segment [{self._t_start}, {self._t_end}] s")
        return self._dense(t)

    def _blow_up(self, t: float, y: FloatArray, message: str) -> NumericalError:
        """The failure at ``t``: the first agent whose position (else phase) is not finite, else the farthest."""
        p = self.p
        x, theta = y[: self._nd].reshape(p.n, p.dims), y[self._nd:]
        for name, values in (("position", x), ("phase", theta.reshape(p.n, 1))):
            bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
            if bad.size:
                return NumericalError(f"t = {t:.6g} s: {name} of agent {self.ids[bad[0]]} is not finite "
                                      f"({values[bad[0]].tolist()}); the integrator says: {message}")
        far = int(np.argmax(np.abs(x).max(axis=1)))
        return NumericalError(f"t = {t:.6g} s: position of agent {self.ids[far]} diverges ({x[far].tolist()}); "
                              f"the integrator says: {message}")

    def sample(self, t: float) -> dict[str, np.ndarray]:
        """Recorded variables at ``t``: position and velocity (n, 3), phase and status (n,)."""
        p = self.p
        y = self.state(t)
        ydot = self.rhs(t, y)
        position, velocity = np.zeros((p.n, 3)), np.zeros((p.n, 3))
        position[:, : p.dims] = y[: self._nd].reshape(p.n, p.dims)
        velocity[:, : p.dims] = ydot[: self._nd].reshape(p.n, p.dims)
        status = np.full(p.n, Status.FLYING, dtype=np.int8)
        values: dict[str, np.ndarray] = {"position": position, "velocity": velocity, "phase": wrap_phase(y[self._nd:]),
                                         "status": status}
        check_finite(self.ids, t, values)
        return values

    # -- the RunModel seam (cosim.core.model) --------------------------------------------------

    def variables(self) -> list[Variable]:
        """position, velocity, phase and status, as in the drone model."""
        return list(VARIABLES)

    def attrs(self) -> dict[str, Any]:
        """Model parameters and the per-agent natural frequencies (Hz)."""
        p = self.p
        return {
            "model": Model.SWARMALATOR.value, "medium": "none", "dims": p.dims,
            "swarmalator_a": p.a, "swarmalator_b": p.b, "swarmalator_j": p.j, "swarmalator_k": p.k,
            "integrator": p.method, "rtol": p.rtol, "atol": p.atol, "natural_frequency_hz": self.frequency_hz,
        }

    def expected_frames(self) -> float:
        """No radio: 0."""
        return 0.0

    def attach_recorder(self, recorder: Recorder) -> None:
        """Record samples at ``record.sample_rate_hz``."""
        self.call_every(self._period_s, lambda t: recorder.sample(t, self.sample(t)))

    def call_every(self, period_s: float, action: Callable[[float], None]) -> None:
        """Call ``action(t)`` every ``period_s`` of simulated time from t = 0."""
        call_every(self.env, period_s, action)

    def run(self, until_s: float) -> None:
        """Advance to ``until_s`` (see :func:`cosim.core.kernel.run_until`)."""
        run_until(self.env, until_s)

    @property
    def n_frames(self) -> int:
        """No radio: 0."""
        return 0

    @property
    def now(self) -> float:
        """Current simulated time, s."""
        return float(self.env.now)
