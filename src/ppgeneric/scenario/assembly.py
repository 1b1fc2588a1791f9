"""Building a runnable setup from a validated scenario: robot, true plant, controller, reference, sensor.

What a file may say is :mod:`ppgeneric.scenario.schema`; this module turns a validated
:class:`~ppgeneric.scenario.schema.Scenario` into objects (:func:`build`) and runs them
(:func:`run_setup`). Unknown joint or link names raise :class:`~ppgeneric.errors.ScenarioError`
naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..controllers.accommodated import attach_diagnosis
from ..controllers.controller import Controller
from ..controllers.registry import REGISTRY
from ..drives import with_drives
from ..errors import JointNotFound, PPGenericError, ScenarioError
from ..model import Robot, load_robot
from ..reference import CombinedReference, QuinticReference, Reference, SinusoidReference, paper_reference
from ..sim.disturbances import (
    BandLimitedNoise,
    ConstantDisturbance,
    Disturbance,
    PaperDisturbance,
    SinusoidDisturbance,
    SumDisturbance,
    ZeroDisturbance,
)
from ..sim.faults import Fault, FaultSchedule, intermittent_faults
from ..sim.loop import SimulationResult, simulate
from ..sim.plant import LinkPerturbation, Perturbation, Plant
from ..sim.sensors import Sensor
from .schema import Scenario, check_fault_events


@dataclass
class Setup:
    """Everything a run needs, built from a scenario."""

    scenario: Scenario
    robot: Robot
    plant: Plant
    controller: Controller
    reference: Reference
    q0: np.ndarray
    v0: np.ndarray
    horizon: float
    control_dt: float
    substeps: int
    integrator: str
    steady_from: float
    sensor: Sensor | None = None


def _vec(x, n: int, key: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise ScenarioError(f"{key}: expected {n} values (one per joint), got {a.size}")
    return a


def _joint(robot: Robot, name: str, key: str) -> int:
    try:
        return robot.joint_index(name)
    except JointNotFound as e:
        raise ScenarioError(f"{key}: {e}") from None


def resolve_robot_source(sc: Scenario) -> str:
    src = sc.robot.source
    if src.lower().endswith(".urdf") or "/" in src:
        p = Path(src)
        if not p.is_absolute():
            p = Path(sc.base_dir) / p
        return str(p)
    return src


def build_robot(sc: Scenario) -> Robot:
    """The scenario's robot, its nominal model carrying the drives of ``robot.drives`` (:mod:`ppgeneric.drives`)."""
    locked = None if sc.robot.locked_joints == "default" else sc.robot.locked_joints
    try:
        robot = load_robot(resolve_robot_source(sc), locked, sc.robot.locked_positions, gravity=sc.robot.gravity)
    except PPGenericError as e:
        raise ScenarioError(f"robot: {e}") from None
    return robot_with_drives(sc, robot)


def robot_with_drives(sc: Scenario, robot: Robot) -> Robot:
    """``robot`` with the scenario's drives (a copy; the robot itself if it carries that setting already).

    The rule scales by the effort limits the plant saturates at (``plant.torque_limit``
    where the scenario gives them, e.g. the limits ``run --robot`` replaced).
    """
    if robot.drives is not None and robot.drives.setting == sc.robot.drives:
        return robot
    lim = torque_limit_of(sc, robot)
    effort = None if lim is None or not np.all(np.isfinite(lim)) else lim
    try:
        return with_drives(robot, sc.robot.drives, effort)
    except PPGenericError as e:
        raise ScenarioError(f"robot.drives: {e}") from None


def build_reference(sc: Scenario, robot: Robot) -> Reference:
    r = sc.reference
    n = robot.nv
    neutral = pin.neutral(robot.model)
    home_t = _vec(r.home if r.home is not None else 0.0, n, "reference.home")
    home = pin.integrate(robot.model, neutral, home_t)
    if r.kind == "task":
        return build_task_reference(sc, robot, home)
    if r.kind == "paper":
        if n != 2:
            raise ScenarioError(f"reference.kind = 'paper' is the two-link reference; this robot has {n} joints")
        return paper_reference(robot.model, r.offset if r.offset is not None else (0.0, 0.0))
    offset = _vec(r.offset if r.offset is not None else 0.0, n, "reference.offset")
    terms: list[list[tuple[float, float, float]]] = [[] for _ in range(n)]
    for k, t in enumerate(r.terms):
        terms[_joint(robot, t.joint, f"reference.terms[{k}].joint")].append((t.amplitude, t.omega, t.phase))
    parts: list[Reference] = [SinusoidReference(robot.model, home, offset, terms)]
    if r.waypoints:
        wp = np.asarray(r.waypoints, dtype=float)
        if wp.shape[1] != n:
            raise ScenarioError(f"reference.waypoints: each waypoint needs {n} values, got {wp.shape[1]}")
        parts.append(QuinticReference(robot.model, home, wp, np.asarray(r.durations)))
    return parts[0] if len(parts) == 1 else CombinedReference(robot.model, home, parts)


