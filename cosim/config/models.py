"""Typed configuration models: the single home of every default and constraint.

A run is described by one TOML file that validates into :class:`SimConfig`.
Models are strict (no type coercion except int -> float), frozen and reject
unknown keys. Units are SI and carried in the key names (``_s``, ``_m``,
``_hz``, ``_dbm``, ``_db``).
"""

from __future__ import annotations

from typing import Annotated, Final, Literal

from pydantic import Field, ValidationInfo, model_validator

from cosim.config.base import (
    MAX_COORDINATE_M,
    AgentId,
    Cfg,
    Lax,
    Length,
    NonNegFloat,
    PositiveFloat,
    Probability,
    SignedFloat,
    Size2,
    Vec2,
    Vec3,
    check_ge_agents,
)
from cosim.config.estimation import LighthouseConfig
from cosim.config.events import WRITTEN_DURATION, EventConfig, check_inside, check_timeline
from cosim.config.flight import ControllerConfig, DisturbanceConfig, QuadrotorConfig
from cosim.config.reference_models import PulseCoupledConfig, SwarmalatorConfig
from cosim.config.user_rules import DesyncRuleName, LawRule, PhaseResponseRule, TxScheduleRule
from cosim.config.variants import (
    ChannelAssignment,
    CouplingStart,
    Culling,
    DataRate,
    DesyncRule,
    DynamicsKind,
    EstimatorKind,
    EventKind,
    FailMode,  # noqa: F401  (re-exported: the dynamics import it from here)
    FormationKind,
    MediumKind,
    Model,
    PhaseResponse,
    SetpointMode,
    Smoothing,
    SwarmingLaw,
    TxSchedule,
)
from cosim.firmware.payload import MAX_PULSE_BYTES, PULSE_BYTES

SCHEMA_VERSION: Final = 1


class FormationConfig(Cfg):
    """Where the drones stand before take-off (on the ground unless ``altitude_m`` > 0).

    ``placement_error_m``: each drone stands off its spot by a normal draw of
    this standard deviation per horizontal axis (drones placed by hand).
    """

    kind: Lax[FormationKind] = FormationKind.QUINCUNX
    count: Annotated[int, Field(ge=1, le=100_000)] = 5
    spacing_m: Annotated[float, Field(gt=0, le=1000)] = 1.0
    center_m: Vec2 = [0.0, 0.0]
    altitude_m: Annotated[float, Field(ge=0, le=MAX_COORDINATE_M)] = 0.0
    box_m: Size2 = [4.0, 4.0]
    placement_error_m: NonNegFloat = 0.0
    positions_m: list[Vec3] | None = None
    ids: list[AgentId] | None = None

    @model_validator(mode="after")
    def _check(self) -> FormationConfig:
        if self.kind == FormationKind.EXPLICIT:
            if not self.positions_m:
                raise ValueError("kind 'explicit' needs positions_m, a list of [x, y, z] in metres")
        elif self.positions_m is not None:
            raise ValueError(f"positions_m is only used with kind 'explicit' (kind is {self.kind.value!r})")
        if self.kind == FormationKind.QUINCUNX and self.count != 5:
            raise ValueError(f"a quincunx has exactly 5 drones (got count={self.count})")
        if self.ids is not None:
            n = len(self.positions_m) if self.positions_m else self.count
            if len(self.ids) != n:
                raise ValueError(f"ids must name all {n} drones of the formation (got {len(self.ids)})")
            if len(set(self.ids)) != len(self.ids):
                raise ValueError(f"ids must be unique (got {self.ids})")
        return self

    @property
    def n_drones(self) -> int:
        """Number of drones the formation places."""
        return len(self.positions_m) if self.positions_m else self.count


class TakeoffConfig(Cfg):
    """Take-off together: climb to ``altitude_m`` over ``duration_s``, then start swarming.

    With ``landing_s`` > 0 the swarm stops swarming and lands together during
    the last ``landing_s`` of the run (the whole run if it is shorter),
    descending at a constant rate.
    """

    altitude_m: Length = 1.0
    duration_s: NonNegFloat = 2.0
    landing_s: NonNegFloat = 0.0


