"""Scenario files (TOML) parsed into typed, validated objects: what a scenario file may say.

A scenario says: the robot (URDF path or example-robot-data name, locked
joints, gravity), the plant (perturbation, friction, torque limits), the
disturbance, the faults, the reference, the initial state, the controller and
its gains, the horizon, integrator and rates, and the metric window.
Validation happens at the boundary: unknown keys, wrong types, impossible
values (``T_d <= 0``, negative masses, ...) and unknown joint or link names
raise :class:`~ppgeneric.errors.ScenarioError` naming the key and the problem.

Units: time [s], angles [rad], torques [N m], rates [Hz].
Joint positions in a scenario (``home``, ``initial.q``, waypoints) are
tangent coordinates about Pinocchio's neutral configuration, i.e. joint
angles, also for continuous joints.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
import tomllib
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..controllers.accommodated import (
    DiagnosisParams,
)
from ..controllers.registry import REGISTRY, controller_names
from ..errors import ScenarioError
from ..fault_modes import FaultSpec, check_mode
from ..fields import (
    MAX_CONTROL_SAMPLES,
    MAX_DELAY_STEPS,
    MAX_FAULT_EVENTS,
    MAX_JOINT_POSITION,
    MAX_PLANT_STEPS,
    MAX_SUBSTEPS,
    FiniteFloat,
    FloatList,
    FloatOrList,
    NonNegativeInt,
    StrictInt,
    StrictModel,
)
from .task_section import TaskSection

#: Largest magnitude of an initial joint velocity [rad/s or m/s].
MAX_JOINT_SPEED = 1e4
#: Largest angular frequency of a reference term [rad/s].
MAX_REFERENCE_OMEGA = 1e4

_Model = StrictModel  # every section: unknown keys refused, no NaN/inf (fields.py)


def _positions(v, what: str = "joint positions"):
    """Refuse positions beyond MAX_JOINT_POSITION (a value like 1e300 is no robot's)."""
    if v is None or isinstance(v, str):
        return v
    flat = [abs(x) for row in v for x in row] if isinstance(v, list) and v and isinstance(v[0], list) else np.abs(np.ravel(v))
    if len(flat) and max(flat) > MAX_JOINT_POSITION:
        raise ValueError(f"{what} must be within +-{MAX_JOINT_POSITION:g} rad (or m), got {v}")
    return v


def _fault_mode(v: str) -> str:
    return check_mode(v)


# --------------------------------------------------------------------------- sections


class RobotSection(_Model):
    source: str = Field(description="URDF path (relative to the scenario file) or example-robot-data name")
    locked_joints: list[str] | Literal["default"] = "default"
    locked_positions: dict[str, FiniteFloat] = Field(default_factory=dict)
    gravity: FiniteFloat = 9.81
    drives: Literal["auto", "bare"] = Field(
        default="auto",
        description="joint drives (armature, damping, Coulomb friction) in the nominal model and the plant: 'auto' from the "
                    "robot description, cited data or the rule (docs/physics.md); 'bare' none, the URDF's inertias alone")

    @field_validator("gravity")
    @classmethod
    def _g(cls, v: float) -> float:
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"gravity must be a magnitude >= 0 m/s^2, got {v}")
        return v


class LinkPerturbationSection(_Model):
    mass_scale: FiniteFloat = 1.0
    com_offset: tuple[FiniteFloat, FiniteFloat, FiniteFloat] = (0.0, 0.0, 0.0)
    inertia_scale: FiniteFloat = 1.0

    @field_validator("com_offset")
    @classmethod
    def _com(cls, v):
        if max(abs(x) for x in v) > MAX_JOINT_POSITION:
            raise ValueError(f"a centre-of-mass offset must be within +-{MAX_JOINT_POSITION:g} m, got {v}")
        return v

    @field_validator("mass_scale", "inertia_scale")
    @classmethod
    def _pos(cls, v: float) -> float:
        if not v > 0:
            raise ValueError(f"must be > 0 (a scale of a physical mass or inertia), got {v}")
        return v


