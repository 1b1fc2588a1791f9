"""Robustness campaigns: Monte Carlo sweeps over scenarios, run on Dask distributed.

A sweep file (TOML, validated like a scenario: unknown keys and bad values
raise :class:`~ppgeneric.errors.ScenarioError`) names a base scenario and the
axes to vary::

    name = "paper_campaign"
    base = "paper_2dof_nofault.toml"      # relative to the sweep file

    [override]                            # merged into the base, for every case
    simulation.horizon = 8.0

    [grid]                                # every combination of the grid axes ...
    controllers = ["rl_ppftc", {kind = "ctc", omega = 20.0, label = "ctc_fast"}]
    controller_params = {clamp_fraction = 0.8}   # to every controller that has the parameter
    T_d = [1.0, 2.0]
    initial = [{q = [-1.3, 0.7], v = [0.0, 0.0]}, {error = [0.3, -0.3]}]

    [grid.faults]                         # Table I mode x joint x start time
    modes = "all"                         # "normal" (no fault) counts once
    joints = "all"
    starts = [1.0, 5.0]

    [random]                              # ... times `samples` random draws
    samples = 5
    seed = 2026
    perturbation_seed = true
    perturbation_size = [0.1, 0.3]        # uniform in [lo, hi], or a number
    disturbance_seed = false              # seeds of the base's noise disturbances
    intermittent_seed = false             # seeds of the base's intermittent faults

    [success]                             # "error inside the envelope after T_d"
    aleph_inf = 0.78                      # bound tan(aleph_inf) [rad] on t >= T_d

Instead of ``base``, ``base_robot`` takes the base from the ``ppgeneric run --robot``
defaults (:func:`ppgeneric.scenario.derive.derive_scenario`, the recommended
controller): an example-robot-data name, a URDF path (relative to the sweep file),
``"chain:N:SEED"`` (a seeded random chain, :mod:`.robot_base`), or a list of them,
which makes ``robot`` an axis; ``[base_robot_options]`` are derive_scenario's
options (``horizon``, ``T_d``, ``perturbation``, ``seed``, ...). Exactly one of
``base`` and ``base_robot``. Fault parameters may be one table per mode or a list
of tables (one case per table, the ``fault_level`` axis); a bias may be given as
``effort_fraction`` of each joint's effort limit (resolved per joint at expansion);
``grid.faults.joints = "first_middle_last"`` picks joints 1, n // 2 + 1 and n of
each robot; ``[[grid.faults.intermittent]]`` tables (``mode``, ``rate``,
``mean_duration``, ``start_after``, ``seed``, parameters, ``label``) add one case per
joint with that ``[[intermittent_faults]]`` entry (fault mode ``intermittent_<mode>``)::

    name = "arms"
    base_robot = ["ur5", "panda", "chain:6:1"]
    base_robot_options = { horizon = 8.0 }

    [grid.faults]
    modes = ["normal", "loe", "bias"]
    params.loe = [{ effectiveness = 0.5 }, { effectiveness = 0.2 }]
    params.bias = { effort_fraction = 0.1 }

Axis semantics: a controller entry is a registered name (that controller with
its registry defaults), ``"base"`` (the base scenario's controller table), or
a table ``{kind = ..., label = ..., <params>}`` (a gain set); ``"all"`` means
every registered controller. With ``base_robot``, a named controller (and a
table, under its own parameters) starts from that controller's ``run --robot``
defaults for the robot (:meth:`ControllerSpec.defaults_for`, e.g. PD+G's and
CTC's bandwidth rule), so that every controller of a comparison runs on the
defaults a new user would get (issue 17; ``scenarios/arms_controllers_quick.toml``). ``controller_params`` go to every controller
whose parameter model has them (an entry's own parameters win); the base's
controller table is not inherited, so each case says exactly what its
controller was given. ``grid.faults`` replaces the base's
``[[faults]]``. A ``T_d`` value sets ``simulation.T_d`` and the steady window
``metrics.steady_from``. An ``initial`` entry replaces the ``[initial]``
table. Random draws are common random numbers: sample ``k`` gives every grid
point the same plant, disturbance and intermittent-fault seeds, so that
controllers are compared on the same plants.

Each case is the fully validated scenario dict; its id is a hash of that dict
(and of the URDF text), so resuming is by content: a case whose result file
exists is not run again, whatever order or sweep file produced it.

Output folder ``OUT/``::

    sweep.json            the sweep as expanded: every case id and its axis values
    cases/<id>.json       one finished case: status, error and traceback, the scenario,
                          metrics, success, ppgeneric version, wall time (written atomically)
    cases/<id>.toml       the same scenario as a file: ``ppgeneric run cases/<id>.toml``
                          reruns that case alone
    results.csv           one row per case (rebuilt from cases/ after every sweep)
    report/report.md      summary report with plots and the worst cases

This module holds the sweep file's schema and its expansion into engine
cases (:mod:`.engine`); :mod:`.sweep_runs` runs them through Dask's
``Client.get_executor()`` (a ``LocalCluster`` sized to the machine when no
scheduler address is given, else the address given, ``tls://`` with a
:class:`distributed.Security`: the same code after the executor), and
:func:`ppgeneric.api.run_sweep` adds the table and report.
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import tomllib
from pydantic import Field, ValidationError, field_validator, model_validator

from ..errors import ScenarioError
from ..fault_modes import FAULT_MODES as MODE_CATALOGUE
from ..fields import MAX_CAMPAIGN_CASES, NonNegativeInt
from ..sim.faults import MODES, TOTAL_LOSS
from . import engine
from .engine import Case, StrictModel, case_id, urdf_of

FAULT_MODES = tuple(m for m in MODES if m != "normal")

#: fault parameters used when a sweep file does not give them: the paper's 70 % effectiveness,
#: a 2 N m bias, a stuck actuator holding the command it had when the fault started
DEFAULT_FAULT_PARAMS: dict[str, dict[str, float]] = {m: dict(f.sweep_params) for m, f in MODE_CATALOGUE.items() if m != "normal"}


def fault_class(mode: str | None) -> str:
    """``none``, ``PLOE`` (loe, bias) or ``TLOE`` (stuck, outage, jammed), as in :mod:`ppgeneric.sim.faults`."""
    if mode in (None, "normal", "none"):
        return "none"
    if mode == "base":
        return "base"
    return "TLOE" if mode in TOTAL_LOSS else "PLOE"


# --------------------------------------------------------------------------- sweep file model


class FaultGrid(StrictModel):
    """Fault axis: every mode x joint x start time (plus one fault-free case for ``normal``)."""

    modes: list[str] | Literal["all"] = "all"
    joints: list[str] | Literal["all", "first_middle_last"] = Field(
        default="all", description='joint names, "all", or "first_middle_last" (joints 1, n // 2 + 1 and n of each robot)')
    starts: list[float] = Field(default_factory=lambda: [1.0])
    duration: Annotated[float | None, engine.positive(" s")] = Field(default=None, description="fault length [s]; default permanent")
    params: dict[str, dict[str, float] | list[dict[str, float]]] = Field(
        default_factory=dict, description="per mode: one table of parameters, or a list of tables (one case per table)")
    intermittent: list[dict[str, Any]] = Field(
        default_factory=list,
        description="intermittent faults, each one case per joint: {mode, rate, mean_duration, start_after, seed, <params>}",
    )

    @field_validator("intermittent")
    @classmethod
    def _intermittent(cls, v):
        allowed = {"mode", "rate", "mean_duration", "start_after", "seed", "effectiveness", "value", "effort_fraction", "amplitude", "omega",
                   "label"}
        for k, f in enumerate(v):
            extra = sorted(set(f) - allowed)
            if extra:
                raise ValueError(f"entry {k}: unknown key(s) {extra}; valid: {', '.join(sorted(allowed))}")
            if f.get("mode") not in FAULT_MODES:
                raise ValueError(f"entry {k}: mode must be one of {', '.join(FAULT_MODES)}, got {f.get('mode')!r}")
            if "value" in f and "effort_fraction" in f:
                raise ValueError(f"entry {k}: give value [N m] or effort_fraction, not both")
        return v

    @field_validator("modes")
    @classmethod
    def _modes(cls, v):
        if v != "all":
            bad = [m for m in v if m not in MODES]
            if bad:
                raise ValueError(f"unknown fault mode(s) {bad}; valid: {', '.join(MODES)} or \"all\"")
            if not v:
                raise ValueError("needs at least one mode")
        return v

    @field_validator("starts")
    @classmethod
    def _starts(cls, v):
        if not v or any(not (math.isfinite(s) and s >= 0) for s in v):
            raise ValueError(f"needs one or more fault start times >= 0 s, got {v}")
        return v

    @field_validator("params")
    @classmethod
    def _params(cls, v):
        bad = sorted(set(v) - set(FAULT_MODES))
        if bad:
            raise ValueError(f"parameters for unknown mode(s) {bad}; valid: {', '.join(FAULT_MODES)}")
        allowed = {"effectiveness", "value", "amplitude", "omega", "effort_fraction"}
        for mode, tables in v.items():
            if isinstance(tables, list) and not tables:
                raise ValueError(f"{mode}: an empty list of parameter tables")
            for p in tables if isinstance(tables, list) else [tables]:
                extra = sorted(set(p) - allowed)
                if extra:
                    raise ValueError(f"{mode}: unknown fault parameter(s) {extra}; valid: {', '.join(sorted(allowed))}")
                if "effort_fraction" in p and "value" in p:
                    raise ValueError(f"{mode}: give value [N m] or effort_fraction (of the joint's effort limit), not both")
                if "effort_fraction" in p and mode != "bias":
                    raise ValueError(f"{mode}: effort_fraction is a bias parameter (value = fraction x the joint's effort limit)")
        return v

    def mode_list(self) -> list[str]:
        return list(MODES) if self.modes == "all" else list(self.modes)

    def params_of(self, mode: str) -> list[dict[str, float]]:
        """The parameter tables of ``mode`` (one case each), defaults filled."""
        given = self.params.get(mode, {})
        tables = given if isinstance(given, list) else [given]
        out = []
        for t in tables:
            d = {**DEFAULT_FAULT_PARAMS.get(mode, {}), **t}
            if "effort_fraction" in d:
                d.pop("value", None)
            out.append(d)
        return out


class Grid(StrictModel):
    """Grid axes; an absent axis keeps the base scenario's value."""

    controllers: list[str | dict[str, Any]] | Literal["all"] = Field(default_factory=lambda: ["base"])
    controller_params: dict[str, Any] = Field(
        default_factory=dict,
        description="parameters given to every grid controller whose parameter model has them (an entry's own win)",
    )
    faults: FaultGrid | None = None
    T_d: list[float] | None = None
    initial: Annotated[list[dict[str, Any]] | None, engine.nonempty("initial condition")] = None

    @field_validator("T_d")
    @classmethod
    def _td(cls, v):
        if v is not None and (not v or any(not (math.isfinite(x) and x > 0) for x in v)):
            raise ValueError(f"needs one or more T_d values > 0 s, got {v}")
        return v

    @field_validator("controllers")
    @classmethod
    def _ctrl(cls, v):
        from ..controllers.registry import REGISTRY, controller_names

        if v == "all":
            return v
        if not v:
            raise ValueError("needs at least one controller")
        for k, c in enumerate(v):
            kind = c if isinstance(c, str) else c.get("kind")
            if kind == "base":
                continue
            if kind not in REGISTRY:
                raise ValueError(f"entry {k}: unknown controller {kind!r}; valid: {', '.join(controller_names())}, \"base\" or \"all\"")
            if isinstance(c, dict) and "label" in c and not isinstance(c["label"], str):
                raise ValueError(f"entry {k}: label must be a string, got {c['label']!r}")
        return v