def build_task_reference(sc: Scenario, robot: Robot, home: np.ndarray) -> Reference:
    """The joint reference of a ``kind = "task"`` reference: pink's IK along the path, solved before the run."""
    from ..task.ik import IKOptions, frame_id
    from ..task.reference import TaskReference
    from .task_section import build_task_path

    section = sc.reference.task
    assert section is not None
    fid, name = frame_id(robot.model, section.frame)
    path = build_task_path(section, robot.model, home, fid)
    return TaskReference.solve(robot.model, home, path, name, sc.simulation.horizon, IKOptions(rate=section.ik_rate))


def build_disturbance(sc: Scenario, n: int) -> Disturbance:
    parts: list[Disturbance] = []
    for k, d in enumerate(sc.disturbance):
        key = f"disturbance[{k}]"
        if d.kind == "paper":
            parts.append(PaperDisturbance(n, d.scale, float(np.asarray(d.omega).ravel()[0])))
        elif d.kind == "constant":
            parts.append(ConstantDisturbance(_vec(d.value, n, key + ".value")))
        elif d.kind == "sinusoid":
            parts.append(SinusoidDisturbance(_vec(d.amplitude, n, key + ".amplitude"), _vec(d.omega, n, key + ".omega"), _vec(d.phase, n, key + ".phase"), _vec(d.offset, n, key + ".offset")))
        else:
            parts.append(BandLimitedNoise(n, _vec(d.rms, n, key + ".rms"), d.f_low, d.f_high, d.seed))
    if not parts:
        return ZeroDisturbance(n)
    return parts[0] if len(parts) == 1 else SumDisturbance(n, parts)


def build_faults(sc: Scenario, robot: Robot) -> FaultSchedule:
    faults: list[Fault] = []
    for k, f in enumerate(sc.faults):
        j = _joint(robot, f.joint, f"faults[{k}].joint")
        faults.append(Fault(j, f.mode, f.start, f.end, f.effectiveness, f.value, f.amplitude, f.omega))
    for k, f in enumerate(sc.intermittent_faults):
        j = _joint(robot, f.joint, f"intermittent_faults[{k}].joint")
        try:
            check_fault_events(sc, sc.simulation.horizon)
            faults += intermittent_faults(j, f.mode, sc.simulation.horizon, f.seed, f.rate, f.mean_duration, f.start_after,
                                          effectiveness=f.effectiveness, value=f.value, amplitude=f.amplitude, omega=f.omega)
        except ValueError as e:
            raise ScenarioError(f"intermittent_faults[{k}]: {e}") from None
    return FaultSchedule(robot.nv, faults)


def build_perturbation(sc: Scenario, robot: Robot) -> Perturbation:
    p = sc.plant.perturbation
    return Perturbation(
        links={name: LinkPerturbation(lp.mass_scale, tuple(lp.com_offset), lp.inertia_scale) for name, lp in p.links.items()},
        random_size=p.random_size,
        seed=p.seed,
        viscous=_vec(p.viscous, robot.nv, "plant.perturbation.viscous"),
        coulomb=_vec(p.coulomb, robot.nv, "plant.perturbation.coulomb"),
        coulomb_velocity=p.coulomb_velocity,
    )


def torque_limit_of(sc: Scenario, robot: Robot) -> np.ndarray | None:
    lim = sc.plant.torque_limit
    if lim == "urdf":
        return None
    if lim == "none":
        return np.full(robot.nv, np.inf)
    return _vec(lim, robot.nv, "plant.torque_limit")


def _check_initial(sc: Scenario, robot: Robot, q0: np.ndarray, v0: np.ndarray) -> None:
    """The initial state against the robot: finite, and inside the limits of every bounded joint."""
    key = "initial.q" if sc.initial.q is not None else "initial.error" if sc.initial.error is not None else "initial (the reference at t = 0)"
    if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(v0))):
        raise ScenarioError(f"{key}: the initial state is not finite (q0 = {q0.tolist()}, v0 = {v0.tolist()})")
    lower, upper, bounded = robot.position_bounds()
    tangent = pin.difference(robot.model, pin.neutral(robot.model), q0)
    tol = 1e-9
    outside = np.flatnonzero(bounded & ((tangent < lower - tol) | (tangent > upper + tol)))
    if outside.size:
        names = robot.joint_names
        what = ", ".join(f"{names[i]} = {tangent[i]:.4g} not in [{lower[i]:.4g}, {upper[i]:.4g}]" for i in outside)
        raise ScenarioError(f"{key}: the initial position is outside the joint limits ({what}) [rad or m]")