class PerturbationSection(_Model):
    random_size: FiniteFloat = 0.0
    seed: NonNegativeInt = 0
    links: dict[str, LinkPerturbationSection] = Field(default_factory=dict)
    viscous: FloatOrList = 0.0
    coulomb: FloatOrList = 0.0
    coulomb_velocity: FiniteFloat = 0.01

    @field_validator("random_size")
    @classmethod
    def _size(cls, v: float) -> float:
        if not 0 <= v < 1:
            raise ValueError(f"must be in [0, 1) (relative size), got {v}")
        return v

    @field_validator("viscous", "coulomb")
    @classmethod
    def _fric(cls, v):
        if np.any(np.asarray(v, dtype=float) < 0):
            raise ValueError(f"friction coefficients must be >= 0, got {v}")
        return v

    @field_validator("coulomb_velocity")
    @classmethod
    def _cv(cls, v: float) -> float:
        if not v > 0:
            raise ValueError(f"must be > 0 rad/s, got {v}")
        return v


class PlantSection(_Model):
    torque_limit: Literal["urdf", "none"] | FloatOrList = "urdf"
    perturbation: PerturbationSection = Field(default_factory=PerturbationSection)
    hard_stops: bool = Field(default=True, description="rigid stops at the URDF position limits (docs/physics.md)")
    restitution: float = Field(default=0.0, ge=0.0, lt=1.0, description="coefficient of restitution of a stop impact")

    @field_validator("torque_limit")
    @classmethod
    def _lim(cls, v):
        if not isinstance(v, str) and np.any(np.asarray(v, dtype=float) <= 0):
            raise ValueError(f"torque limits must be > 0 N m, got {v}")
        return v


class DisturbanceSection(_Model):
    kind: Literal["paper", "constant", "sinusoid", "noise"]
    scale: FiniteFloat = 0.7
    omega: FloatOrList = 0.1
    value: FloatOrList | None = None
    amplitude: FloatOrList | None = None
    phase: FloatOrList = 0.0
    offset: FloatOrList = 0.0
    rms: FloatOrList = 0.0
    f_low: FiniteFloat = 0.1
    f_high: FiniteFloat = 5.0
    seed: NonNegativeInt = 0

    @field_validator("rms")
    @classmethod
    def _rms(cls, v):
        if np.any(np.asarray(v, dtype=float) < 0):
            raise ValueError(f"an RMS must be >= 0 N m, got {v}")
        return v

    @model_validator(mode="after")
    def _need(self):
        if self.kind == "paper" and isinstance(self.omega, list) and len(self.omega) != 1:
            raise ValueError(f"the paper disturbance has one omega [rad/s] for every joint, got {self.omega}")
        if self.kind == "constant" and self.value is None:
            raise ValueError("a constant disturbance needs 'value' [N m]")
        if self.kind == "sinusoid" and self.amplitude is None:
            raise ValueError("a sinusoid disturbance needs 'amplitude' [N m]")
        if self.kind == "noise" and not 0 <= self.f_low < self.f_high:
            raise ValueError(f"noise needs 0 <= f_low < f_high [Hz], got {self.f_low}, {self.f_high}")
        return self


class FaultSection(FaultSpec):
    """One ``[[faults]]`` entry (:class:`ppgeneric.fault_modes.FaultSpec`)."""


class IntermittentSection(_Model):
    joint: str
    mode: str
    seed: NonNegativeInt = 0
    rate: FiniteFloat = 0.5
    mean_duration: FiniteFloat = 0.5
    start_after: FiniteFloat = 0.0
    effectiveness: FiniteFloat = 1.0
    value: FiniteFloat | None = None
    amplitude: FiniteFloat = 0.0
    omega: FiniteFloat = 0.0

    @field_validator("rate", "mean_duration")
    @classmethod
    def _pos(cls, v: float) -> float:
        if not v > 0:
            raise ValueError(f"must be > 0, got {v}")
        return v

    @field_validator("mode")
    @classmethod
    def _mode(cls, v: str) -> str:
        return _fault_mode(v)

    @field_validator("start_after")
    @classmethod
    def _after(cls, v: float) -> float:
        if v < 0:
            raise ValueError(f"must be >= 0 s, got {v}")
        return v

    def expected_events(self, horizon: float) -> float:
        """Expected number of onsets over ``horizon`` [s]: ``rate x (horizon - start_after)``."""
        return self.rate * max(horizon - self.start_after, 0.0)