class RandomAxes(StrictModel):
    """Random axes: ``samples`` seeded draws, crossed with the grid."""

    samples: Annotated[int, engine.at_least(1), Field(le=MAX_CAMPAIGN_CASES)] = 1
    seed: NonNegativeInt = 0
    perturbation_seed: bool = False
    perturbation_size: float | tuple[float, float] | None = None
    disturbance_seed: bool = False
    intermittent_seed: bool = False

    @field_validator("perturbation_size")
    @classmethod
    def _size(cls, v):
        lo, hi = (v, v) if isinstance(v, (int, float)) or v is None else v
        if v is not None and not (0 <= lo <= hi < 1):
            raise ValueError(f"relative perturbation size(s) must satisfy 0 <= lo <= hi < 1, got {v}")
        return v

    @model_validator(mode="after")
    def _varies(self):
        varies = self.perturbation_seed or self.disturbance_seed or self.intermittent_seed or isinstance(self.perturbation_size, tuple)
        if self.samples > 1 and not varies:
            raise ValueError(
                f"samples = {self.samples} but no random axis is on: every sample would be the same case; "
                "set perturbation_seed, disturbance_seed, intermittent_seed = true or perturbation_size = [lo, hi]"
            )
        return self


class SuccessSection(StrictModel):
    """Success = the run completed and every joint's ``|e|`` stayed below the bound on ``t >= T_d``."""

    aleph_inf: float = 0.78
    bound: Annotated[float | None, engine.positive(" rad")] = Field(default=None, description="bound [rad]; default tan(aleph_inf)")

    @field_validator("aleph_inf")
    @classmethod
    def _al(cls, v):
        if not 0 < v < math.pi / 2:
            raise ValueError(f"must be in (0, pi/2) rad, got {v}")
        return v

    def value(self) -> float:
        return float(self.bound) if self.bound is not None else math.tan(self.aleph_inf)