def build(sc: Scenario, robot: Robot | None = None) -> Setup:
    """Build the robot, plant, controller, reference and initial state of a scenario."""
    robot = build_robot(sc) if robot is None else robot_with_drives(sc, robot)
    n = robot.nv
    try:
        reference = build_reference(sc, robot)
    except ScenarioError:
        raise
    except (ValueError, TypeError) as e:  # e.g. a paper reference's offset of the wrong length
        raise ScenarioError(f"reference: {e}") from None
    lim = torque_limit_of(sc, robot)
    try:
        plant = Plant(robot, build_perturbation(sc, robot), build_disturbance(sc, n), build_faults(sc, robot), lim,
                      hard_stops=sc.plant.hard_stops, restitution=sc.plant.restitution)
    except ScenarioError:
        raise  # already names its key
    except JointNotFound as e:
        key = f"plant.perturbation.links.{e.name}" if e.name in sc.plant.perturbation.links else "plant"
        raise ScenarioError(f"{key}: {e}") from None
    except PPGenericError as e:
        raise ScenarioError(f"plant: {e}") from None
    except ValueError as e:
        raise ScenarioError(f"plant: {e}") from None
    ref0 = reference.sample(0.0)
    neutral = pin.neutral(robot.model)
    if sc.initial.q is not None:
        q0 = pin.integrate(robot.model, neutral, _vec(sc.initial.q, n, "initial.q"))
    elif sc.initial.error is not None:
        q0 = pin.integrate(robot.model, ref0.q, _vec(sc.initial.error, n, "initial.error"))
    else:
        q0 = ref0.q.copy()
    v0 = ref0.v.copy() if sc.initial.v == "reference" else _vec(sc.initial.v, n, "initial.v")
    _check_initial(sc, robot, q0, v0)
    spec = REGISTRY[sc.controller.kind]
    params = spec.params.model_validate(sc.controller.params())
    ctx = {"T_d": sc.simulation.T_d, "torque_limit": lim, "home": reference.home, "horizon": sc.simulation.horizon,
           "task": reference if sc.reference.kind == "task" else None}
    sensor = None
    if sc.sensors is not None:
        s_ = sc.sensors
        try:
            sensor = Sensor(robot, s_.encoder_counts, _vec(s_.velocity_noise, n, "sensors.velocity_noise"), s_.delay_steps, s_.seed)
        except ValueError as e:  # ScenarioError included: it names its key already
            raise e if isinstance(e, ScenarioError) else ScenarioError(f"sensors: {e}") from None
        ctx["measurement_delay_steps"] = s_.delay_steps
    ctx["diagnosis"] = sc.diagnosis
    if getattr(params, "faults", None) == "scenario":  # only the labelled oracle asks: a copy, as plain data
        names = robot.joint_names
        told = [{"joint": names[f.joint], "mode": f.mode, "start": f.start, "end": f.end, "effectiveness": f.effectiveness,
                 "value": f.value, "amplitude": f.amplitude, "omega": f.omega} for f in plant.faults.faults]
        params = params.model_copy(update={"faults": spec.params.model_validate({**params.model_dump(), "faults": told}).faults})
    try:
        controller = spec.factory(robot, params, ctx)
    except (ValueError, TypeError, PPGenericError) as e:  # TypeError: e.g. a gain given as a string
        raise ScenarioError(f"controller: {e}") from None
    try:
        controller = attach_diagnosis(controller, robot, sc.diagnosis, ctx)
    except (ValueError, TypeError, PPGenericError) as e:
        key = "diagnosis" if sc.diagnosis is not None else "controller.diagnosis"
        raise ScenarioError(f"{key}: {e}") from None
    return Setup(
        scenario=sc,
        robot=robot,
        plant=plant,
        controller=controller,
        reference=reference,
        q0=q0,
        v0=v0,
        horizon=sc.simulation.horizon,
        control_dt=1.0 / sc.simulation.control_rate,
        substeps=sc.simulation.substeps,
        integrator=sc.simulation.integrator,
        steady_from=sc.steady_from,
        sensor=sensor,
    )


def run_setup(setup: Setup, progress: bool = False, horizon: float | None = None) -> SimulationResult:
    """Simulate a built setup (optionally over a shorter horizon)."""
    if setup.sensor is not None:
        setup.sensor.reset()
    return simulate(
        setup.plant,
        setup.controller,
        setup.reference,
        setup.q0,
        setup.v0,
        horizon if horizon is not None else setup.horizon,
        setup.control_dt,
        setup.substeps,
        setup.integrator,
        sensor=setup.sensor,
        progress=progress,
    )