class TermSection(_Model):
    joint: str
    amplitude: FiniteFloat
    omega: FiniteFloat
    phase: FiniteFloat = 0.0

    @field_validator("amplitude")
    @classmethod
    def _amp(cls, v: float) -> float:
        return _positions(v, "an amplitude")

    @field_validator("omega")
    @classmethod
    def _omega(cls, v: float) -> float:
        if abs(v) > MAX_REFERENCE_OMEGA:
            raise ValueError(f"must be within +-{MAX_REFERENCE_OMEGA:g} rad/s, got {v}")
        return v


class ReferenceSection(_Model):
    kind: Literal["paper", "sinusoid", "quintic", "task"] = "sinusoid"
    home: FloatList | None = None
    task: TaskSection | None = Field(default=None, description="kind = 'task': a frame's path in task space (scenario/task_section.py)")
    offset: FloatList | None = None
    terms: list[TermSection] = Field(default_factory=list)
    waypoints: list[FloatList] = Field(default_factory=list)
    durations: FloatList = Field(default_factory=list)

    @field_validator("home", "offset", "waypoints")
    @classmethod
    def _pos(cls, v):
        return _positions(v)

    @model_validator(mode="after")
    def _check(self):
        if self.durations and any(d < 1e-3 for d in self.durations):
            raise ValueError(f"every quintic duration must be > 0 s (at least 1 ms), got {self.durations}")
        if (self.kind == "task") != (self.task is not None):
            raise ValueError("kind = 'task' goes with a [reference.task] table (and the table only with kind = 'task')")
        if self.kind == "task" and (self.terms or self.waypoints or self.offset is not None):
            raise ValueError("a task reference is the IK's output alone: no joint terms, waypoints or offset beside it")
        if self.kind == "quintic" and len(self.waypoints) < 2:
            raise ValueError("a quintic reference needs at least 2 waypoints")
        if self.waypoints and len(self.durations) != len(self.waypoints) - 1:
            raise ValueError(f"{len(self.waypoints)} waypoints need {len(self.waypoints) - 1} durations, got {len(self.durations)}")
        return self


class InitialSection(_Model):
    q: FloatList | None = None
    error: FloatList | None = None
    v: FloatList | Literal["reference"] = "reference"

    @field_validator("q", "error")
    @classmethod
    def _pos(cls, v):
        return _positions(v)

    @field_validator("v")
    @classmethod
    def _speed(cls, v):
        if not isinstance(v, str) and v and max(abs(x) for x in v) > MAX_JOINT_SPEED:
            raise ValueError(f"initial velocities must be within +-{MAX_JOINT_SPEED:g} rad/s (or m/s), got {v}")
        return v

    @model_validator(mode="after")
    def _one(self):
        if self.q is not None and self.error is not None:
            raise ValueError("give either 'q' (joint positions) or 'error' (offset from the reference), not both")
        return self


class ControllerSection(BaseModel):
    model_config = ConfigDict(extra="allow", allow_inf_nan=False)  # the extras: validated by the controller's own model
    kind: str

    @field_validator("kind")
    @classmethod
    def _kind(cls, v: str) -> str:
        if v not in REGISTRY:
            raise ValueError(f"unknown controller {v!r}; valid: {', '.join(controller_names())}")
        return v

    def params(self) -> dict[str, Any]:
        return dict(self.model_extra or {})


