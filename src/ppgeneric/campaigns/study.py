"""Comparative studies: a study file expands one base scenario into many runs and one report.

A study file (TOML) names a base scenario and the case groups of the paper's
Section IV (spec section 9), each run for a list of controllers::

    name = "paper_study"
    base = "paper_2dof.toml"              # relative to the study file
    horizon = 20.0                        # optional; else the base scenario's
    controllers = ["rl_ppftc", "ppftc", "ppc", "ftc", "rl_nn", "ctc", "pdg"]

    [controller_params.ftc]               # per-controller overrides (validated)
    lam = 20.0

    [[fault_cases]]                       # named fault sets (Table IV)
    name = "main"
    faults = [ { joint = "joint1", mode = "loe", start = 1.0, effectiveness = 0.7 } ]

    [comparison]                          # Table V, Figs. 11-12
    q = [-1.3, 0.7]
    fault_case = "main"

    [faults]                              # Figs. 7-8: every controller under every case
    cases = ["no_fault", "fault0", "fault1", "fault2"]

    [initial_conditions]                  # Figs. 3-4
    q = [[-1.6, 0.8], [-1.4, 0.6], [-1.8, 1.0]]

    [T_d_sweep]                           # Fig. 5
    values = [2.0, 3.0, 4.0, 5.0, 6.0]
    controllers = ["rl_ppftc", "ppc"]

**The fair harness.** Every run is the base scenario with only the varied
fields replaced: the controller section, the faults, the initial position and
(in the T_d sweep) ``simulation.T_d`` with the steady window ``t >= T_d``.
Plant perturbation, disturbance, seeds, reference, rates, integrator, horizon
and metric windows are the base scenario's in every run;
:func:`varied_fields` checks this and the report prints the settings. Each
controller's section is built from the base scenario's controller parameters
that its own parameter model accepts (e.g. ``aleph_inf``, ``clamp_fraction``
for the envelope family) plus the study's ``[controller_params.<name>]``.

Runs that are identical (e.g. the comparison case and the ``T_d = 2`` case of
the sweep) are simulated once: each distinct run is one engine
:class:`~ppgeneric.campaigns.engine.Case` (its id the content hash of the
scenario, name aside). Runs execute on the engine
(:func:`~ppgeneric.campaigns.engine.run_cases` on a local process pool) with a
progress bar over runs; a run that raises or diverges is recorded in its
:class:`~ppgeneric.campaigns.engine.CaseRecord`, never fatal. A horizon not
longer than a run's T_d or steady-window start is refused before anything runs. The report
(:mod:`ppgeneric.report.study`) is written file by file, atomically,
``report.md`` last.
"""

from __future__ import annotations

import copy
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import tomllib
from pydantic import AfterValidator, Field, ValidationError, field_validator, model_validator

from ..controllers.registry import REGISTRY, controller_names
from ..errors import ScenarioError
from ..scenario.assembly import build_robot
from ..scenario.schema import (
    FaultSection,
    Scenario,
    load_scenario,
    read_toml,
    scenario_from_dict,
    scenario_to_dict,
)
from . import engine
from .engine import Case, StrictModel, case_id, urdf_of

#: Fields a study may vary between runs (dotted paths into the scenario dict).
VARIED_FIELDS = ("name", "controller", "faults", "initial.q", "simulation.T_d", "metrics.steady_from")


def _check_controllers(v: list[str]) -> list[str]:
    if not v:
        raise ValueError("needs at least one controller")
    for c in v:
        if c not in REGISTRY:
            raise ValueError(f"unknown controller {c!r}; valid: {', '.join(controller_names())}")
    if len(set(v)) != len(v):
        raise ValueError(f"controllers listed twice: {sorted({c for c in v if v.count(c) > 1})}")
    return v


#: A list of registered controller names, each once.
ControllerList = Annotated[list[str], AfterValidator(_check_controllers)]

class FaultCase(StrictModel):
    """A named set of faults (one row of the paper's Table IV)."""

    name: str
    label: str = ""
    faults: list[FaultSection] = Field(default_factory=list)

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        return engine.check_name(v, "fault case names")


class ComparisonGroup(StrictModel):
    """Every controller from one initial position under one fault case: Table V, Figs. 11-12."""

    q: list[float] | None = Field(default=None, description="initial joint positions [rad]; default the base scenario's")
    fault_case: str = "base"
    controllers: ControllerList | None = None