class ReportSection(StrictModel):
    worst: Annotated[int, engine.at_least(0)] = 10


class Sweep(StrictModel):
    """A whole sweep file."""

    name: str = Field(description="the sweep's name (default output folder results/sweeps/<name>)")
    description: str = ""
    base: str | None = Field(default=None, description="base scenario TOML, relative to the sweep file")
    base_robot: str | list[str] | None = Field(
        default=None,
        description="instead of base: the --robot defaults of a robot (example-robot-data name, URDF path, \"chain:N:SEED\"), "
                    "or a list of them (a robot axis)")
    base_robot_options: dict[str, Any] = Field(
        default_factory=dict, description="options of derive_scenario for base_robot: horizon, T_d, perturbation, seed, controller, gravity, criterion, drives")

    @field_validator("base_robot")
    @classmethod
    def _base_robot(cls, v):
        from .robot_base import check_entry

        if v is None:
            return v
        entries = [v] if isinstance(v, str) else v
        if not entries:
            raise ValueError("needs at least one robot")
        for e in entries:
            check_entry(e)
        dup = sorted({e for e in entries if entries.count(e) > 1})
        if dup:
            raise ValueError(f"robot(s) {dup} listed more than once")
        return v

    @field_validator("base_robot_options")
    @classmethod
    def _robot_options(cls, v):
        allowed = {"horizon", "T_d", "perturbation", "seed", "controller", "gravity", "criterion", "drives"}
        extra = sorted(set(v) - allowed)
        if extra:
            raise ValueError(f"unknown option(s) {extra}; valid: {', '.join(sorted(allowed))}")
        return v

    @model_validator(mode="after")
    def _one_base(self):
        if self.base is None and self.base_robot is None:
            raise ValueError("base: required key is missing: give exactly one of base = \"scenario.toml\" (a scenario file) and "
                             "base_robot = \"ur5\" (the --robot defaults of a robot, a URDF path, \"chain:N:SEED\", or a list of them)")
        if self.base is not None and self.base_robot is not None:
            raise ValueError("give exactly one of base (a scenario file) and base_robot (the --robot defaults), not both")
        if self.base is not None and self.base_robot_options:
            raise ValueError("base_robot_options applies to base_robot only (base is a scenario file: use [override])")
        return self

    def robots(self) -> list[str]:
        """The ``base_robot`` entries (empty for a ``base`` file)."""
        if self.base_robot is None:
            return []
        return [self.base_robot] if isinstance(self.base_robot, str) else list(self.base_robot)

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        return engine.check_name(v, "sweep names")
    override: dict[str, Any] = Field(default_factory=dict)
    grid: Grid = Field(default_factory=Grid)
    random: RandomAxes = Field(default_factory=RandomAxes)
    success: SuccessSection = Field(default_factory=SuccessSection)
    report: ReportSection = Field(default_factory=ReportSection)

    #: folder of the sweep file (``base`` is resolved from here)
    base_dir: str = "."

    @property
    def base_path(self) -> Path | None:
        """The base scenario file (``None`` for ``base_robot``)."""
        if self.base is None:
            return None
        p = Path(self.base)
        return p if p.is_absolute() else Path(self.base_dir) / p

    def base_label(self) -> str:
        """The base as a string: the scenario file's path, or ``base_robot = [...]``."""
        if self.base is not None:
            return str(self.base_path.resolve())
        return "base_robot = " + ", ".join(self.robots()) + (f" with {self.base_robot_options}" if self.base_robot_options else "")