class SimulationSection(_Model):
    horizon: FiniteFloat = 20.0
    control_rate: FiniteFloat = 1000.0
    substeps: StrictInt = 1
    integrator: Literal["rk4", "euler"] = "rk4"
    T_d: FiniteFloat = 2.0

    @field_validator("horizon", "control_rate", "T_d")
    @classmethod
    def _pos(cls, v: float, info) -> float:
        if not (np.isfinite(v) and v > 0):
            unit = {"horizon": "s", "control_rate": "Hz", "T_d": "s"}[info.field_name]
            raise ValueError(f"must be > 0 {unit}, got {v}")
        return v

    @field_validator("substeps")
    @classmethod
    def _sub(cls, v: int) -> int:
        if v < 1:
            raise ValueError(f"must be >= 1, got {v}")
        if v > MAX_SUBSTEPS:
            raise ValueError(f"at most {MAX_SUBSTEPS} plant steps per control period (docs/input.md), got {v}")
        return v

    @model_validator(mode="after")
    def _sizes(self):
        samples = self.horizon * self.control_rate
        if samples < 1:
            raise ValueError(f"horizon x control_rate = {samples:.3g}: a run needs at least one control sample")
        if samples > MAX_CONTROL_SAMPLES:
            raise ValueError(f"horizon x control_rate = {samples:.4g} control samples exceeds the cap of {MAX_CONTROL_SAMPLES:,} "
                             "(every signal is recorded per sample; docs/input.md)")
        if samples * self.substeps > MAX_PLANT_STEPS:
            raise ValueError(f"horizon x control_rate x substeps = {samples * self.substeps:.4g} plant steps exceeds the cap of "
                             f"{MAX_PLANT_STEPS:,} (docs/input.md)")
        return self


class SensorsSection(_Model):
    """What the controller measures (:class:`~ppgeneric.sim.sensors.Sensor`); absent: the exact state."""

    encoder_counts: StrictInt | None = Field(default=None, description="encoder counts per revolution (positions quantised); none: exact")
    velocity_noise: FloatOrList = Field(default=0.0, description="white noise std on measured velocity [rad/s]")
    delay_steps: StrictInt = Field(default=0, description="measurement delay [control periods]")
    seed: NonNegativeInt = 0

    @field_validator("encoder_counts")
    @classmethod
    def _counts(cls, v):
        if v is not None and v <= 0:
            raise ValueError(f"must be > 0 counts per revolution, got {v}")
        return v

    @field_validator("velocity_noise")
    @classmethod
    def _noise(cls, v):
        if np.any(np.asarray(v, dtype=float) < 0):
            raise ValueError(f"a noise standard deviation must be >= 0 rad/s, got {v}")
        return v

    @field_validator("delay_steps")
    @classmethod
    def _delay(cls, v: int) -> int:
        if v < 0:
            raise ValueError(f"must be >= 0 control periods, got {v}")
        if v > MAX_DELAY_STEPS:
            raise ValueError(f"at most {MAX_DELAY_STEPS:,} control periods (docs/input.md), got {v}")
        return v


class MetricsSection(_Model):
    steady_from: FiniteFloat | None = Field(default=None, description="start of the steady window [s]; default T_d")


class Scenario(_Model):
    """A whole scenario file."""

    name: str = "scenario"
    description: str = ""
    robot: RobotSection
    plant: PlantSection = Field(default_factory=PlantSection)
    disturbance: list[DisturbanceSection] = Field(default_factory=list)
    faults: list[FaultSection] = Field(default_factory=list)
    intermittent_faults: list[IntermittentSection] = Field(default_factory=list)
    reference: ReferenceSection = Field(default_factory=ReferenceSection)
    initial: InitialSection = Field(default_factory=InitialSection)
    controller: ControllerSection
    simulation: SimulationSection = Field(default_factory=SimulationSection)
    metrics: MetricsSection = Field(default_factory=MetricsSection)
    sensors: SensorsSection | None = None
    diagnosis: DiagnosisParams | None = Field(default=None, description="monitor any controller with a fault diagnoser")

    #: folder of the scenario file: relative URDF paths are resolved from here
    base_dir: str = "."

    @model_validator(mode="after")
    def _whole(self):
        sf = self.metrics.steady_from
        if sf is not None and sf < 0:
            raise ValueError(f"metrics.steady_from = {sf} s must be >= 0 s")
        check_fault_events(self, self.simulation.horizon)
        return self

    @property
    def steady_from(self) -> float:
        return self.metrics.steady_from if self.metrics.steady_from is not None else self.simulation.T_d


