"""The drone app, for all drones at once: phases, transmit timers, pulse handler.

Each drone keeps a primary phase theta (the one the swarm synchronises) and
a hidden phase psi that times its transmissions. Phases are stored as
``phase0`` at reference time ``t_ref`` per drone and advance at a constant
angular rate in between, so nothing has to tick: events happen only at
transmissions and receptions.

A drone acts only on what it hears: the pulse handler reads the decoded
payload and the receiver's own estimate of its position, never another
drone's state.

The methods here are the per-event path: SimPy timers per transmission and
a medium listener per frame. Where it applies, the World hands the timers and
the frame ends to the swarm radio loop (:mod:`cosim.firmware.radio_loop`),
which runs the same compiled kernels on these arrays between world events.
The flight command (take-off, altitude hold, landing) is in
:mod:`cosim.firmware.command`.

Transmit schedules
------------------
``primary_phase``: send when theta wraps (synchronised drones then collide).
``periodic_random``: independent periods ``T (1 + U(-s, s))`` and random offsets: pure ALOHA.
``dual_phase``: send when psi wraps; psi is desynchronised by ``firmware.desync_rule``:
``slotted`` (:mod:`cosim.firmware.slotted`, a self-organised slot grid) or the
midpoint family (``midpoint``, DESYNC, :func:`cosim.firmware.coupling.midpoint_shift`,
or a user's rule, :mod:`cosim.firmware.rules`) with a post-fire delay
(:func:`cosim.firmware.kernels.fire`).
``"package.module:function"``: a user's schedule (:mod:`cosim.firmware.rules`) gives
the delay to the next transmission from the phases; the bookkeeping is ``periodic_random``'s.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np
import simpy
from numpy.typing import NDArray

from cosim.analysis.theory import tdma_slots
from cosim.config.models import DesyncRule, SimConfig, Smoothing, TxSchedule
from cosim.core.jit import code_name, use_compiled
from cosim.core.rng import stream
from cosim.core.state import FloatArray, Status, SwarmState
from cosim.firmware import bound, kernels, rules
from cosim.firmware.command import FlightCommand
from cosim.firmware.coupling import TWO_PI, phase_at
from cosim.firmware.loop_state import as_struct
from cosim.firmware.payload import PULSE_BYTES, decode_pulse, encode_pulse
from cosim.firmware.slotted import NO_SENDER, SlottedDesync, empty_slots
from cosim.firmware.state import HIDDEN_DESYNC, PRIMARY, USER, new_drones, params
from cosim.radio.airtime import esb_airtime_s
from cosim.radio.medium import Frame
from cosim.radio.outcomes import Outcome

if TYPE_CHECKING:
    from cosim.firmware.radio_loop import RadioLoop

_DELIVERED = np.int8(Outcome.DELIVERED)
_FLYING = int(Status.FLYING)
Transmit = Callable[[int, bytes], object]
PositionSource = Callable[[], FloatArray]


def _entry(kernel: Any, compiled: bool) -> Any:
    """``kernel`` itself, or its interpreted source (``py_func``)."""
    return kernel if compiled else getattr(kernel, "py_func", kernel)


def rules_of(cfg: SimConfig) -> rules.RuleSet:
    """The four firmware rules ``cfg`` names (:func:`cosim.firmware.rules.rule_set`)."""
    fw = cfg.firmware
    return rules.rule_set(fw.phase_response, cfg.swarming.law, fw.desync_rule, fw.tx_schedule)


class SwarmFirmware:
    """Firmware state of every drone (:attr:`drones`, shaped ``(n_agents, ...)``) and its per-event path.

    Parameters
    ----------
    env : the kernel.
    cfg : the run's configuration.
    state : true swarm state (only ``status`` is read here).
    transmit : ``transmit(sender, payload)`` of the radio medium.
    position_estimate : returns the drones' own position estimates, shape (n, 3), m.
    entropy : root seed; the firmware draws from its own named streams.
    compiled : run the compiled kernels, else their interpreted source; ``None``: when numba is installed.
    """

    def __init__(
        self,
        env: simpy.Environment,
        cfg: SimConfig,
        state: SwarmState,
        transmit: Transmit,
        position_estimate: PositionSource,
        entropy: int,
        compiled: bool | None = None,
    ) -> None:
        n = state.n_agents
        self.compiled = use_compiled(compiled)
        self.env, self.cfg, self.state = env, cfg, state
        self._transmit, self._position = transmit, position_estimate
        fw, sw = cfg.firmware, cfg.swarming
        self.payload_bytes = fw.payload_bytes or PULSE_BYTES
        self.slotted = self._make_slotted(n, entropy)
        self.slots = self.slotted.state if self.slotted is not None else empty_slots()
        window = sw.smoothing_window if sw.smoothing == Smoothing.MOVING_AVERAGE else 1
        self.drones = d = new_drones(n, window)
        d.omega[:], d.tx_period[:] = TWO_PI * cfg.oscillator.natural_frequency_hz, 1.0 / fw.tx_rate_hz
        d.slot_s[:] = d.tx_period
        d.last_sender[:] = NO_SENDER
        self.params = params(cfg, self.slotted is not None)
        # what the kernels take: compiled, the same arrays as structrefs (one reference count per call, not per array)
        self.kernel_drones = as_struct(d) if self.compiled else d
        self.kernel_slots = as_struct(self.slots) if self.compiled else self.slots
        # the midpoint family's post-fire delays (named streams: building them or not changes no other numbers)
        hidden = self.params.schedule == HIDDEN_DESYNC
        self.dither_rngs = [stream(entropy, "firmware.dither", i) for i in range(n)] if hidden else []
        self.rules = rules_of(cfg)
        rule_kernels = bound.kernels_for(self.rules)
        self.loop_kernel = rule_kernels.run
        self._receive = _entry(rule_kernels.receive, self.compiled)
        self._arm_kernel, self._fire = _entry(rule_kernels.arm, self.compiled), _entry(rule_kernels.fire, self.compiled)
        self._own_pulse = _entry(kernels.own_pulse, self.compiled)
        self._pulse_phase = _entry(kernels.pulse_phase, self.compiled)
        self.flight = FlightCommand(cfg, d, position_estimate, self.compiled)
        self.n_sent = 0
        self.rearm_buffer = np.zeros(n, dtype=np.int64)  # receive writes the drones to rearm here
        self._loop: RadioLoop | None = None

    def _make_slotted(self, n: int, entropy: int) -> SlottedDesync | None:
        fw, radio = self.cfg.firmware, self.cfg.radio
        if fw.tx_schedule != TxSchedule.DUAL_PHASE or fw.desync_rule != DesyncRule.SLOTTED:
            return None
        slots = tdma_slots(1.0 / fw.tx_rate_hz, esb_airtime_s(self.payload_bytes, radio.data_rate), radio.ramp_up_s)
        rngs = [stream(entropy, "firmware.reslot", i) for i in range(n)]
        return SlottedDesync(np.full(n, 1.0 / fw.tx_rate_hz), slots, fw.desync_nack_rounds,
                             fw.desync_memory_periods, fw.desync_alpha, rngs)

    # -- what the swarm radio loop (cosim.firmware.radio_loop) runs on ---------------

    def use_loop(self, loop: RadioLoop) -> None:
        """Arm the transmit timers in ``loop`` from now on, rather than as SimPy timeouts."""
        self._loop = loop

    @property
    def armed(self) -> bool:
        """Whether any transmit timer was ever armed."""
        return bool(self.drones.token.any())

    @property
    def omega(self) -> FloatArray:
        """Angular frequency of each drone's primary phase, shape (n,), rad/s."""
        return self.drones.omega

    def position_estimate(self) -> FloatArray:
        """The drones' own position estimates, shape (n, 3), m."""
        return self._position()

    def attrs(self) -> dict[str, str]:
        """Which code handled the pulses, the desync rule and the rules' names."""
        fw = self.cfg.firmware
        attrs = {"firmware_code": code_name(self.compiled), "phase_response": str(fw.phase_response),
                 "swarming_law": str(self.cfg.swarming.law)}
        if fw.tx_schedule == TxSchedule.DUAL_PHASE:
            attrs["desync_rule"] = str(fw.desync_rule)
        return attrs

    # -- life cycle --------------------------------------------------------------

    def start(self, agent: int, theta_rad: float, psi_rad: float, frequency_hz: float, tx_period_s: float) -> None:
        """Switch drone ``agent`` on now: phases, frequencies, take-off, first transmit timer."""
        t, d = self.env.now, self.drones
        d.omega[agent] = TWO_PI * frequency_hz
        d.tx_period[agent] = tx_period_s
        d.theta0[agent], d.theta_t[agent] = theta_rad, t
        d.psi0[agent], d.psi_t[agent] = psi_rad, t
        for times in (d.last_fire, d.prev_fire, d.last_heard, d.prev_heard):
            times[agent] = -np.inf
        d.awaiting_next[agent] = False
        d.slot_s[agent] = tx_period_s
        d.last_sender[agent] = NO_SENDER
        if self.slotted is not None:
            # it listens for a whole period first, so that it knows which slots are taken
            self.slotted.start(agent, t + tx_period_s + (TWO_PI - psi_rad) / (TWO_PI / tx_period_s), tx_period_s)
        d.smoothed[agent], d.smooth_count[agent], d.smooth_gain[agent], d.smooth_ring[agent] = 0.0, 0, 1.0, 0.0
        d.velocity_xy[agent] = 0.0
        d.carrot_xy[agent] = self._position()[agent, :2]
        self.flight.take_off(agent, t, self._position()[agent, 2])
        d.swarm_from[agent] = t + self.cfg.takeoff.duration_s
        self._arm(agent)

    def stop(self, agent: int) -> None:
        """Drone ``agent`` stops transmitting and handling pulses (failed or gone)."""
        d = self.drones
        d.token[agent] += 1
        d.velocity_xy[agent] = 0.0
        d.swarm_from[agent] = np.inf

    def set_frequency(self, agent: int, frequency_hz: float) -> None:
        """Change the natural frequency of drone ``agent``'s primary phase from now on."""
        t, d = self.env.now, self.drones
        d.theta0[agent] += d.omega[agent] * (t - d.theta_t[agent])
        d.theta_t[agent] = t
        d.omega[agent] = TWO_PI * frequency_hz
        if self.params.schedule in (PRIMARY, USER):  # theta times (or may time) the transmissions
            self._arm(agent)

    # -- phases and commands -----------------------------------------------------

    def theta(self, t: float, out: FloatArray | None = None) -> FloatArray:
        """Primary phases at time ``t``, shape (n,), rad in [0, 2 pi) (written into ``out`` if given)."""
        d = self.drones
        return phase_at(d.theta0, d.omega, d.theta_t, t, np.empty_like(d.theta0) if out is None else out)

    def psi(self, t: float, out: FloatArray | None = None) -> FloatArray:
        """Phases that time the transmissions at ``t``, shape (n,), rad in [0, 2 pi) (into ``out`` if given)."""
        if self.cfg.firmware.tx_schedule == TxSchedule.PRIMARY_PHASE:
            return self.theta(t, out)
        d = self.drones
        return phase_at(d.psi0, TWO_PI / d.tx_period, d.psi_t, t, np.empty_like(d.psi0) if out is None else out)

    def command(self, t: float) -> FloatArray:
        """Velocity command of every drone at ``t``, shape (n, 3), m/s (see :class:`FlightCommand`)."""
        return self.flight(t)

    # -- transmit side (the per-event path) -----------------------------------------

    def _arm(self, agent: int) -> None:
        """(Re)schedule drone ``agent``'s next transmission (:func:`kernels.arm`); older timers become stale."""
        now = float(self.env.now)  # an int at t = 0: one compiled signature, not two
        delay = self._arm_kernel(agent, now, self.kernel_drones, self.params, self.kernel_slots)
        token = int(self.drones.token[agent])
        if self._loop is not None:
            self._loop.push_timer(agent, token, now + delay)
            return
        timer = self.env.timeout(delay)
        timer.callbacks.append(partial(self._on_timer, agent, token))

    def _on_timer(self, agent: int, token: int, _event: simpy.Event) -> None:
        d = self.drones
        if token != d.token[agent] or self.state.status[agent] != _FLYING:
            return
        t = float(self.env.now)
        u = self.dither_rngs[agent].random() if self.dither_rngs else 0.0
        if not self._fire(agent, t, u, self.kernel_drones, self.params, self.kernel_slots):  # slotted: re-slotted
            self._count_reslots(1)
            self._arm(agent)
            return
        self._send(agent, t)
        if self.cfg.swarming.count_own_pulse and d.swarm_from[agent] <= t:
            # The drone's own slot counts as a zero displacement, as the self term in
            # O'Keeffe's (1/N) sum: otherwise the neighbour heard just before it would
            # be held through its slot and weigh double.
            self._own_pulse(agent, self._position(), self.kernel_drones, self.params)
        self._arm(agent)

    def _count_reslots(self, count: int) -> None:
        assert self.slotted is not None
        self.slotted.n_reslots += count
        self.slotted.refill()

    def _send(self, agent: int, t: float) -> None:
        d = self.drones
        theta = self._pulse_phase(agent, t, self.kernel_drones)
        x, y, z = self._position()[agent]
        payload = encode_pulse(agent, int(d.last_sender[agent]), float(theta), float(x), float(y), float(z),
                               self.payload_bytes)
        self.n_sent += 1
        self._transmit(agent, payload)

    # -- receive side -------------------------------------------------------------

    def on_frame(self, frame: Frame, outcomes: NDArray[np.int8]) -> None:
        """Medium listener: the drones that decoded ``frame`` run :func:`kernels.receive` and are rearmed."""
        idx = np.flatnonzero(outcomes == _DELIVERED)
        if idx.size == 0:
            return
        pulse = decode_pulse(frame.payload)
        # The frame's length fixes its ramp + airtime, so a receiver can date the send exactly.
        n_rearm, reslots = self._receive(idx, float(self.env.now), frame.t_request, pulse.theta_rad, pulse.x_m,
                                         pulse.y_m, pulse.sender, pulse.pred, self._position(), self.kernel_drones,
                                         self.params, self.kernel_slots, self.rearm_buffer)
        if reslots:
            self._count_reslots(reslots)
        for agent in self.rearm_buffer[:n_rearm].tolist():
            self._arm(agent)