def sweep_from_dict(data: dict, base_dir: str | Path = ".", where: str = "") -> Sweep:
    """Validate a sweep given as a dict (e.g. from TOML)."""
    try:
        return Sweep.model_validate({**data, "base_dir": str(base_dir)})
    except ValidationError as e:
        raise ScenarioError(engine.format_validation(e, "sweep", where or "(dict)")) from None


def load_sweep(path: str | os.PathLike) -> Sweep:
    """Read and validate a sweep TOML file."""
    from ..scenario.schema import read_toml

    path = Path(path)
    return sweep_from_dict(read_toml(path, "sweep"), path.parent.resolve(), str(path))


# --------------------------------------------------------------------------- expansion


@dataclass
class Expansion:
    """The expanded sweep: its cases in run order and a count per axis."""

    sweep: Sweep
    cases: list[Case]
    axis_sizes: dict[str, int]
    duplicates: int = 0
    urdf_texts: dict[str, bytes] = field(default_factory=dict)

    def describe(self) -> str:
        parts = " x ".join(f"{n} {k}" for k, n in self.axis_sizes.items())
        dup = f" ({self.duplicates} duplicate(s) merged)" if self.duplicates else ""
        return f"sweep {self.sweep.name!r}: {parts} = {len(self.cases)} cases{dup}"