class FaultsGroup(StrictModel):
    """Every controller under each fault case, from the comparison's initial position: Figs. 7-8."""

    cases: Annotated[list[str], engine.nonempty("fault case")]
    q: list[float] | None = None
    controllers: ControllerList | None = None


class InitialConditionsGroup(StrictModel):
    """Several initial positions under one fault case: Figs. 3-4."""

    q: Annotated[list[list[float]], engine.nonempty("initial position")]
    fault_case: str = "base"
    controllers: ControllerList | None = None


class TdSweepGroup(StrictModel):
    """Several prescribed times ``T_d`` [s] (steady window ``t >= T_d``): Fig. 5."""

    values: list[float]
    fault_case: str = "base"
    q: list[float] | None = None
    controllers: ControllerList | None = None

    @field_validator("values")
    @classmethod
    def _values(cls, v: list[float]) -> list[float]:
        if not v:
            raise ValueError("needs at least one T_d")
        bad = [x for x in v if not (math.isfinite(x) and x > 0)]
        if bad:
            raise ValueError(f"every T_d must be > 0 s, got {bad}")
        return v


class StudyFile(StrictModel):
    """A whole study file."""

    name: str = Field(default="study", description="the study's name (default report folder results/<name>)")
    description: str = ""
    base: str = Field(description="base scenario (TOML), relative to the study file")
    horizon: Annotated[float | None, engine.positive()] = Field(default=None, description="simulated time of every run [s]; default the base scenario's")
    workers: Annotated[int, engine.at_least(1)] = 2
    controllers: ControllerList
    controller_params: dict[str, dict[str, Any]] = Field(default_factory=dict)
    inherit_controller_params: bool = Field(default=True, description="give each controller the base controller's parameters it accepts")
    settling_tolerance: Annotated[float, engine.positive()] = Field(default=0.05, description="|e_i| below which a joint counts as settled [rad]")
    fault_cases: list[FaultCase] = Field(default_factory=list)
    comparison: ComparisonGroup | None = None
    faults: FaultsGroup | None = None
    initial_conditions: InitialConditionsGroup | None = None
    T_d_sweep: TdSweepGroup | None = None

    @field_validator("name")
    @classmethod
    def _study_name(cls, v: str) -> str:
        return engine.check_name(v, "study names")

    @field_validator("controller_params")
    @classmethod
    def _params(cls, v: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        for name in v:
            if name not in REGISTRY:
                raise ValueError(f"unknown controller {name!r}; valid: {', '.join(controller_names())}")
        return v

    @model_validator(mode="after")
    def _refs(self):
        names = [fc.name for fc in self.fault_cases]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"fault case names must be unique, repeated: {dup}")
        if "base" in names:
            raise ValueError("'base' is reserved (the base scenario's own faults); rename that fault case")
        if not any((self.comparison, self.faults, self.initial_conditions, self.T_d_sweep)):
            raise ValueError("a study needs at least one group: comparison, faults, initial_conditions or T_d_sweep")
        return self

    def fault_case_names(self) -> list[str]:
        return ["base"] + [fc.name for fc in self.fault_cases]


# --------------------------------------------------------------------------- parsing


def _format(err: ValidationError, where: str) -> str:
    return engine.format_validation(err, "study file", where)


@dataclass
class Study:
    """A validated study: the file, its base scenario and where it lives."""

    spec: StudyFile
    path: Path
    base_path: Path
    base_data: dict
    base: Scenario

    @property
    def name(self) -> str:
        return self.spec.name


def study_from_dict(data: dict, base_dir: str | Path = ".", where: str = "(dict)") -> Study:
    """Validate a study given as a dict (e.g. from TOML); ``base`` is resolved from ``base_dir``."""
    try:
        spec = StudyFile.model_validate(data)
    except ValidationError as e:
        raise ScenarioError(_format(e, where)) from None
    base_path = Path(spec.base)
    if not base_path.is_absolute():
        base_path = Path(base_dir) / base_path
    if not base_path.is_file():
        raise ScenarioError(f"invalid study file {where}:\n  base: scenario file not found: {base_path}")
    try:
        base = load_scenario(base_path)
    except ScenarioError as e:
        raise ScenarioError(f"invalid study file {where}:\n  base: {e}") from None
    base_data = tomllib.loads(base_path.read_text())
    study = Study(spec, Path(where), base_path.resolve(), base_data, base)
    _check_references(study, where)
    return study