class OscillatorConfig(Cfg):
    """The primary phase theta that the swarm synchronises."""

    natural_frequency_hz: Annotated[float, Field(gt=0, le=1000)] = 1.0
    frequency_spread_hz: NonNegFloat = 0.0
    coupling_k: Annotated[float, Field(ge=-3.2, le=3.2)] = 0.05
    initial_phases_rad: list[Annotated[float, Field(ge=0, lt=6.283185307179586)]] | None = None
    # std of each drone's crystal error, applied to theta's frequency and the transmit period alike
    clock_drift_ppm: Annotated[float, Field(ge=0, le=10_000)] = 0.0
    coupling_from: Lax[CouplingStart] = CouplingStart.SWITCH_ON

    @model_validator(mode="after")
    def _check(self) -> OscillatorConfig:
        if self.frequency_spread_hz >= self.natural_frequency_hz:
            raise ValueError(f"frequency_spread_hz ({self.frequency_spread_hz}) must be below "
                             f"natural_frequency_hz ({self.natural_frequency_hz}): frequencies are drawn "
                             "uniformly within natural_frequency_hz +- frequency_spread_hz")
        return self


class SwarmingConfig(Cfg):
    """Per-pulse swarming law ``u (A + J cos dtheta) - B u / |dx|`` and its setpoint mapping.

    The displacement is in model units; ``length_scale_m`` converts to metres.
    ``setpoint = "position"``: each pulse moves the drone's position setpoint by
    ``position_gain * length_scale_m`` times the smoothed displacement (kept
    within ``max_lead_m`` of the drone), and the firmware's position loop
    (``position_loop_gain_per_s``) flies to it; every pulse counts equally, as
    in an asynchronous Euler step of O'Keeffe's ODE.
    ``setpoint = "position_step"``: each pulse sets the position setpoint to the
    drone's own estimate plus ``position_gain * length_scale_m`` times the
    smoothed displacement (kept within ``max_lead_m``): the paper's
    ``x_new = x + displacement``, flown by the same position loop.
    ``setpoint = "velocity"``: the smoothed displacement times
    ``velocity_gain_per_s * length_scale_m`` is a velocity setpoint held until
    the next pulse, so a pulse counts in proportion to how long it is held.
    Both are clipped to ``max_speed_m_s``. With ``count_own_pulse`` a drone's own
    transmission enters its smoother as a zero displacement (the self term of
    the mean), so that every slot of the transmit cycle counts once.
    """

    a: SignedFloat = 1.0
    b: NonNegFloat = 3.0
    j: SignedFloat = 0.8
    length_scale_m: PositiveFloat = 0.5
    setpoint: Lax[SetpointMode] = SetpointMode.VELOCITY
    count_own_pulse: bool = True
    position_gain: NonNegFloat = 0.05
    max_lead_m: PositiveFloat = 0.3
    position_loop_gain_per_s: PositiveFloat = 2.0
    velocity_gain_per_s: NonNegFloat = 2.0
    max_speed_m_s: PositiveFloat = 0.5
    min_distance_m: PositiveFloat = 0.05
    smoothing: Lax[Smoothing] = Smoothing.EXPONENTIAL
    smoothing_alpha: Annotated[float, Field(gt=0, le=1)] = 0.8
    smoothing_window: Annotated[int, Field(ge=1, le=1000)] = 10
    law: LawRule = SwarmingLaw.SWARMALATOR  # or "package.module:function" (cosim.firmware.rules)


class FirmwareConfig(Cfg):
    """When a drone transmits, and how its hidden (transmit) phase desynchronises."""

    tx_schedule: TxScheduleRule = TxSchedule.DUAL_PHASE  # or "package.module:function" (cosim.firmware.rules)
    # a drone cannot hand more than ~1500 frames/s to its radio (syslink, crazyflie.md §1)
    tx_rate_hz: Annotated[float, Field(gt=0, le=1500)] = 10.0
    tx_period_spread: Annotated[float, Field(ge=0, lt=1)] = 0.05
    # midpoint by default: with slotted, configs/n5_quincunx.toml's seed 1 is still in no pentagon
    # when the landing starts (the quincunx escape is a chaotic function of the pulse timing)
    desync_rule: DesyncRuleName = DesyncRule.MIDPOINT
    # the phase response to a heard pulse; any rule may be "package.module:function" (cosim.firmware.rules)
    phase_response: PhaseResponseRule = PhaseResponse.SINE
    desync_alpha: Annotated[float, Field(gt=0, le=1)] = 0.5
    # midpoint rule: the post-fire delay U(0, f x slot)
    desync_dither_fraction: Annotated[float, Field(ge=0, le=0.5)] = 0.1
    # slotted rule: unacknowledged rounds before a re-slot; periods after which an unheard sender is forgotten
    desync_nack_rounds: Annotated[int, Field(ge=1, le=100)] = 3
    desync_memory_periods: Annotated[float, Field(gt=0, le=1000)] = 5.0
    # the pulse padded to this many P2P data bytes (None: its layout, cosim.firmware.payload)
    payload_bytes: Annotated[int, Field(ge=PULSE_BYTES, le=MAX_PULSE_BYTES)] | None = None
    altitude_gain_per_s: PositiveFloat = 2.0


