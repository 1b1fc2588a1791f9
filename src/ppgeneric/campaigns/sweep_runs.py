"""A sweep's cases on the campaign engine: the per-case summary and success check, running (the folder: :mod:`.sweep_folder`).

Output folder ``OUT/`` (everything is written inside it, atomically)::

    sweep.json            the sweep as expanded: every case id and its axis values
    cases/<id>.json       one finished case (a :class:`~.engine.CaseRecord`): status, error and
                          traceback, metrics, summary, assessments, the scenario, version, timings
    cases/<id>.toml       the same scenario as a file: ``ppgeneric run cases/<id>.toml`` reruns it alone
"""

from __future__ import annotations

import json
import os
import subprocess
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..metrics import Metrics
from ..storage import atomic_write_json, to_jsonable
from .engine import (
    Case,
    CaseRecord,
    Job,
    execute_case,
    open_pool,
    run_cases,
)
from .sweep import Expansion, Sweep, expand, load_sweep
from .sweep_folder import case_dir, finished_ids, read_case, store_of, write_case_toml  # noqa: F401  (re-exported)


def success_of(t: np.ndarray, error: np.ndarray, T_d: float, bound: float, joints: list[int]) -> dict:
    """Largest ``|e_i| / bound`` over ``t >= T_d`` and the joints given; success if below 1."""
    window = np.asarray(t) >= T_d - 1e-12
    if not joints or not np.any(window):
        return {"max_error": float("nan"), "ratio": float("nan")}
    m = float(np.max(np.abs(np.asarray(error)[np.ix_(window, joints)])))
    return {"max_error": m, "ratio": m / bound}


def declarations(result) -> dict:
    """The diagnosis layer's dead-joint declarations of a run (controllers with accommodation; empty otherwise).

    ``declared_dead``: the joints ever declared dead (``;``-joined, ``""`` if none);
    ``first_declaration_s``: the time of the first declaration [s] (NaN if none).
    """
    rep = getattr(result, "controller_report", None) or {}
    acc = rep.get("accommodation") if isinstance(rep, dict) else None
    if not isinstance(acc, dict):
        return {}
    swaps = [s for s in acc.get("repartitions", []) if s.get("dead")]
    names: list[str] = []
    for s in swaps:
        names += [n for n in s["dead"] if n not in names]
    return {"declared_dead": ";".join(names), "first_declaration_s": float(swaps[0]["t"]) if swaps else float("nan")}


def off_track(case: Case, result) -> dict:
    """``first_off_track_s``: when the first fault's joint, if the fault kills it (stuck, outage, jammed), first leaves half
    its envelope (``|e| >`` :data:`ppgeneric.recovery.OFF_TRACK`) from the fault's start on [s] (``None``: never, or no
    such fault; ``None`` rather than NaN so that two records of the same case compare equal).

    The clock of the diagnoser's latency that a causal detector is judged by: a dead joint that has not yet moved
    off its reference has given little to detect.
    """
    from ..fault_modes import TOTAL_LOSS
    from ..recovery import first_off_track

    faults = [f for f in (case.scenario.get("faults") or []) if f.get("mode") in TOTAL_LOSS]
    names = list(getattr(result, "joint_names", []) or [])
    if not faults or faults[0].get("joint") not in names:
        return {"first_off_track_s": None}
    f = faults[0]
    t = first_off_track(result.t, result.error, names.index(f["joint"]), float(f.get("start", 0.0)))
    return {"first_off_track_s": None if np.isnan(t) else t}


def _summary(case: Case, rec: CaseRecord, result) -> dict:
    """The record's flat values: Table V (:func:`summarize`) and the success check against the sweep's bound."""
    if rec.metrics is None or result is None:
        return {}
    bound = float(case.params["success_bound"])
    T_d = float(case.scenario["simulation"]["T_d"])
    actuated = [i for i, n in enumerate(result.joint_names) if n not in set(rec.metrics.lost_joints)]
    s_all = success_of(result.t, result.error, T_d, bound, list(range(result.n)))
    s_act = success_of(result.t, result.error, T_d, bound, actuated)
    ok = result.completed
    return summarize(rec.metrics) | declarations(result) | off_track(case, result) | {
        "success_bound": bound,
        "steady_max_error": s_all["max_error"],
        "steady_envelope_ratio": s_all["ratio"],
        "success": bool(ok and s_all["ratio"] < 1.0),
        "actuated_steady_max_error": s_act["max_error"],
        "success_actuated": bool(ok and (s_act["ratio"] < 1.0 if actuated else True)),
    }