def load_study(path: str | os.PathLike) -> Study:
    """Read and validate a study file (TOML)."""
    path = Path(path)
    study = study_from_dict(read_toml(path, "study"), path.parent.resolve(), str(path))
    study.path = path
    return study


def _groups(s: StudyFile, keys: tuple[str, ...]) -> list[tuple[str, Any]]:
    """The groups of the study among ``keys``, as ``(key, group)``."""
    return [(k, getattr(s, k)) for k in keys if getattr(s, k) is not None]


def _check_references(study: Study, where: str) -> None:
    """Fault-case names, joint names, vector lengths and merged controller parameters."""
    s = study.spec
    problems: list[str] = []
    valid_cases = s.fault_case_names()
    refs = [(f"{key}.fault_case", g.fault_case) for key, g in _groups(s, ("comparison", "initial_conditions", "T_d_sweep"))]
    if s.faults is not None:
        refs += [(f"faults.cases[{k}]", c) for k, c in enumerate(s.faults.cases)]
    for key, name in refs:
        if name not in valid_cases:
            problems.append(f"{key}: unknown fault case {name!r}; valid: {', '.join(valid_cases)}")
    robot = build_robot(study.base)
    n, joints = robot.nv, robot.joint_names
    for k, fc in enumerate(s.fault_cases):
        for j, f in enumerate(fc.faults):
            if f.joint not in joints:
                problems.append(f"fault_cases[{k}].faults[{j}].joint: unknown joint {f.joint!r}; the robot's joints are: {', '.join(joints)}")
    vectors = [(f"{key}.q", g.q) for key, g in _groups(s, ("comparison", "faults", "T_d_sweep"))]
    if s.initial_conditions is not None:
        vectors += [(f"initial_conditions.q[{k}]", q) for k, q in enumerate(s.initial_conditions.q)]
    for key, q in vectors:
        if q is not None and len(q) != n:
            problems.append(f"{key}: expected {n} values (one per joint: {', '.join(joints)}), got {len(q)}")
    for name in _all_controllers(s):
        params = controller_params(study, name)
        try:
            REGISTRY[name].params.model_validate(params)
        except ValidationError as e:
            for line in _format(e, "").splitlines()[1:]:
                problems.append(f"controller_params.{name}.{line.strip()}")
    if problems:
        raise ScenarioError(f"invalid study file {where}:\n" + "\n".join(f"  {p}" for p in problems))


def _all_controllers(s: StudyFile) -> list[str]:
    out = list(s.controllers)
    for g in (s.comparison, s.faults, s.initial_conditions, s.T_d_sweep):
        if g is not None and g.controllers:
            out += [c for c in g.controllers if c not in out]
    return out


def controller_params(study: Study, name: str) -> dict[str, Any]:
    """Return the parameters controller ``name`` runs with: the base controller's it accepts, then the study's overrides."""
    s = study.spec
    base = {k: v for k, v in study.base_data.get("controller", {}).items() if k != "kind"}
    fields = set(REGISTRY[name].params.model_fields)
    inherited = {k: v for k, v in base.items() if k in fields} if s.inherit_controller_params else {}
    return {**copy.deepcopy(inherited), **copy.deepcopy(s.controller_params.get(name, {}))}


# --------------------------------------------------------------------------- expansion


@dataclass
class Entry:
    """One entry of the study as the report sees it: group, case, controller and the run (engine case) it uses."""

    group: str  # "comparison" | "faults" | "initial_conditions" | "T_d_sweep"
    case: str  # e.g. "main", "ic1", "T_d=3"
    label: str
    controller: str
    fault_case: str
    run_key: str
    q0: list[float]
    T_d: float
    steady_from: float