def _deep_merge(base: dict, patch: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in patch.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _controller_entries(grid: Grid, base_ctrl: dict, robot_defaults=None) -> list[tuple[str, dict]]:
    """``(label, controller table)`` per entry; ``robot_defaults(kind) -> dict``: the ``--robot`` defaults to start from."""
    from ..controllers.registry import REGISTRY, controller_names

    raw = controller_names() if grid.controllers == "all" else grid.controllers

    def with_common(d: dict) -> dict:
        fields = REGISTRY[d["kind"]].params.model_fields
        start = robot_defaults(d["kind"]) if robot_defaults is not None else {}
        return {"kind": d["kind"], **start, **{k: v for k, v in grid.controller_params.items() if k in fields},
                **{k: v for k, v in d.items() if k != "kind"}}

    out: list[tuple[str, dict]] = []
    for c in raw:
        if c == "base" or (isinstance(c, dict) and c.get("kind") == "base"):
            out.append((c.get("label", base_ctrl["kind"]) if isinstance(c, dict) else base_ctrl["kind"], dict(base_ctrl)))
        elif isinstance(c, str):
            out.append((c, with_common({"kind": c})))
        else:
            d = dict(c)
            label = d.pop("label", d["kind"])
            out.append((label, with_common(d)))
    used = {k for _, d in out if d["kind"] in REGISTRY for k in REGISTRY[d["kind"]].params.model_fields}
    unused = sorted(set(grid.controller_params) - used)
    if unused:
        raise ScenarioError(f"grid.controller_params: {unused} is a parameter of none of the grid's controllers "
                            f"({', '.join(sorted({d['kind'] for _, d in out}))})")
    labels = [lab for lab, _ in out]
    dup = sorted({lab for lab in labels if labels.count(lab) > 1})
    if dup:
        raise ScenarioError(f"grid.controllers: label(s) {dup} used more than once; give each gain set its own label = \"...\"")
    return out


def _level(params: dict) -> str | None:
    """A fault's level as a label: ``effectiveness=0.5``, ``effort_fraction=0.1``, ``value=2`` (``None`` without parameters)."""
    keys = [k for k in ("effectiveness", "effort_fraction", "value") if k in params]
    return ",".join(f"{k}={params[k]:g}" for k in keys) or None


def _resolve_effort(params: dict, joint: str, limits: dict[str, float] | None, where: str) -> dict:
    """``effort_fraction`` -> ``value`` = fraction x the joint's effort limit [N m]."""
    if "effort_fraction" not in params:
        return params
    out = dict(params)
    frac = float(out.pop("effort_fraction"))
    lim = None if limits is None else limits.get(joint)
    if lim is None or not math.isfinite(lim) or lim <= 0:
        raise ScenarioError(f"{where}: effort_fraction needs the effort limit of joint {joint!r}, but the base scenario has "
                            f"no finite torque limit for it (plant.torque_limit = \"none\"?); give value [N m] instead")
    out["value"] = frac * float(lim)
    return out


def _fault_entries(fg: FaultGrid | None, joint_names: list[str],
                   limits: dict[str, float] | None = None) -> list[tuple[dict, list[dict] | None, list[dict] | None]]:
    """``(axes, faults, intermittent_faults)`` of every fault case (``None``: keep the base's)."""
    if fg is None:
        return [({"fault_mode": "base", "fault_joint": None, "fault_start": None}, None, None)]
    if fg.joints == "all":
        joints = list(joint_names)
    elif fg.joints == "first_middle_last":
        n = len(joint_names)
        joints = [joint_names[i] for i in sorted({0, n // 2, n - 1})]
    else:
        joints = fg.joints
    bad = [j for j in joints if j not in joint_names]
    if bad:
        raise ScenarioError(f"grid.faults.joints: unknown joint(s) {bad}; the robot's joints are: {', '.join(joint_names)}")
    variants = any(isinstance(v, list) for v in fg.params.values()) or bool(fg.intermittent) or any(
        "effort_fraction" in t for m in fg.params for t in fg.params_of(m))
    out: list[tuple[dict, list[dict] | None, list[dict] | None]] = []
    for mode in fg.mode_list():
        if mode == "normal":
            axes = {"fault_mode": "normal", "fault_joint": None, "fault_start": None}
            out.append(((axes | {"fault_level": None}) if variants else axes, [], [] if fg.intermittent else None))
            continue
        for params in fg.params_of(mode):
            for j in joints:
                for s in fg.starts:
                    f = {"joint": j, "mode": mode, "start": float(s), **_resolve_effort(params, j, limits, f"grid.faults.params.{mode}")}
                    if fg.duration is not None:
                        f["end"] = float(s) + fg.duration
                    axes = {"fault_mode": mode, "fault_joint": j, "fault_start": float(s)}
                    if variants:
                        axes["fault_level"] = _level(params)
                    out.append((axes, [f], [] if fg.intermittent else None))
    for k, spec in enumerate(fg.intermittent):
        spec = dict(spec)
        label = spec.pop("label", None)
        for j in joints:
            f = {"joint": j, **_resolve_effort(spec, j, limits, f"grid.faults.intermittent[{k}]")}
            start = float(f.get("start_after", 0.0))
            axes = {"fault_mode": f"intermittent_{f['mode']}", "fault_joint": j, "fault_start": start,
                    "fault_level": label or _level(spec)}
            out.append((axes, [], [f]))
    return out


def _random_draws(r: RandomAxes, k: int) -> dict:
    """Draw the seeds and size of sample ``k`` (always drawn in the same order, so flags do not shift streams)."""
    rng = np.random.default_rng([r.seed, k])
    pseed, dseed, iseed = (int(x) for x in rng.integers(0, 2**31 - 1, size=3))
    u = float(rng.uniform())
    size = None
    if r.perturbation_size is not None:
        lo, hi = (r.perturbation_size, r.perturbation_size) if isinstance(r.perturbation_size, (int, float)) else r.perturbation_size
        size = float(lo + (hi - lo) * u) if hi > lo else float(lo)
    return {"sample": k, "perturbation_seed": pseed if r.perturbation_seed else None, "perturbation_size": size,
            "disturbance_seed": dseed if r.disturbance_seed else None, "intermittent_seed": iseed if r.intermittent_seed else None}


def _apply_random(d: dict, draw: dict) -> None:
    pert = d.setdefault("plant", {}).setdefault("perturbation", {})
    if draw["perturbation_seed"] is not None:
        pert["seed"] = draw["perturbation_seed"]
    if draw["perturbation_size"] is not None:
        pert["random_size"] = draw["perturbation_size"]
    if draw["disturbance_seed"] is not None:
        for k, dist in enumerate(x for x in d.get("disturbance", []) if x.get("kind") == "noise"):
            dist["seed"] = draw["disturbance_seed"] + k
    if draw["intermittent_seed"] is not None:
        for k, f in enumerate(d.get("intermittent_faults", [])):
            f["seed"] = draw["intermittent_seed"] + k


def _file_base(sweep: Sweep) -> tuple[str | None, dict, str, str]:
    path = sweep.base_path
    if not path.is_file():
        raise ScenarioError(f"base scenario not found: {path} (base = {sweep.base!r}, relative to {sweep.base_dir})")
    try:
        base_raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"base scenario {path} is not valid TOML: {e}") from None
    return None, base_raw, str(path.parent.resolve()), path.name


def _bases(sweep: Sweep) -> list[tuple[str | None, dict, str, str]]:
    """``(robot label or None, raw base dict, base folder, description)`` of every base of the sweep."""
    if sweep.base is not None:
        return [_file_base(sweep)]
    from .robot_base import derive_base

    out = []
    for entry in sweep.robots():
        rb = derive_base(entry, sweep.base_dir, sweep.base_robot_options)
        out.append((rb.label, rb.data, rb.base_dir, f"the --robot defaults of {entry}"))
    return out


def expand(sweep: Sweep) -> Expansion:
    """All cases of a sweep, in run order (robot, sample, fault, T_d, initial condition, controller).

    Raises :class:`ScenarioError` for problems of the sweep itself (missing or
    invalid base scenario, unknown joints, random axes with nothing to seed);
    a generated scenario that does not validate becomes a case that will fail.
    """
    cases: list[Case] = []
    texts: dict[str, bytes] = {}
    seen: set[str] = set()
    duplicates = 0
    sizes: dict[str, int] = {}
    bases = _bases(sweep)
    for robot_label, base_raw, base_dir, base_name in bases:
        n_dup, sz = _expand_base(sweep, robot_label, base_raw, base_dir, base_name, cases, texts, seen)
        duplicates += n_dup
        for k, v in sz.items():
            sizes[k] = max(sizes.get(k, 0), v)
        if len(cases) > MAX_CAMPAIGN_CASES:
            raise ScenarioError(f"the sweep expands to more than {MAX_CAMPAIGN_CASES:,} cases; at most {MAX_CAMPAIGN_CASES:,} per sweep file: split it")
    if sweep.base_robot is not None:
        sizes = {"robots": len(bases), **{("faults (largest robot)" if k == "faults" else k): v for k, v in sizes.items()}}
    return Expansion(sweep, cases, sizes, duplicates, texts)


def _expand_base(sweep: Sweep, robot_label: str | None, base_raw: dict, base_dir: str, base_name: str,
                 cases: list[Case], texts: dict[str, bytes], seen: set[str]) -> tuple[int, dict[str, int]]:
    from ..scenario.assembly import build_robot, torque_limit_of
    from ..scenario.schema import scenario_from_dict, scenario_to_dict

    where = f"{base_name} with the sweep's [override]"
    base = _deep_merge(base_raw, sweep.override)
    base_sc = scenario_from_dict(base, base_dir, where)
    robot = build_robot(base_sc)
    r = sweep.random
    if r.disturbance_seed and not any(d.kind == "noise" for d in base_sc.disturbance):
        raise ScenarioError("random.disturbance_seed: the base scenario has no disturbance of kind = \"noise\" to seed")
    fg = sweep.grid.faults
    if r.intermittent_seed and not base_sc.intermittent_faults and not (fg is not None and fg.intermittent):
        raise ScenarioError("random.intermittent_seed: the base scenario has no [[intermittent_faults]] to seed")
    base = scenario_to_dict(base_sc)  # defaults filled: every case is the complete scenario
    lim = torque_limit_of(base_sc, robot)
    if lim is None:  # "urdf": the URDF's effort limits, as the plant uses them
        lim = robot.effort_limit
    limits = None if lim is None else {n: float(x) for n, x in zip(robot.joint_names, np.broadcast_to(lim, (robot.nv,)))}

    robot_defaults = None
    if robot_label is not None:  # base_robot: each controller on its own --robot defaults for this robot
        from ..controllers.registry import REGISTRY

        home = np.asarray((base.get("reference") or {}).get("home") or np.zeros(robot.nv), dtype=float)

        def robot_defaults(kind: str) -> dict:
            return copy.deepcopy(REGISTRY[kind].defaults_for(robot, home)) if kind in REGISTRY else {}

    controllers = _controller_entries(sweep.grid, base["controller"], robot_defaults)
    prefix = f"{robot_label}: " if robot_label is not None else ""
    try:
        faults = _fault_entries(fg, robot.joint_names, limits)
    except ScenarioError as e:
        raise ScenarioError(prefix + str(e)) from None
    tds = sweep.grid.T_d or [None]
    inits = sweep.grid.initial or [None]
    count = r.samples * len(faults) * len(tds) * len(inits) * len(controllers)
    if count + len(cases) > MAX_CAMPAIGN_CASES:
        raise ScenarioError(f"the sweep expands to {count + len(cases):,} cases (robots x samples x faults x T_d x initial x controllers); "
                            f"at most {MAX_CAMPAIGN_CASES:,} per sweep file: split it")
    draws = [_random_draws(r, k) for k in range(r.samples)]
    urdf_path, urdf_sha = urdf_of(base, base_dir)
    if urdf_path is not None and urdf_sha:
        texts[urdf_sha] = urdf_path.read_bytes()

    duplicates = 0
    for draw in draws:
        for fault_axes, fault_list, intermittent_list in faults:
            for td in tds:
                for ki, init in enumerate(inits):
                    for label, ctrl in controllers:
                        d = copy.deepcopy(base)
                        fault_s = fault_axes["fault_mode"] + (f"@{fault_axes['fault_joint']}:{fault_axes['fault_start']:g}s" if fault_axes["fault_joint"] else "")
                        if fault_axes.get("fault_level"):
                            fault_s += f"[{fault_axes['fault_level']}]"
                        robot_s = f"{robot_label}:" if robot_label is not None else ""
                        d["name"] = f"{sweep.name}:{robot_s}{label}:{fault_s}"
                        d["description"] = (f"case of sweep {sweep.name!r} on {base_name}: controller {label}, fault {fault_s}, "
                                            f"sample {draw['sample']}")
                        d["controller"] = copy.deepcopy(ctrl)
                        if fault_list is not None:
                            d["faults"] = copy.deepcopy(fault_list)
                        if intermittent_list is not None:
                            d["intermittent_faults"] = copy.deepcopy(intermittent_list)
                        if td is not None:
                            d["simulation"]["T_d"] = float(td)
                            d["metrics"]["steady_from"] = float(td)
                            if "T_d" in d["controller"]:
                                d["controller"]["T_d"] = float(td)
                        init_label = None
                        if init is not None:
                            initial = copy.deepcopy(init)
                            init_label = str(initial.pop("label", f"ic{ki}"))
                            d["initial"] = initial
                        _apply_random(d, draw)
                        invalid = None
                        try:
                            d = scenario_to_dict(scenario_from_dict(d, base_dir, f"case {label}"))
                        except ScenarioError as e:
                            invalid = str(e)
                        cid = case_id(d, urdf_sha)
                        if cid in seen:
                            duplicates += 1
                            continue
                        seen.add(cid)
                        axes = {
                            **({"robot": robot_label} if robot_label is not None else {}),
                            "controller": label,
                            "controller_kind": ctrl["kind"],
                            **fault_axes,
                            "fault_class": fault_class(fault_axes["fault_mode"].removeprefix("intermittent_")),
                            "T_d": float(d["simulation"]["T_d"]) if isinstance(d.get("simulation"), dict) else td,
                            "initial": init_label if init_label is not None else "base",
                            **draw,
                        }
                        cases.append(Case(cid, d, axes, base_dir, urdf_sha, invalid, {"success_bound": sweep.success.value()}))
    sizes = {"controllers": len(controllers), "faults": len(faults), "T_d": len(tds), "initial conditions": len(inits), "random samples": len(draws)}
    return duplicates, sizes


__all__ = ["DEFAULT_FAULT_PARAMS", "Expansion", "FaultGrid", "Grid", "RandomAxes", "Sweep", "expand", "fault_class", "load_sweep",
           "sweep_from_dict"]
