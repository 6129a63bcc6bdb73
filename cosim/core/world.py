"""One simulated world: the kernel, the swarm state and the processes that act on it.

Simultaneous events run in the order they were scheduled (SimPy is FIFO on
equal times), an order that depends only on the config and the seed, so runs
are reproducible. Scenario events are scheduled at build time, so they run
before anything else scheduled for the same instant. The exceptions (the
dynamics step, the swarm radio loop) are the tie rule of docs/architecture.md.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
import simpy

from cosim.config.models import DynamicsKind, EstimatorKind, EventConfig, EventKind, SimConfig, TxSchedule
from cosim.core import world_record
from cosim.core.kernel import call_every, run_until
from cosim.core.rng import stream
from cosim.core.scenario import InitialConditions, JoinSpec, initial_conditions
from cosim.core.state import Status, SwarmState
from cosim.core.world_record import DRONE_VARIABLES, NumericalError
from cosim.dynamics import Dynamics
from cosim.dynamics.kinematic import KinematicDynamics
from cosim.estimation import Estimator
from cosim.estimation.truth import TruthEstimator
from cosim.firmware import radio_loop
from cosim.firmware.app import SwarmFirmware
from cosim.firmware.coupling import TWO_PI
from cosim.firmware.radio_loop import RadioLoop
from cosim.io.recorder import Recorder, Variable
from cosim.radio.compiled import CompiledMedium
from cosim.radio.factory import make_medium

__all__ = ["DRONE_VARIABLES", "NumericalError", "World"]

EventSink = Callable[[float, int, str, str], None]
RADIO_PATHS = ("auto", "swarm", "per_event")


class World:
    """Builds and runs one simulation of ``cfg`` from root seed ``entropy``.

    ``compiled`` picks the compiled kernels (True) or the same kernels' source
    run interpreted (False, for debugging and coverage); ``None``: compiled when
    numba is installed. Both give the same numbers to rounding (tested).

    ``radio_path``: where the swarm's transmit timers and frame ends run:
    ``"swarm"``, the compiled swarm radio loop (:mod:`cosim.firmware.radio_loop`),
    ``"per_event"``, SimPy timers and medium listeners, or ``"auto"``, the loop
    where it can serve, decided at the first :meth:`run` (a frame listener
    subscribed by then keeps the per-event path). Both give the same numbers
    bit for bit (docs/architecture.md). ``"swarm"`` raises ValueError at the
    first run, with the reason, if the loop cannot serve.
    """

    def __init__(self, cfg: SimConfig, entropy: int, compiled: bool | None = None,
                 radio_path: str = "auto") -> None:
        if radio_path not in RADIO_PATHS:
            raise ValueError(f"radio_path must be one of {', '.join(RADIO_PATHS)}, got {radio_path!r}")
        self.cfg, self.entropy, self.compiled = cfg, entropy, compiled
        self._radio_path = radio_path
        self.radio_loop: RadioLoop | None = None
        self._loop_decided = False
        self._blocker: str | None = None
        self.ids = cfg.agent_ids()
        self.env = simpy.Environment()
        self.state = SwarmState.empty(len(self.ids))
        self.initial: InitialConditions = initial_conditions(cfg, entropy)
        self.state.position[:] = self.initial.position
        self.medium = make_medium(self.env, cfg.radio, self.state, stream(entropy, "radio.loss"), compiled)
        self.estimator = self._make_estimator()
        self.estimator.attach(self.env)
        self.firmware = SwarmFirmware(
            self.env, cfg, self.state, self.medium.transmit, self.estimator.position, entropy, compiled
        )
        self.medium.subscribe(self.firmware.on_frame)
        self.dynamics = self._make_dynamics()
        self.command = np.zeros((len(self.ids), 3))
        self._psi_rng = stream(entropy, "scenario.rejoin_psi")
        self._event_sinks: list[EventSink] = []
        self._schedule_scenario()
        call_every(self.env, cfg.dynamics.step_s, self._step_dynamics, last=True)

    def _make_estimator(self) -> Estimator:
        if self.cfg.estimator.model == EstimatorKind.TRUTH:
            return TruthEstimator(self.state)
        from cosim.estimation.lighthouse_estimator import LighthouseEstimator

        return LighthouseEstimator(self.cfg, self.state, self.entropy, compiled=self.compiled)

    def _make_dynamics(self) -> Dynamics:
        if self.cfg.dynamics.model == DynamicsKind.KINEMATIC:
            return KinematicDynamics(self.cfg.dynamics, self.state, self.compiled)
        from cosim.dynamics.quadrotor import QuadrotorDynamics

        return QuadrotorDynamics(self.cfg.dynamics, self.state, self.entropy, self._on_crash, self.compiled)

    def _on_crash(self, agent: int, cause: str) -> None:
        """The dynamics found ``agent`` crashed: it stops, and the event is recorded."""
        self.state.set_status(agent, Status.CRASHED)
        self.firmware.stop(agent)
        for sink in self._event_sinks:
            sink(self.env.now, agent, "crash", cause)

    # -- periodic processes ----------------------------------------------------------

    def call_every(self, period_s: float, action: Callable[[float], None]) -> None:
        """Run ``action(t)`` at t = 0, T, 2T, ... (see :func:`cosim.core.kernel.call_every`)."""
        call_every(self.env, period_s, action)

    def _step_dynamics(self, t: float) -> None:
        self.command = self.firmware.command(t)
        self.dynamics.step(self.command, self.estimator)

    def add_sampler(self, rate_hz: float, sink: Callable[[float, dict[str, np.ndarray]], None]) -> None:
        """Call ``sink(t, sample)`` at ``rate_hz`` from t = 0.

        The dynamics step of the same instant runs after it, so a sample holds the truth and the
        estimate of its own time t, at t = 0 and at any rate.
        """
        self.call_every(1.0 / rate_hz, lambda t: sink(t, self.sample(t)))

    def add_event_sink(self, sink: EventSink) -> None:
        """Call ``sink(t, agent, kind, detail)`` at every scenario event."""
        self._event_sinks.append(sink)

    def sample(self, t: float) -> dict[str, np.ndarray]:
        """The recorded state at ``t`` (see :func:`cosim.core.world_record.sample`)."""
        return world_record.sample(self, t)

    # -- the RunModel seam (cosim.core.model) ------------------------------------------------

    def variables(self) -> list[Variable]:
        """Root variables of the drone model, plus those the dynamics and estimator add."""
        extra = [v for part in self.recorded_parts() for v in part.recorded_variables()]
        return [*DRONE_VARIABLES, *extra]

    def attrs(self) -> dict[str, Any]:
        """Per-agent constants and the model variants, for the root attributes."""
        cfg = self.cfg
        attrs: dict[str, Any] = {
            "model": cfg.model.value, "tx_schedule": str(cfg.firmware.tx_schedule),
            "medium": cfg.radio.medium.value, "dynamics": cfg.dynamics.model.value,
            "estimator": cfg.estimator.model.value,
            "tx_period_s": self.initial.tx_period_s, "natural_frequency_hz": self.initial.frequency_hz,
            "clock_drift_ppm": self.initial.clock_drift_ppm,
        }
        if cfg.takeoff.landing_s > 0:  # replay flies up to here and lands the drones itself
            attrs["landing_start_s"] = cfg.duration_s - min(cfg.takeoff.landing_s, cfg.duration_s)
        for part in (self.firmware, self.dynamics, self.estimator, self.medium):
            if hasattr(part, "attrs"):  # which code ran; flight model and filter parameters; radio channels
                attrs.update(part.attrs())
        return {**attrs, **self.final_attrs()}

    def final_attrs(self) -> dict[str, Any]:
        """What only a run settles (the runner writes these again when it finishes): the radio path and why."""
        return {"radio_loop": self.radio_loop_name, "radio_loop_reason": self.radio_loop_reason}

    @property
    def radio_loop_name(self) -> str:
        """``radio_loop`` attribute: the path that runs (or, before the first run, would run with the listeners now)."""
        if self._loop_decided:
            return radio_loop.SWARM if self.radio_loop is not None else radio_loop.PER_EVENT
        return radio_loop.SWARM if self._loop_blocker() is None else radio_loop.PER_EVENT

    @property
    def radio_loop_reason(self) -> str:
        """``radio_loop_reason`` attribute: why that path (runs or would run)."""
        if self._radio_path != "auto":
            return f"requested (radio_path={self._radio_path!r})"
        blocker = self._blocker if self._loop_decided else self._loop_blocker()
        return "auto: the swarm loop serves this medium and firmware" if blocker is None else f"auto: {blocker}"

    def _loop_blocker(self) -> str | None:
        """Why the swarm loop will not run (None: it will)."""
        if self._radio_path == "per_event":
            return "radio_path='per_event'"
        return radio_loop.why_not(self.medium, self.firmware)

    def _decide_loop(self) -> None:
        self._loop_decided = True
        blocker = self._blocker = self._loop_blocker()
        if blocker is not None:
            if self._radio_path == "swarm":
                raise ValueError(f"radio_path='swarm' cannot serve: {blocker}")
            return
        assert isinstance(self.medium, CompiledMedium)
        self.radio_loop = RadioLoop(self.env, self.medium, self.firmware, self.state)
        self.firmware.use_loop(self.radio_loop)

    def expected_frames(self) -> float:
        """Frames at the nominal rates (the primary phase's for primary_phase)."""
        cfg = self.cfg
        primary = cfg.firmware.tx_schedule == TxSchedule.PRIMARY_PHASE
        rate = cfg.oscillator.natural_frequency_hz if primary else cfg.firmware.tx_rate_hz
        return len(self.ids) * rate * cfg.duration_s

    def attach_recorder(self, recorder: Recorder) -> None:
        """Record samples, frames and scenario events (see :func:`cosim.core.world_record.attach_recorder`)."""
        world_record.attach_recorder(self, recorder)

    @property
    def n_frames(self) -> int:
        """Frames sent so far."""
        return self.medium.n_frames

    @property
    def now(self) -> float:
        """Current simulated time, s."""
        return float(self.env.now)

    def recorded_parts(self) -> list[Any]:
        """Components that record variables of their own (``recorded_variables`` / ``record``)."""
        return [p for p in (self.dynamics, self.estimator) if hasattr(p, "recorded_variables")]

    # -- scenario -----------------------------------------------------------------------

    def _schedule_scenario(self) -> None:
        n0 = self.cfg.formation.n_drones
        self._at(0.0, lambda: self._start_all(n0))
        joins = iter(self.initial.joins)
        for event in sorted(self.cfg.events, key=lambda e: e.at_s):
            spec = next(joins) if event.kind == EventKind.JOIN else None
            self._at(event.at_s, partial(self._apply, event, spec))

    def _at(self, t: float, action: Callable[[], None]) -> None:
        self.env.timeout(t).callbacks.append(lambda _ev: action())

    def _start_all(self, n0: int) -> None:
        for i in range(n0):
            self._start(i, float(self.initial.theta[i]), float(self.initial.psi[i]))

    def _start(self, i: int, theta: float, psi: float) -> None:
        self.state.set_status(i, Status.FLYING)
        self.state.velocity[i] = 0.0
        self.dynamics.revive(i)
        ic = self.initial
        self.firmware.start(i, theta, psi, float(ic.frequency_hz[i]), float(ic.tx_period_s[i]))

    def _apply(self, event: EventConfig, join: JoinSpec | None) -> None:
        i = self.ids.index(event.drone)
        if event.kind == EventKind.FAIL:
            self.state.set_status(i, Status.FAILED)
            self.firmware.stop(i)
            self.dynamics.fail(i, event.mode)
            detail = event.mode.value
        elif event.kind == EventKind.LEAVE:
            self.state.set_status(i, Status.ABSENT)
            self.firmware.stop(i)
            detail = ""
        elif event.kind == EventKind.JOIN:
            assert join is not None
            if join.position is not None:
                self.state.position[i] = join.position
                self.state.version += 1
            self._start(i, join.theta, float(self._psi_rng.uniform(0.0, TWO_PI)))
            detail = f"theta={join.theta:.6f}"
        else:
            assert event.frequency_hz is not None
            # the same crystal times the new frequency: its drift applies to it too
            self.firmware.set_frequency(i, event.frequency_hz * float(self.initial.clock_rate[i]))
            detail = f"frequency_hz={event.frequency_hz}"
        for sink in self._event_sinks:
            sink(self.env.now, i, event.kind.value, detail)

    # -- running --------------------------------------------------------------------------

    def run(self, until_s: float) -> None:
        """Advance the kernel to ``until_s`` (:func:`cosim.core.kernel.run_until`); all ended frames are reported."""
        if not self._loop_decided:
            self._decide_loop()
        run_until(self.env, until_s)
        if self.radio_loop is not None:
            self.radio_loop.flush()