class GilbertElliottConfig(Cfg):
    """Bursty loss: a two-state (good/bad) continuous-time Markov chain per directed link.

    The chain stays good for an exponential time of mean ``mean_good_s``, bad for
    one of mean ``mean_bad_s``; a frame is lost with ``loss_good`` or ``loss_bad``.
    """

    mean_good_s: PositiveFloat
    mean_bad_s: PositiveFloat
    loss_good: Probability = 0.0
    loss_bad: Probability = 1.0


class RadioConfig(Cfg):
    """The shared P2P channel: Enhanced ShockBurst frames, no ACK, no carrier sense.

    Medium fidelity (all off by default): ``capture_threshold_db`` (None: any
    audible overlap destroys a frame; else it survives when its power exceeds the
    sum of the audible interferers' by that many dB), log-normal shadowing per
    unordered link (``shadowing_sigma_db``; static, or varying over
    ``shadowing_coherence_s``), Gilbert-Elliott bursty loss per directed link,
    ``n_channels`` channels (drones on different channels neither hear nor
    disturb each other). ``culling`` restricts each frame's work to the drones
    that can be in range (a k-d tree with ``culling_margin_m`` of slack).
    """

    medium: Lax[MediumKind] = MediumKind.PHYSICAL
    data_rate: Lax[DataRate] = DataRate.R2M
    ramp_up_s: NonNegFloat = 130e-6
    tx_power_dbm: Annotated[float, Field(ge=-40, le=20)] = 0.0
    sensitivity_dbm: Annotated[float, Field(ge=-130, le=0)] | None = None
    path_loss_exponent: Annotated[float, Field(ge=1, le=6)] = 2.0
    reference_loss_db: NonNegFloat = 40.05
    reference_distance_m: PositiveFloat = 1.0
    loss_probability: Probability = 0.0
    capture_threshold_db: Annotated[float, Field(ge=-30, le=60)] | None = None
    shadowing_sigma_db: Annotated[float, Field(ge=0, le=30)] = 0.0
    shadowing_coherence_s: PositiveFloat | None = None
    gilbert_elliott: GilbertElliottConfig | None = None
    n_channels: Annotated[int, Field(ge=1, le=126)] = 1
    channel_assignment: Lax[ChannelAssignment] = ChannelAssignment.ROUND_ROBIN
    culling: Lax[Culling] = Culling.AUTO
    culling_margin_m: PositiveFloat = 1.0

    @model_validator(mode="after")
    def _check(self) -> RadioConfig:
        used = self.fidelity_options
        if self.medium == MediumKind.IDEAL and used:
            raise ValueError(f"{', '.join(used)} only apply to medium 'physical' (medium is 'ideal')")
        return self

    @property
    def fidelity_options(self) -> list[str]:
        """The medium fidelity options that are on (capture, shadowing, bursty loss, channels)."""
        on = {
            "capture_threshold_db": self.capture_threshold_db is not None,
            "shadowing_sigma_db": self.shadowing_sigma_db > 0,
            "gilbert_elliott": self.gilbert_elliott is not None,
            "n_channels": self.n_channels > 1,
        }
        return [key for key, value in on.items() if value]

    @property
    def effective_sensitivity_dbm(self) -> float:
        """Configured sensitivity, or the datasheet value for the data rate."""
        if self.sensitivity_dbm is not None:
            return self.sensitivity_dbm
        return self.data_rate.sensitivity_dbm