def check_fault_events(sc: "Scenario", horizon: float) -> None:
    """Refuse more fault events than MAX_FAULT_EVENTS (listed + expected intermittent onsets over ``horizon``)."""
    expected = len(sc.faults) + sum(f.expected_events(horizon) for f in sc.intermittent_faults)
    if expected > MAX_FAULT_EVENTS:
        raise ValueError(f"intermittent_faults: {expected:.4g} fault events expected over {horizon:g} s (faults + rate x "
                         f"(horizon - start_after)) exceeds the cap of {MAX_FAULT_EVENTS:,} (docs/input.md)")


# --------------------------------------------------------------------------- parsing


def _format_validation(err: ValidationError, where: str) -> str:
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif e["type"] == "missing":
            msg = "required key is missing"
        got = e.get("input")
        got_s = "" if e["type"] in ("missing",) or isinstance(got, dict) else f" (got {got!r})"
        lines.append(f"  {key}: {msg}{got_s}")
    return f"invalid scenario {where}:\n" + "\n".join(lines)


def scenario_from_dict(data: dict, base_dir: str | Path = ".", where: str = "") -> Scenario:
    """Validate a scenario given as a dict (e.g. from TOML)."""
    try:
        sc = Scenario.model_validate({**data, "base_dir": str(base_dir)})
    except ValidationError as e:
        raise ScenarioError(_format_validation(e, where or "(dict)")) from None
    # controller parameters: validated by the controller's own model
    spec = REGISTRY[sc.controller.kind]
    try:
        spec.params.model_validate(sc.controller.params())
    except ValidationError as e:
        msg = _format_validation(e, where or "(dict)").replace("\n  ", "\n  controller.")
        raise ScenarioError(msg) from None
    return sc


def read_toml(path: str | Path, what: str = "scenario") -> dict:
    """The TOML file ``path`` as a dict; :class:`ScenarioError` if it is missing or not TOML.

    ``what`` names the kind of file in the message ("scenario", "study", "sweep").
    """
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"{what} file not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path} is not valid TOML: {e}") from None


#: Top-level keys that only a study or a sweep file has (a scenario has ``robot`` and ``controller``).
STUDY_KEYS = ("controllers", "fault_cases", "comparison", "T_d_sweep", "initial_conditions", "controller_params")
SWEEP_KEYS = ("grid", "random", "override", "success")


def file_kind(data: dict) -> str:
    """``"scenario"``, ``"study"`` or ``"sweep"``, from a file's top-level keys (``"scenario"`` if unsure)."""
    if "robot" in data or "controller" in data or "base" not in data:
        return "scenario"
    if any(k in data for k in STUDY_KEYS):
        return "study"
    if any(k in data for k in SWEEP_KEYS):
        return "sweep"
    return "scenario"


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a TOML scenario file (a study or sweep file is refused, naming its command)."""
    path = Path(path)
    data = read_toml(path)
    kind = file_kind(data)
    if kind != "scenario":
        raise ScenarioError(f"{path} is a {kind} file (top-level keys: {', '.join(data)}), not a scenario: "
                            f"run it with `ppgeneric {kind} {path}`")
    sc = scenario_from_dict(data, path.parent.resolve(), str(path))
    sf, h = sc.metrics.steady_from, sc.simulation.horizon
    if sf is not None and sf > h:  # a file's own window; a shorter --horizon or a study's horizon may leave it empty
        raise ScenarioError(f"invalid scenario {path}: metrics.steady_from = {sf:g} s must be within the horizon [0, {h:g}] s")
    return sc


def with_horizon(sc: Scenario, horizon: float, where: str = "--horizon") -> Scenario:
    """``sc`` with another simulated time [s], the simulation caps and fault-event cap checked again."""
    try:
        sim = SimulationSection.model_validate({**sc.simulation.model_dump(), "horizon": horizon})
    except ValidationError as e:
        raise ScenarioError(_format_validation(e, where).replace("\n  ", " simulation.", 1)) from None
    out = sc.model_copy(update={"simulation": sim})
    try:
        check_fault_events(out, sim.horizon)
    except ValueError as e:
        raise ScenarioError(f"{where}: {e}") from None
    return out


def scenario_to_dict(sc: Scenario) -> dict:
    """Plain dict of the scenario (as validated), for recording with results."""
    d = sc.model_dump(mode="json", exclude={"base_dir"})
    d["controller"] = {"kind": sc.controller.kind, **sc.controller.params()}
    return d
