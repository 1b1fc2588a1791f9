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

Axis semantics: a controller entry is a registered name (that controller with
its registry defaults), ``"base"`` (the base scenario's controller table), or
a table ``{kind = ..., label = ..., <params>}`` (a gain set); ``"all"`` means
every registered controller. ``controller_params`` go to every controller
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
:func:`ppgeneric.report.sweep.run_sweep` adds the table and report.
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
from ..faults import MODES, TOTAL_LOSS
from . import engine
from ..fields import MAX_CAMPAIGN_CASES, NonNegativeInt
from .engine import Case, StrictModel, case_id, urdf_of

FAULT_MODES = tuple(m for m in MODES if m != "normal")

#: fault parameters used when a sweep file does not give them: the paper's 70 % effectiveness,
#: a 2 N m bias, a stuck actuator holding the command it had when the fault started
DEFAULT_FAULT_PARAMS: dict[str, dict[str, float]] = {
    "loe": {"effectiveness": 0.7},
    "bias": {"value": 2.0},
    "stuck": {},
    "outage": {},
    "jammed": {},
}


def fault_class(mode: str | None) -> str:
    """``none``, ``PLOE`` (loe, bias) or ``TLOE`` (stuck, outage, jammed), as in :mod:`ppgeneric.faults`."""
    if mode in (None, "normal", "none"):
        return "none"
    if mode == "base":
        return "base"
    return "TLOE" if mode in TOTAL_LOSS else "PLOE"


# --------------------------------------------------------------------------- sweep file model


class FaultGrid(StrictModel):
    """Fault axis: every mode x joint x start time (plus one fault-free case for ``normal``)."""

    modes: list[str] | Literal["all"] = "all"
    joints: list[str] | Literal["all"] = "all"
    starts: list[float] = Field(default_factory=lambda: [1.0])
    duration: Annotated[float | None, engine.positive(" s")] = Field(default=None, description="fault length [s]; default permanent")
    params: dict[str, dict[str, float]] = Field(default_factory=dict)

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
        allowed = {"effectiveness", "value", "amplitude", "omega"}
        for mode, p in v.items():
            extra = sorted(set(p) - allowed)
            if extra:
                raise ValueError(f"{mode}: unknown fault parameter(s) {extra}; valid: {', '.join(sorted(allowed))}")
        return v

    def mode_list(self) -> list[str]:
        return list(MODES) if self.modes == "all" else list(self.modes)

    def params_of(self, mode: str) -> dict[str, float]:
        return {**DEFAULT_FAULT_PARAMS.get(mode, {}), **self.params.get(mode, {})}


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
    base: str = Field(description="base scenario TOML, relative to the sweep file")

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
    def base_path(self) -> Path:
        p = Path(self.base)
        return p if p.is_absolute() else Path(self.base_dir) / p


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


def _controller_entries(grid: Grid, base_ctrl: dict) -> list[tuple[str, dict]]:
    from ..controllers.registry import REGISTRY, controller_names

    raw = controller_names() if grid.controllers == "all" else grid.controllers

    def with_common(d: dict) -> dict:
        fields = REGISTRY[d["kind"]].params.model_fields
        return {"kind": d["kind"], **{k: v for k, v in grid.controller_params.items() if k in fields}, **{k: v for k, v in d.items() if k != "kind"}}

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


def _fault_entries(fg: FaultGrid | None, joint_names: list[str]) -> list[tuple[dict, list[dict]]]:
    if fg is None:
        return [({"fault_mode": "base", "fault_joint": None, "fault_start": None}, None)]  # type: ignore[list-item]
    joints = joint_names if fg.joints == "all" else fg.joints
    bad = [j for j in joints if j not in joint_names]
    if bad:
        raise ScenarioError(f"grid.faults.joints: unknown joint(s) {bad}; the robot's joints are: {', '.join(joint_names)}")
    out: list[tuple[dict, list[dict]]] = []
    for mode in fg.mode_list():
        if mode == "normal":
            out.append(({"fault_mode": "normal", "fault_joint": None, "fault_start": None}, []))
            continue
        for j in joints:
            for s in fg.starts:
                f = {"joint": j, "mode": mode, "start": float(s), **fg.params_of(mode)}
                if fg.duration is not None:
                    f["end"] = float(s) + fg.duration
                out.append(({"fault_mode": mode, "fault_joint": j, "fault_start": float(s)}, [f]))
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


def expand(sweep: Sweep) -> Expansion:
    """All cases of a sweep, in run order (sample, fault, T_d, initial condition, controller).

    Raises :class:`ScenarioError` for problems of the sweep itself (missing or
    invalid base scenario, unknown joints, random axes with nothing to seed);
    a generated scenario that does not validate becomes a case that will fail.
    """
    from ..scenario.schema import build_robot, scenario_from_dict, scenario_to_dict

    path = sweep.base_path
    if not path.is_file():
        raise ScenarioError(f"base scenario not found: {path} (base = {sweep.base!r}, relative to {sweep.base_dir})")
    try:
        base_raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"base scenario {path} is not valid TOML: {e}") from None
    base_dir = str(path.parent.resolve())
    base = _deep_merge(base_raw, sweep.override)
    base_sc = scenario_from_dict(base, base_dir, f"{path} with the sweep's [override]")
    robot = build_robot(base_sc)
    r = sweep.random
    if r.disturbance_seed and not any(d.kind == "noise" for d in base_sc.disturbance):
        raise ScenarioError("random.disturbance_seed: the base scenario has no disturbance of kind = \"noise\" to seed")
    if r.intermittent_seed and not base_sc.intermittent_faults:
        raise ScenarioError("random.intermittent_seed: the base scenario has no [[intermittent_faults]] to seed")
    base = scenario_to_dict(base_sc)  # defaults filled: every case is the complete scenario

    controllers = _controller_entries(sweep.grid, base["controller"])
    faults = _fault_entries(sweep.grid.faults, robot.joint_names)
    tds = sweep.grid.T_d or [None]
    inits = sweep.grid.initial or [None]
    count = r.samples * len(faults) * len(tds) * len(inits) * len(controllers)
    if count > MAX_CAMPAIGN_CASES:
        raise ScenarioError(f"the sweep expands to {count:,} cases (samples x faults x T_d x initial x controllers); "
                            f"at most {MAX_CAMPAIGN_CASES:,} per sweep file: split it")
    draws = [_random_draws(r, k) for k in range(r.samples)]
    urdf_path, urdf_sha = urdf_of(base, base_dir)
    texts = {urdf_sha: urdf_path.read_bytes()} if urdf_path is not None and urdf_sha else {}

    cases: list[Case] = []
    seen: set[str] = set()
    duplicates = 0
    for draw in draws:
        for fault_axes, fault_list in faults:
            for td in tds:
                for ki, init in enumerate(inits):
                    for label, ctrl in controllers:
                        d = copy.deepcopy(base)
                        fault_s = fault_axes["fault_mode"] + (f"@{fault_axes['fault_joint']}:{fault_axes['fault_start']:g}s" if fault_axes["fault_joint"] else "")
                        d["name"] = f"{sweep.name}:{label}:{fault_s}"
                        d["description"] = f"case of sweep {sweep.name!r} on {path.name}: controller {label}, fault {fault_s}, sample {draw['sample']}"
                        d["controller"] = copy.deepcopy(ctrl)
                        if fault_list is not None:
                            d["faults"] = copy.deepcopy(fault_list)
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
                            "controller": label,
                            "controller_kind": ctrl["kind"],
                            **fault_axes,
                            "fault_class": fault_class(fault_axes["fault_mode"]),
                            "T_d": float(d["simulation"]["T_d"]) if isinstance(d.get("simulation"), dict) else td,
                            "initial": init_label if init_label is not None else "base",
                            **draw,
                        }
                        cases.append(Case(cid, d, axes, base_dir, urdf_sha, invalid, {"success_bound": sweep.success.value()}))
    sizes = {"controllers": len(controllers), "faults": len(faults), "T_d": len(tds), "initial conditions": len(inits), "random samples": len(draws)}
    return Expansion(sweep, cases, sizes, duplicates, texts)


__all__ = ["DEFAULT_FAULT_PARAMS", "Expansion", "FaultGrid", "Grid", "RandomAxes", "Sweep", "expand", "fault_class", "load_sweep",
           "sweep_from_dict"]