#: what every sweep case runs: the simulation, the assessors and the success check
SWEEP_JOB = Job(summarize=_summary)


def run_case(payload: dict, urdf_texts: dict[str, bytes | str] | None = None) -> dict:
    """Run one case given as a plain dict (``id``, ``scenario``, ``base_dir``, ``success_bound``, ...) and return its record dict."""
    case = Case(payload["id"], payload["scenario"], payload.get("axes", {}), payload["base_dir"], payload.get("urdf_sha256"),
                payload.get("invalid"), {"success_bound": payload["success_bound"]})
    return execute_case(case, SWEEP_JOB, urdf_texts).to_dict()


def summarize(metrics: Metrics | dict) -> dict:
    """Flat metrics of one case, the columns of ``results.csv`` (Table V, whole and steady, all and actuated joints)."""
    m = metrics if isinstance(metrics, Metrics) else Metrics.from_dict(metrics)
    out: dict[str, Any] = {
        "completed": m.completed,
        "simulated_time": m.simulated_time,
        "divergence_t": m.divergence.t if m.divergence else None,
        "divergence_joint": m.divergence.joint if m.divergence else None,
        "lost_actuation": ";".join(m.lost_joints),
    }
    for js, prefix in ((m.all_joints, ""), (m.actuated_joints, "actuated_")):
        for window in ("steady", "whole"):
            w = js.window(window)
            for stat in ("RMSE", "ME", "SD", "MAE"):
                out[f"{prefix}{window}_{stat}"] = getattr(w, stat)
    for name, pj in m.all_joints.per_joint.items():
        out[f"steady_RMSE[{name}]"] = pj.steady.RMSE
        out[f"steady_MAE[{name}]"] = pj.steady.MAE
    if m.envelope is not None:
        out["own_envelope_samples_outside_steady"] = m.envelope.steady.samples_outside
    out["torque_saturated_s"] = float(sum(m.torque_differs_from_command_s.values()))
    return out


def _source_revision() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5)
        if rev.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--", "."], capture_output=True, text=True, timeout=5)
        return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def _write_sweep_json(out: Path, exp: Expansion, sweep_file: str | None) -> None:
    sw = exp.sweep
    atomic_write_json(out / "sweep.json", {
        "name": sw.name,
        "description": sw.description,
        "sweep_file": sweep_file,
        "sweep": sw.model_dump(mode="json", exclude={"base_dir"}),
        "base_scenario": sw.base_label(),
        "count": len(exp.cases),
        "axis_sizes": exp.axis_sizes,
        "success_bound": sw.success.value(),
        "worst": sw.report.worst,
        "cases": [{"id": c.id, "axes": c.axes} for c in exp.cases],
    })


def _commit_case(out: Path, case: Case, rec: CaseRecord, extra: dict) -> None:
    """Write ``cases/<id>.toml`` then ``cases/<id>.json`` (the JSON marks the case as done)."""
    cdir = case_dir(out)
    rec.extra = {**rec.extra, **extra, "scenario": case.scenario, "base_dir": case.base_dir, "urdf_sha256": case.urdf_sha256}
    try:
        write_case_toml(cdir / f"{case.id}.toml", case.scenario, case.base_dir,
                        f"ppgeneric sweep case {case.id} ({extra.get('sweep')}): {json.dumps(to_jsonable(case.axes))}\nrerun alone: ppgeneric run {cdir / case.id}.toml")
        rec.extra["case_toml"] = f"{case.id}.toml"
    except Exception as e:  # noqa: BLE001 - the result matters more than its convenience copy
        rec.extra["case_toml"] = None
        rec.extra["case_toml_error"] = f"{type(e).__name__}: {e}"
    store_of(out).write(rec)