@dataclass
class Plan:
    """A study expanded: its entries and the distinct runs behind them (engine cases, by id).

    A run's ``params`` hold the analysis settings: ``settling_tolerance`` [rad],
    ``windows`` (steady-window starts [s]), ``envelope`` (T_d, aleph_inf, kappa of
    the reference predefined-time envelope) and ``first_fault`` [s].
    """

    study: Study
    horizon: float
    cases: list[Entry]
    runs: dict[str, Case]
    notes: list[str] = field(default_factory=list)

    def cases_of(self, group: str) -> list[Entry]:
        return [c for c in self.cases if c.group == group]


def _faults_of(study: Study, name: str) -> list[dict]:
    if name == "base":
        return copy.deepcopy(study.base_data.get("faults", []))
    fc = next(f for f in study.spec.fault_cases if f.name == name)
    return [f.model_dump(exclude_none=True) for f in fc.faults]


def fault_case_label(study: Study, name: str) -> str:
    if name == "base":
        return "the base scenario's faults"
    fc = next(f for f in study.spec.fault_cases if f.name == name)
    return fc.label or name


def expand(study: Study, horizon: float | None = None, quick: bool = False) -> Plan:
    """Expand a study into cases and distinct scenario runs (each validated as a scenario).

    Args:
        study: the validated study.
        horizon: override the study's horizon [s].
        quick: a smoke run: horizon at most 3 s (unless ``horizon`` is given)
            and at most two entries per group.

    """
    s = study.spec
    base = study.base
    H = float(horizon if horizon is not None else (s.horizon if s.horizon is not None else base.simulation.horizon))
    notes: list[str] = []
    if quick and horizon is None and H > 3.0:
        H = 3.0
    if quick:
        notes.append("quick run (--quick): horizon at most 3 s, at most two entries per group")
    base_q = list(base.initial.q) if base.initial.q is not None else None
    cmp_q = s.comparison.q if (s.comparison and s.comparison.q is not None) else base_q
    aleph_inf = controller_params(study, "rl_ppftc").get("aleph_inf", 0.78)
    kappa = controller_params(study, "rl_ppftc").get("kappa", 2.0)
    runs: dict[str, Case] = {}
    cases: list[Entry] = []
    base_dir = str(study.base_path.parent)
    _, urdf_sha = urdf_of(study.base_data, base_dir) if "robot" in study.base_data else (None, None)
    windows: set[float] = set()

    def add(group: str, case: str, label: str, fault_case: str, q0: list[float] | None, T_d: float | None, controllers: list[str]) -> None:
        for ctrl in controllers:
            data = copy.deepcopy(study.base_data)
            data["name"] = f"{s.name}:{group}:{case}:{ctrl}"
            data["controller"] = {"kind": ctrl, **controller_params(study, ctrl)}
            data["faults"] = _faults_of(study, fault_case)
            sim = dict(data.get("simulation", {}))
            sim["horizon"] = H
            if T_d is not None:
                sim["T_d"] = float(T_d)
                data["metrics"] = {**data.get("metrics", {}), "steady_from": float(T_d)}
            data["simulation"] = sim
            if q0 is not None:
                data["initial"] = {**data.get("initial", {}), "q": list(map(float, q0))}
                data["initial"].pop("error", None)
            sc = scenario_from_dict(data, study.base_path.parent, f"{study.path} ({group} {case} {ctrl})")
            T = sc.simulation.T_d
            key = case_id({k: v for k, v in scenario_to_dict(sc).items() if k != "name"}, urdf_sha)  # identical runs, names aside: one run
            windows.add(sc.steady_from)
            if key not in runs:
                starts = [f.start for f in sc.faults] + [f.start_after for f in sc.intermittent_faults]
                runs[key] = Case(key, data, {"scenario": data["name"], "controller": ctrl}, base_dir, urdf_sha, None,
                                 {"settling_tolerance": s.settling_tolerance, "windows": [],
                                  "envelope": {"T_d": T, "aleph_inf": aleph_inf, "kappa": kappa}, "first_fault": min(starts, default=math.inf)})
            q_used = list(sc.initial.q) if sc.initial.q is not None else []
            cases.append(Entry(group, case, label, ctrl, fault_case, key, q_used, T, sc.steady_from))

    def take(xs: list) -> list:
        return xs[:2] if quick else xs

    if s.comparison is not None:
        g = s.comparison
        add("comparison", g.fault_case, fault_case_label(study, g.fault_case), g.fault_case, cmp_q, None, g.controllers or s.controllers)
    if s.faults is not None:
        g = s.faults
        q = g.q if g.q is not None else cmp_q
        for name in take(g.cases):
            add("faults", name, fault_case_label(study, name), name, q, None, g.controllers or s.controllers)
    if s.initial_conditions is not None:
        g = s.initial_conditions
        for k, q in enumerate(take(g.q)):
            add("initial_conditions", f"ic{k + 1}", f"q(0) = {_vec(q)}", g.fault_case, q, None, g.controllers or s.controllers)
    if s.T_d_sweep is not None:
        g = s.T_d_sweep
        values = take(g.values)
        kept = [v for v in values if v < H]
        if len(kept) < len(values):
            notes.append(f"T_d sweep: T_d = {[v for v in values if v >= H]} s skipped (not shorter than the {H:g} s horizon: no steady window)")
        q = g.q if g.q is not None else cmp_q
        for v in kept:
            add("T_d_sweep", f"T_d={v:g}", f"T_d = {v:g} s", g.fault_case, q, v, g.controllers or s.controllers)
    if s.T_d_sweep is not None:
        kept = [c.T_d for c in cases if c.group == "T_d_sweep"]
        if kept:
            windows.add(max(kept))
    for r in runs.values():
        r.params["windows"] = sorted(windows)
    plan = Plan(study, H, cases, runs, notes)
    varied_fields(plan)  # the fair harness: raises if anything else differs
    return plan