class DynamicsConfig(Cfg):
    """Flight dynamics integrated for all drones at a fixed step.

    With ``model = "quadrotor"`` the step is a whole number of attitude-loop ticks
    (``controller.attitude_rate_hz``): the velocity loop runs once per step, the attitude loop per tick.
    """

    model: Lax[DynamicsKind] = DynamicsKind.KINEMATIC
    step_s: Annotated[float, Field(ge=1e-4, le=0.1)] = 0.01
    time_constant_s: PositiveFloat = 0.3
    max_speed_m_s: PositiveFloat = 1.0
    landing_speed_m_s: PositiveFloat = 0.3
    gravity_m_s2: PositiveFloat = 9.81
    quadrotor: QuadrotorConfig = QuadrotorConfig()
    controller: ControllerConfig = ControllerConfig()
    disturbances: DisturbanceConfig = DisturbanceConfig()

    @model_validator(mode="after")
    def _check(self) -> DynamicsConfig:
        if self.model == DynamicsKind.QUADROTOR:
            self.attitude_ticks()
        return self

    def attitude_ticks(self) -> int:
        """Attitude-loop ticks per dynamics step; ValueError unless ``step_s`` holds a whole number of them."""
        ticks = self.step_s * self.controller.attitude_rate_hz
        if round(ticks) < 1 or abs(round(ticks) - ticks) > 1e-6:
            raise ValueError(f"dynamics.step_s ({self.step_s} s) must be a whole number of attitude-loop ticks "
                             f"(1 / controller.attitude_rate_hz = {1.0 / self.controller.attitude_rate_hz} s)")
        return round(ticks)


class EstimatorConfig(Cfg):
    """What the firmware believes its position is."""

    model: Lax[EstimatorKind] = EstimatorKind.TRUTH
    lighthouse: LighthouseConfig = LighthouseConfig()


class RecordConfig(Cfg):
    """What lands in the HDF5 file."""

    sample_rate_hz: Annotated[float, Field(gt=0, le=1000)] = 20.0
    outcome_matrix_max_cells: Annotated[int, Field(ge=0)] = 200_000_000
    link_table_max_rows: Annotated[int, Field(ge=0)] = 5_000_000  # radio/link_* rows, 20 B each (docs/output.md)


class SimConfig(Cfg):
    """One simulation run."""

    schema_version: Literal[1] = SCHEMA_VERSION
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,199}$")] = "run"
    seed: Annotated[int, Field(ge=0, lt=2**128)] | None = None
    duration_s: Annotated[float, Field(ge=0, le=1e7)] = 60.0
    model: Lax[Model] = Model.DRONE
    formation: FormationConfig = FormationConfig()
    takeoff: TakeoffConfig = TakeoffConfig()
    oscillator: OscillatorConfig = OscillatorConfig()
    swarming: SwarmingConfig = SwarmingConfig()
    firmware: FirmwareConfig = FirmwareConfig()
    radio: RadioConfig = RadioConfig()
    dynamics: DynamicsConfig = DynamicsConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    record: RecordConfig = RecordConfig()
    events: list[EventConfig] = []
    swarmalator: SwarmalatorConfig = SwarmalatorConfig()
    pulse_coupled: PulseCoupledConfig = PulseCoupledConfig()

    @model_validator(mode="after")
    def _check(self, info: ValidationInfo) -> SimConfig:
        if self.model != Model.DRONE and self.events:
            raise ValueError(f"scenario events apply to the drone model only (model is {self.model.value!r})")
        if self.name.endswith((".h5", ".part")):
            raise ValueError(f"name is the result's file stem and must not end in .h5 or .part (got {self.name!r})")
        phases = self.oscillator.initial_phases_rad
        if phases is not None and len(phases) != self.formation.n_drones:
            raise ValueError(f"oscillator.initial_phases_rad must give one phase per formation drone "
                             f"({self.formation.n_drones}), got {len(phases)}")
        check_timeline(self.events, self.initial_ids())
        if self.radio.gilbert_elliott is not None:  # the medium's rule, checked here so that what validates runs
            check_ge_agents(len(self.agent_ids()))
        check_inside(self.events, self.duration_s, (info.context or {}).get(WRITTEN_DURATION))
        return self

    def initial_ids(self) -> list[str]:
        """Ids of the agents present from the start, in agent order."""
        if self.model == Model.SWARMALATOR:
            return self.swarmalator.agent_ids()
        if self.model == Model.PULSE_COUPLED:
            return self.pulse_coupled.agent_ids()
        if self.formation.ids is not None:
            return list(self.formation.ids)
        return [f"cf{i + 1}" for i in range(self.formation.n_drones)]

    def agent_ids(self) -> list[str]:
        """All agents that ever exist in the run: formation drones, then joiners in event order."""
        ids = self.initial_ids()
        for event in sorted(self.events, key=lambda e: e.at_s):
            if event.kind == EventKind.JOIN and event.drone not in ids:
                ids.append(event.drone)
        return ids