# --------------------------------------------------------------------------- running


@dataclass
class SweepRun:
    """What one ``run_sweep`` call did."""

    out: Path
    expansion: Expansion
    skipped: int
    ran: dict[str, str]
    interrupted: bool = False
    session: str = ""
    elapsed_s: float = 0.0
    startup_s: float = 0.0
    workers: int = 0
    table: Any = None
    #: ``{case id: times it was started again}`` for the cases whose worker died under them (then rerun)
    reruns: dict[str, int] = field(default_factory=dict)

    @property
    def total(self) -> int:
        return len(self.expansion.cases)


def execute_sweep(
    sweep: Sweep | str | os.PathLike,
    out: str | os.PathLike | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    max_cases: int | None = None,
    retry_failed: bool = False,
    progress: bool = True,
    log=print,
    security=None,
    job: Job = SWEEP_JOB,
) -> SweepRun:
    """Run every missing case of a sweep on Dask distributed (no table or report: :func:`ppgeneric.api.run_sweep` adds them).

    Args:
        sweep: a :class:`Sweep` or a sweep TOML path.
        out: output folder (default ``results/sweeps/<name>``); cases already
            finished there are skipped. Everything is written inside it.
        scheduler: address of a running Dask scheduler (``tcp://host:8786``,
            ``tls://host:8786`` with ``security``); ``None`` starts a local cluster
            with ``workers`` processes (default one per available CPU), one thread each.
        workers: size of the local cluster (ignored with ``scheduler``).
        max_cases: run at most this many of the missing cases, then stop.
        retry_failed: run again cases recorded as ``failed``.
        progress: show a progress bar over the cases.
        log: where the case count and status lines go (default ``print``).
        security: a :class:`distributed.Security` (see :func:`~.engine.tls_security`).
        job: what each case runs (the default: simulation, assessors, success check).

    """
    sweep_file = None
    if not isinstance(sweep, Sweep):
        sweep_file = str(Path(sweep).resolve())
        sweep = load_sweep(sweep)
    exp = expand(sweep)
    out = Path(out) if out is not None else Path("results") / "sweeps" / sweep.name
    log(exp.describe())
    out.mkdir(parents=True, exist_ok=True)
    _write_sweep_json(out, exp, sweep_file)
    done = finished_ids(out, retry_failed)
    todo = [c for c in exp.cases if c.id not in done]
    skipped = len(exp.cases) - len(todo)
    if max_cases is not None:
        todo = todo[: max(0, max_cases)]
    log(f"{skipped} already done in {out}, {len(todo)} to run" + (f" (limited by max_cases = {max_cases})" if max_cases is not None else ""))
    session = uuid.uuid4().hex[:12]
    extra = {"sweep": sweep.name, "session": session, "source_revision": _source_revision()}
    run = SweepRun(out, exp, skipped, {}, session=session)
    t0 = time.perf_counter()

    def commit(case: Case, rec: CaseRecord) -> None:
        _commit_case(out, case, rec, extra)
        run.ran[case.id] = rec.status
        if rec.reruns:
            run.reruns[case.id] = rec.reruns
        run.elapsed_s = time.perf_counter() - t0  # up to the last result: cluster shutdown not counted

    if todo:
        try:
            with open_pool("dask", workers, scheduler, security) as pool:
                run.workers, run.startup_s = pool.workers, pool.startup_s
                log(f"running on {pool.where}")
                run_cases(todo, job, pool, commit, shared=exp.urdf_texts or None, progress=sweep.name if progress else None)
        except KeyboardInterrupt:
            run.interrupted = True
    run.elapsed_s = run.elapsed_s or time.perf_counter() - t0
    return run


__all__ = ["SWEEP_JOB", "SweepRun", "case_dir", "execute_sweep", "finished_ids", "read_case", "run_case", "store_of", "success_of",
           "summarize", "write_case_toml"]