def _vec(q) -> str:
    return "[" + ", ".join(f"{x:g}" for x in q) + "]"


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: d}


def varied_fields(plan: Plan) -> list[str]:
    """Return the scenario fields that differ between runs; raise if one is not in :data:`VARIED_FIELDS`."""
    dicts = []
    for r in plan.runs.values():
        d = scenario_to_dict(scenario_from_dict(r.scenario, r.base_dir))
        dicts.append(_flatten({k: v for k, v in d.items() if k not in ("controller", "faults")}))
    keys = set().union(*dicts) if dicts else set()
    differ = sorted(k for k in keys if len({json.dumps(d.get(k), sort_keys=True) for d in dicts}) > 1)
    bad = [k for k in differ if not any(k == f or k.startswith(f + ".") for f in VARIED_FIELDS)]
    if bad:
        raise ScenarioError(f"study {plan.study.name}: runs differ in {bad}, outside the varied fields {VARIED_FIELDS}")
    n_ctrl = len({r.scenario["controller"]["kind"] for r in plan.runs.values()})
    n_faults = len({json.dumps(r.scenario.get("faults", []), sort_keys=True) for r in plan.runs.values()})
    return (["controller"] if n_ctrl > 1 else []) + (["faults"] if n_faults > 1 else []) + [k for k in differ if k != "name"]


def check_windows(plan: Plan) -> None:
    """Raise :class:`ScenarioError` if a run's horizon is not longer than its T_d or steady-window start (the report needs both)."""
    for c in plan.cases:
        if plan.horizon <= max(c.T_d, c.steady_from):
            raise ScenarioError(
                f"study {plan.study.name}: the horizon {plan.horizon:g} s is not longer than T_d = {c.T_d:g} s / the steady window "
                f"t >= {c.steady_from:g} s of {c.group} {c.case} ({c.controller}): its steady window would be empty; "
                f"give a horizon > {max(c.T_d, c.steady_from):g} s (the study's horizon or --horizon)")


__all__ = ["VARIED_FIELDS", "Entry", "Plan", "Study", "StudyFile", "check_windows", "controller_params", "expand", "fault_case_label",
           "load_study", "study_from_dict", "varied_fields"]

@dataclass
class StudyAnalysis:
    """What the study's report needs of one run besides its metrics: analyses at full rate, time series downsampled."""

    windows: dict = field(default_factory=dict)
    transient: dict = field(default_factory=dict)
    tloe: list = field(default_factory=list)
    outside_reference_envelope: dict = field(default_factory=dict)
    series: dict = field(default_factory=dict)
    joint_names: list = field(default_factory=list)
    peak_command: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The analyses as ``results.json`` holds them (no time series)."""
        return {"transient": self.transient, "loss_of_actuation_analysis": self.tloe,
                "outside_reference_envelope": self.outside_reference_envelope, "peak_command": self.peak_command}
