"""The campaign engine: cases, content ids, execution on any executor, per-case records.

Study files (:mod:`.study`) and sweep files (:mod:`.sweep`) are two front-ends:
each validates its own file and expands it into :class:`Case` objects; this
module runs them and records what happened.

- A :class:`Case` is a complete scenario dict plus its labels (axis values);
  its id is the content hash :func:`case_id` (SHA-256 of canonical JSON), so the
  same content has the same id in any order, process or file.
- :func:`execute_case` runs one case in a worker and returns a
  :class:`CaseRecord`; it never raises (a failure is a record with the error
  and traceback). After the simulation, the per-case assessors
  (:data:`DEFAULT_ASSESSORS`, the one hook for issue 11's feasibility and
  recovery checks) and the front-end's own analysis run on the result.
- :func:`run_cases` submits cases to any :class:`concurrent.futures.Executor`:
  a local :class:`~concurrent.futures.ProcessPoolExecutor`, Dask's
  ``Client.get_executor()`` (see :func:`open_pool`), or none (in this process).
  A case whose worker dies (a SIGKILL, the OOM killer) is run again, up to
  :data:`RERUNS` times (a broken local process pool is replaced; Dask
  reschedules by itself and the record counts its attempts); only then is it a
  ``lost`` record. Every case gets exactly one record, and a rerun one says so
  (``reruns`` in its record). The others go on.
- :class:`RecordStore` keeps one JSON record per case, written atomically:
  resuming is skipping the ids already recorded as finished.

Trust: with Dask, cases and records travel as pickles between the client,
the scheduler and the workers; run only on clusters you trust (docs/campaigns.md).
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import json
import math
import os
import re
import shutil
import socket
import stat
import tempfile
import time
import traceback
import uuid
from concurrent.futures import Executor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from pydantic import AfterValidator, ValidationError

from .. import __version__
from ..errors import ScenarioError
from ..fields import (
    StrictModel,  # the one strict base of every input file (no unknown keys, no NaN/inf)
)
from ..metrics import Metrics
from ..storage import atomic_path, atomic_write_json

#: statuses of a finished case (not run again on resume); "lost" (the worker died) is retried
FINISHED = ("ok", "diverged", "failed")

#: Per-case assessors run on every completed simulation: ``"module:function"`` names, each called as
#: ``f(setup, result, metrics) -> dict`` with any of :data:`ASSESSMENT_FIELDS`. This is the one hook
#: for issue 11 (``ppgeneric.feasibility.assess``, ``ppgeneric.recovery``); names travel to the workers.
DEFAULT_ASSESSORS: tuple[str, ...] = ("ppgeneric.campaigns.assessors:feasibility", "ppgeneric.campaigns.assessors:recovery")

#: Optional per-case results of the assessors, written to records and results tables (empty when not computed).
#: ``feasible``: the causal ORACLE (told each fault a detection delay late) tracks; ``feasible_informed``: the
#: ORACLE told each fault at once tracks (issue 17; :mod:`ppgeneric.feasibility`).
ASSESSMENT_FIELDS = ("feasible", "feasible_informed", "feasibility_margin", "recovered", "excursion_ratio")

#: Names of studies, sweeps and fault cases (used in file and folder names): no path separators, no "..".
NAME_PATTERN = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_name(v: str, what: str = "names") -> str:
    """Return ``v`` if it is a safe file name (letters, digits, ``_`` and ``-``), else raise ``ValueError``."""
    if not NAME_PATTERN.match(v):
        raise ValueError(f"{what} are letters, digits, '_' and '-' (used in file names), got {v!r}")
    return v


# --------------------------------------------------------------------------- file models


def positive(unit: str = "") -> AfterValidator:
    """A field check: ``None`` or a finite number > 0 (``unit`` in the message, e.g. ``" s"``)."""
    def check(v):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ValueError(f"must be > 0{unit}, got {v}")
        return v
    return AfterValidator(check)


def at_least(lo: int) -> AfterValidator:
    """A field check: an integer ``>= lo``."""
    def check(v):
        if v < lo:
            raise ValueError(f"must be >= {lo}, got {v}")
        return v
    return AfterValidator(check)


def nonempty(what: str) -> AfterValidator:
    """A field check: a list with at least one ``what``."""
    def check(v):
        if v is not None and not v:
            raise ValueError(f"needs at least one {what}")
        return v
    return AfterValidator(check)


def format_validation(err: ValidationError, what: str, where: str) -> str:
    """One line per problem, naming the key: ``invalid <what> <where>:`` then ``  key: message (got ...)``."""
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"] if not str(p).startswith("function-")) or "(top level)"
        msg = "unknown key" if e["type"] == "extra_forbidden" else "required key is missing" if e["type"] == "missing" else e["msg"]
        got = e.get("input")
        got_s = "" if e["type"] == "missing" or isinstance(got, dict) else f" (got {got!r})"
        lines.append(f"  {key}: {msg}{got_s}")
    return f"invalid {what} {where}:\n" + "\n".join(lines)


# --------------------------------------------------------------------------- cases and ids


def canonical_json(obj: Any) -> str:
    """Canonical JSON text of ``obj`` (sorted keys, no spaces, non-finite floats as strings)."""
    from ..storage import to_jsonable

    return json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"), allow_nan=False)


def case_id(scenario: dict, urdf_sha256: str | None = None) -> str:
    """Content id of a case: 16 hex digits of SHA-256 over the canonical JSON of the scenario (and URDF hash)."""
    payload = canonical_json({"scenario": scenario, "urdf_sha256": urdf_sha256})
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


_ID = re.compile(r"^[0-9a-f]{16}$")


def is_case_id(s: Any) -> bool:
    """Whether ``s`` looks like a :func:`case_id` (what may be used as a file name)."""
    return isinstance(s, str) and bool(_ID.match(s))


@dataclass(frozen=True)
class Case:
    """One case of a campaign: a complete scenario dict, its labels and its content id.

    Attributes:
        id: :func:`case_id` of the scenario (and URDF text): the same content, the same id.
        scenario: the scenario as a plain dict (validated, defaults filled).
        labels: the axis values that produced it (controller, fault, sample, ...).
        base_dir: folder relative paths of the scenario are resolved from.
        urdf_sha256: SHA-256 of the URDF file's bytes (``None`` for a named robot).
        invalid: the validation error of a generated scenario that does not validate
            (the case is recorded as failed, not run).
        params: the front-end's per-case settings for its analysis.

    """

    id: str
    scenario: dict
    labels: dict
    base_dir: str
    urdf_sha256: str | None = None
    invalid: str | None = None
    params: dict = field(default_factory=dict)

    @property
    def axes(self) -> dict:
        """The labels (the sweep's name for them)."""
        return self.labels


# --------------------------------------------------------------------------- records


@dataclass
class CaseRecord:
    """What happened to one case: status, timings, typed metrics or the error.

    ``status``: ``ok`` (completed), ``diverged`` (stopped early; metrics up to
    there), ``failed`` (raised: ``error`` and ``traceback``) or ``lost`` (the
    worker died). ``summary``: the front-end's flat values (a results-table row);
    ``analysis``: the front-end's in-memory extras (not written); ``extra``:
    further fields written with the record as they are.
    """

    id: str
    status: str = "failed"
    labels: dict = field(default_factory=dict)
    error: str | None = None
    traceback: str | None = None
    metrics: Metrics | None = None
    summary: dict = field(default_factory=dict)
    host: str | None = None
    pid: int | None = None
    started_at: str | None = None
    finished_at: str | None = None
    wall_time_s: float | None = None
    cpu_time_s: float | None = None
    simulate_s: float | None = None  # of wall_time_s, the simulation alone (the rest: validation, build, metrics, assessors)
    ppgeneric_version: str = __version__
    feasible: bool | None = None
    feasible_informed: bool | None = None
    feasibility_margin: float | None = None
    recovered: bool | None = None
    excursion_ratio: float | None = None
    assessment_error: str | None = None
    analysis: Any = None
    extra: dict = field(default_factory=dict)

    @property
    def ran(self) -> bool:
        """The simulation ran (to the end or to a divergence): there are metrics."""
        return self.status in ("ok", "diverged") and self.metrics is not None

    def assessment(self) -> dict:
        return {k: getattr(self, k) for k in ASSESSMENT_FIELDS}

    def to_dict(self) -> dict:
        """The record as written to ``cases/<id>.json`` (``analysis`` left out)."""
        d = {"id": self.id, "status": self.status, "error": self.error, "traceback": self.traceback,
             "metrics": None if self.metrics is None else self.metrics.to_dict(), "summary": self.summary,
             "host": self.host, "pid": self.pid, "started_at": self.started_at, "wall_time_s": self.wall_time_s,
             "cpu_time_s": self.cpu_time_s, "simulate_s": self.simulate_s, "finished_at": self.finished_at, "ppgeneric_version": self.ppgeneric_version,
             **self.assessment()}
        if self.assessment_error:
            d["assessment_error"] = self.assessment_error
        return {**d, "axes": self.labels, **self.extra}

    @classmethod
    def from_dict(cls, d: dict) -> "CaseRecord":
        known = {"id", "status", "error", "traceback", "metrics", "summary", "host", "pid", "started_at", "wall_time_s",
                 "cpu_time_s", "simulate_s", "finished_at", "ppgeneric_version", "axes", "assessment_error", *ASSESSMENT_FIELDS}
        return cls(
            id=d["id"], status=d.get("status", "failed"), labels=d.get("axes") or {}, error=d.get("error"), traceback=d.get("traceback"),
            metrics=Metrics.from_dict(d["metrics"]) if d.get("metrics") else None, summary=d.get("summary") or {},
            host=d.get("host"), pid=d.get("pid"), started_at=d.get("started_at"), finished_at=d.get("finished_at"),
            wall_time_s=d.get("wall_time_s"), cpu_time_s=d.get("cpu_time_s"), simulate_s=d.get("simulate_s"), ppgeneric_version=d.get("ppgeneric_version", ""),
            assessment_error=d.get("assessment_error"), extra={k: v for k, v in d.items() if k not in known},
            **{k: d.get(k) for k in ASSESSMENT_FIELDS},
        )

    @classmethod
    def lost(cls, case: Case, exc: BaseException, attempts: int = 1) -> "CaseRecord":
        """The record of a case whose worker died ``attempts`` times or whose task was lost (retried on resume)."""
        times = f" ({attempts} attempts)" if attempts > 1 else ""
        return cls(id=case.id, status="lost", labels=case.labels, error=f"worker lost{times}: {type(exc).__name__}: {exc}",
                   traceback="".join(traceback.format_exception(exc)), extra={"reruns": attempts - 1} if attempts > 1 else {})

    @property
    def reruns(self) -> int:
        """How many times the case was started again because its worker died (0: it ran once)."""
        return int(self.extra.get("reruns", 0) or 0)


class RecordStore:
    """One JSON record per case in a folder (``<id>.json``, written atomically): what a resume skips."""

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)

    def path(self, cid: str) -> Path:
        if not is_case_id(cid):
            raise ScenarioError(f"{cid!r} is not a case id (16 hex digits): refusing it as a file name in {self.folder}")
        return self.folder / f"{cid}.json"

    def read_dict(self, cid: str) -> dict | None:
        path = self.path(cid)  # raises for an id that is not a case id
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            return None

    def read(self, cid: str) -> CaseRecord | None:
        d = self.read_dict(cid)
        try:
            return CaseRecord.from_dict(d) if d else None
        except (KeyError, TypeError, ValueError):
            return None

    def write(self, record: CaseRecord) -> None:
        atomic_write_json(self.path(record.id), record.to_dict())

    def finished(self, retry_failed: bool = False) -> dict[str, str]:
        """``{id: status}`` of the cases already finished (``failed`` ones left out with ``retry_failed``)."""
        keep = ("ok", "diverged") if retry_failed else FINISHED
        done = {}
        for p in self.folder.glob("*.json"):
            if not is_case_id(p.stem):
                continue
            d = self.read_dict(p.stem)
            if d and d.get("status") in keep and d.get("id") == p.stem:
                done[p.stem] = d["status"]
        return done


# --------------------------------------------------------------------------- one case (in a worker)


@dataclass(frozen=True)
class Job:
    """What every case of a campaign gets besides its scenario (picklable: it travels to the workers).

    ``analyse``: a module-level function ``f(case, setup, result, metrics)``
    whose return value becomes the record's ``analysis``; ``summarize``:
    ``f(case, record, result) -> dict`` for the record's ``summary``;
    ``assessors``: see :data:`DEFAULT_ASSESSORS`.
    """

    analyse: Callable | None = None
    summarize: Callable | None = None
    assessors: tuple[str, ...] = DEFAULT_ASSESSORS


_ROBOT_CACHE: dict[tuple, Any] = {}


def _cached_robot(sc) -> Any:
    """Return the nominal robot of a scenario, loaded once per worker process (a copy per case)."""
    from ..scenario.assembly import build_robot, resolve_robot_source

    key = (resolve_robot_source(sc), str(sc.robot.locked_joints), tuple(sorted(sc.robot.locked_positions.items())), sc.robot.gravity)
    if key not in _ROBOT_CACHE:
        _ROBOT_CACHE[key] = build_robot(sc)
    return _ROBOT_CACHE[key].copy()


def _resolve(name: str) -> Callable:
    mod, _, fn = name.partition(":")
    try:
        return getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError) as e:
        raise ScenarioError(f"assessor {name!r} not found ({e}); assessors are 'module:function' names") from None


def run_assessors(names: Iterable[str], setup, result, metrics: Metrics) -> tuple[dict, str | None]:
    """Run the assessors; returns the values of :data:`ASSESSMENT_FIELDS` they gave and any error (never raises)."""
    values: dict[str, Any] = {}
    errors = []
    for name in names:
        try:
            got = _resolve(name)(setup, result, metrics) or {}
            bad = sorted(set(got) - set(ASSESSMENT_FIELDS))
            if bad:
                raise ValueError(f"returned unknown field(s) {bad}; valid: {', '.join(ASSESSMENT_FIELDS)}")
            values.update(got)
        except Exception as e:  # noqa: BLE001 - an assessor's failure is recorded, the case keeps its metrics
            errors.append(f"{name}: {type(e).__name__}: {e}")
    return values, "; ".join(errors) or None


def execute_case(case: Case, job: Job = Job(), shared: dict | None = None) -> CaseRecord:
    """Run one case and return its record; never raises (a failure is a record with the error).

    ``shared``: ``{sha256: URDF bytes}`` for workers where the case's URDF path does not exist.
    """
    from ..scenario.assembly import build, run_setup
    from ..scenario.schema import scenario_from_dict

    t0, c0 = time.perf_counter(), time.process_time()
    rec = CaseRecord(id=case.id, labels=case.labels, host=socket.gethostname(), pid=os.getpid(),
                     started_at=datetime.now(timezone.utc).isoformat())
    result = None
    try:
        if case.invalid:
            raise ScenarioError(case.invalid)
        scenario, base_dir = local_urdf(case.scenario, case.base_dir, case.urdf_sha256, shared)
        sc = scenario_from_dict(scenario, base_dir, f"case {case.id}")
        setup = build(sc, robot=_cached_robot(sc))
        t_sim = time.perf_counter()
        result = run_setup(setup)
        rec.simulate_s = time.perf_counter() - t_sim
        rec.metrics = Metrics.of(result, setup.steady_from)
        if result.completed:
            rec.status = "ok"
        else:
            rec.status, rec.error = "diverged", str(result.divergence)
        values, rec.assessment_error = run_assessors(job.assessors, setup, result, rec.metrics)
        for k, v in values.items():
            setattr(rec, k, v)
        if job.analyse is not None:
            rec.analysis = job.analyse(case, setup, result, rec.metrics)
        if job.summarize is not None:
            from .task_columns import task_columns

            rec.summary = {**job.summarize(case, rec, result), **task_columns(setup, result)}  # task-space references only
    except Exception as e:  # noqa: BLE001 - every failure becomes the case's record
        rec.status, rec.metrics, rec.analysis, rec.summary = "failed", None, None, {}
        rec.error = f"{type(e).__name__}: {e}"
        rec.traceback = traceback.format_exc()
    rec.wall_time_s = time.perf_counter() - t0
    rec.cpu_time_s = time.process_time() - c0
    rec.finished_at = datetime.now(timezone.utc).isoformat()
    return rec


# --------------------------------------------------------------------------- URDF files on workers


def file_source(scenario: dict, base_dir: str) -> Path | None:
    """Return the URDF file of a scenario dict (as :func:`~ppgeneric.scenario.resolve_robot_source`), or ``None``."""
    src = str(scenario["robot"]["source"])
    if src.lower().endswith(".urdf") or "/" in src:
        p = Path(src)
        return p if p.is_absolute() else Path(base_dir) / p
    return None  # an example-robot-data name


def sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def urdf_of(scenario: dict, base_dir: str) -> tuple[Path | None, str | None]:
    """Return the URDF file of a scenario dict and the SHA-256 of its bytes (``None`` if unreadable or not a file)."""
    p = file_source(scenario, base_dir)
    if p is None or not p.is_file():
        return p, None
    return p, sha256_file(p)


_PRIVATE: dict[str, Path] = {}


def private_dir() -> Path:
    """This user's worker folder, ``<tmp>/ppgeneric-<user id>`` with mode 0700.

    If that path exists but is not a folder owned by this user with no access for others
    (e.g. another user created it first), a fresh private folder is used instead.
    """
    if "dir" in _PRIVATE:
        return _PRIVATE["dir"]
    uid = os.getuid() if hasattr(os, "getuid") else None
    folder = Path(tempfile.gettempdir()) / f"ppgeneric-{uid if uid is not None else os.getlogin()}"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        st = os.lstat(folder)
        private = stat.S_ISDIR(st.st_mode) and (uid is None or st.st_uid == uid) and not (st.st_mode & 0o077)
    except OSError:
        private = False
    if not private:
        folder = Path(tempfile.mkdtemp(prefix="ppgeneric-"))  # 0700, unpredictable
    _PRIVATE["dir"] = folder
    return folder


def local_urdf(scenario: dict, base_dir: str, urdf_sha: str | None, texts: dict[str, bytes | str] | None) -> tuple[dict, str]:
    """Point the scenario at a readable copy of its URDF whose SHA-256 is ``urdf_sha``.

    The case's own path is used if its bytes match; else the carried text is
    written to this user's private folder (:func:`private_dir`) and that file is
    used only once its SHA-256 matches (a file already there with other bytes is replaced).
    """
    if not urdf_sha:
        return scenario, base_dir
    path, sha = urdf_of(scenario, base_dir)
    if sha == urdf_sha:
        return scenario, base_dir
    if not texts or urdf_sha not in texts:
        raise ScenarioError(f"robot.source: {path} is not readable here and the case carries no URDF text")
    data = texts[urdf_sha]
    data = data.encode() if isinstance(data, str) else data
    if hashlib.sha256(data).hexdigest() != urdf_sha:
        raise ScenarioError(f"robot.source: the URDF text carried for {path} does not have the SHA-256 {urdf_sha} of the case")
    folder = private_dir() / "urdf" / urdf_sha
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    target = folder / (path.name if path else "robot.urdf")
    if not (target.is_file() and sha256_file(target) == urdf_sha):
        with atomic_path(target) as tmp:
            tmp.write_bytes(data)
        if sha256_file(target) != urdf_sha:
            raise ScenarioError(f"robot.source: {target} changed while it was written (SHA-256 mismatch); not used")
    s = copy.deepcopy(scenario)
    s["robot"]["source"] = str(target)
    return s, str(folder)


# --------------------------------------------------------------------------- executors


@dataclass
class Pool:
    """Where cases run: an executor (``None``: in this process), its size, and how to share data with it."""

    executor: Executor | None
    workers: int
    where: str
    share: Callable[[Any], Any] = field(default=lambda x: x)  # what the executor's tasks get for ``shared`` (Dask: a scattered copy)
    startup_s: float = 0.0
    #: a fresh executor in place of one that broke (a local process pool whose worker died), or ``None``
    renew: Callable[[], Executor] | None = None
    #: how many times the executor itself restarted the finished task of this key after its worker died (Dask), or ``None``;
    #: the pool then names its tasks: ``submit(..., key=...)``
    restarts: Callable[[str], int] | None = None

    def replace_broken(self) -> bool:
        """Replace a broken executor by a fresh one (``True``), if this pool knows how."""
        if self.renew is None:
            return False
        if self.executor is not None:
            self.executor.shutdown(wait=False, cancel_futures=True)
        self.executor = self.renew()
        return True


#: how many times one case is run again in a campaign after its worker died, before it is recorded as ``lost``
RERUNS = 2


def machine_workers() -> int:
    """CPUs this process may use: the default local pool size."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def tls_security(scheduler: str | None, ca_file: str | None = None, cert: str | None = None, key: str | None = None):
    """A :class:`distributed.Security` for ``tls://`` schedulers, or ``None``; bad combinations raise :class:`ScenarioError`."""
    given = {"--tls-ca-file": ca_file, "--tls-cert": cert, "--tls-key": key}
    tls = bool(scheduler) and str(scheduler).startswith("tls://")
    if any(given.values()) and not tls:
        raise ScenarioError("--tls-ca-file, --tls-cert and --tls-key go with --scheduler tls://HOST:PORT"
                            + (f" (got --scheduler {scheduler})" if scheduler else " (no --scheduler given)"))
    if not tls:
        return None
    missing = [k for k, v in given.items() if not v]
    if missing:
        raise ScenarioError(f"--scheduler {scheduler} needs {', '.join(missing)} (the cluster's CA and this client's certificate and key)")
    for k, v in given.items():
        if not Path(v).is_file():
            raise ScenarioError(f"{k}: file not found: {v}")
    from distributed import Security

    return Security(tls_ca_file=ca_file, tls_client_cert=cert, tls_client_key=key, require_encryption=True)


@contextmanager
def open_pool(kind: str = "process", workers: int | None = None, scheduler: str | None = None, security=None) -> Iterator[Pool]:
    """An executor for :func:`run_cases`.

    ``kind = "process"``: a local :class:`ProcessPoolExecutor` of ``workers``
    processes (1: in this process). ``kind = "dask"``: Dask's
    ``Client.get_executor()`` on the scheduler at ``scheduler`` (with
    ``security`` for ``tls://``), or on a ``LocalCluster`` of ``workers``
    one-thread processes (default one per CPU).
    """
    t0 = time.perf_counter()
    if kind == "process":
        from concurrent.futures import ProcessPoolExecutor

        n = max(1, int(workers or 1))
        if n == 1:
            yield Pool(None, 1, "this process")
            return
        pool = Pool(ProcessPoolExecutor(max_workers=n), n, f"{n} local processes", startup_s=time.perf_counter() - t0,
                    renew=lambda: ProcessPoolExecutor(max_workers=n))
        try:
            yield pool
        finally:
            pool.executor.shutdown(wait=True, cancel_futures=True)
        return
    if kind != "dask":
        raise ValueError(f"unknown pool kind {kind!r}; valid: process, dask")
    import logging

    from distributed import Client, LocalCluster

    cluster = None
    if scheduler:
        client = Client(scheduler, security=security) if security is not None else Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers or machine_workers(), threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
        client = Client(cluster)
    try:
        info = client.scheduler_info()
        n = len(info.get("workers", {}))
        where = f"scheduler {scheduler} ({n} worker(s) now)" if scheduler else f"local cluster, {n} worker(s)"
        if "dashboard" in info.get("services", {}):
            where += f"; dashboard {client.dashboard_link}"
        executor = client.get_executor(pure=False)
        pool = Pool(executor, n, where, share=lambda x: client.scatter([x], broadcast=True)[0], startup_s=time.perf_counter() - t0,
                    restarts=lambda key: _dask_restarts(client, key))
        try:
            yield pool
        finally:
            executor.shutdown(wait=False)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _suspicious(dask_scheduler=None, key=None) -> int:
    """On the scheduler: how many workers died while running task ``key`` (Dask's ``suspicious`` count)."""
    ts = dask_scheduler.tasks.get(key)
    return int(getattr(ts, "suspicious", 0) or 0) if ts is not None else 0


def _dask_restarts(client, key: str) -> int:
    """How many times Dask restarted the task ``key`` because its worker died (0 if the scheduler cannot say)."""
    try:
        return int(client.run_on_scheduler(_suspicious, key=key))
    except Exception:  # noqa: BLE001 - a count for the record, not worth failing a case over
        return 0


def _execute_watched(case: Case, job: Job, shared: dict | None, watch: str) -> CaseRecord:
    """:func:`execute_case` in a local worker, with a marker file ``watch/<id>`` while it runs (says which case a dead worker held)."""
    marker = Path(watch) / case.id
    marker.touch()
    try:
        return execute_case(case, job, shared)
    finally:
        marker.unlink(missing_ok=True)


def _run_on_executor(cases: list[Case], job: Job, pool: Pool, data: Any, done: Callable[[Case, CaseRecord], None]) -> None:
    """:func:`run_cases` on an executor: every case to ``done`` exactly once, cases whose worker died run again.

    A local process pool breaks as a whole when one worker dies (the others are
    stopped with it): the cases that were running then (marker files in a private
    folder, :func:`_execute_watched`) are the suspects. A sole suspect's death
    counts against it; several suspects are run again one at a time, where a
    death is unambiguous. Cases merely queued on the broken pool are submitted
    again without counting. A case whose worker died more than :data:`RERUNS`
    times is recorded as ``lost``.
    """
    from concurrent.futures.process import BrokenProcessPool

    deaths: dict[str, int] = {}  # worker deaths that were certainly this case's
    killed: dict[str, int] = {}  # attempts of this case that a worker death ended
    queue, isolated = list(cases), []  # run in parallel / suspects, run one at a time
    watch = tempfile.mkdtemp(prefix="running-", dir=private_dir()) if pool.renew is not None else None
    futures: dict = {}
    blind = 0  # broken pools in a row with no case running (a worker that dies before any case starts)
    try:
        while queue or isolated:
            batch = [isolated.pop(0)] if isolated else queue
            if batch is queue:
                queue = []
            keys = {}
            futures = {}
            for c in batch:
                if watch is not None:
                    fut = pool.executor.submit(_execute_watched, c, job, data, watch)
                elif pool.restarts is not None:  # a named task, whose restarts the scheduler counts
                    keys[c.id] = f"ppgeneric-case-{c.id}-{uuid.uuid4().hex[:8]}"
                    fut = pool.executor.submit(execute_case, c, job, data, key=keys[c.id])
                else:
                    fut = pool.executor.submit(execute_case, c, job, data)
                futures[fut] = c
            suspects: set[str] | None = None  # the cases that were running when the pool broke
            for fut in as_completed(list(futures)):
                case = futures.pop(fut)
                try:
                    rec = fut.result()
                except Exception as e:  # noqa: BLE001 - the worker died or the task was lost
                    died = isinstance(e, BrokenProcessPool)
                    if died and watch is not None:
                        if suspects is None:
                            suspects = {p.name for p in Path(watch).iterdir()}
                        if case.id not in suspects and blind <= RERUNS:
                            queue.append(case)  # only queued on the broken pool: submitted again, not a rerun
                            continue
                    killed[case.id] = killed.get(case.id, 0) + 1
                    if not died or suspects is None or len(suspects) <= 1:
                        deaths[case.id] = deaths.get(case.id, 0) + 1
                    if deaths.get(case.id, 0) <= RERUNS and (not died or pool.renew is not None):
                        (isolated if died and len(suspects or ()) > 1 else queue).append(case)
                        continue
                    rec = CaseRecord.lost(case, e, attempts=killed[case.id])
                else:
                    n = killed.get(case.id, 0) + (pool.restarts(keys[case.id]) if case.id in keys else 0)
                    if n:
                        rec.extra = {**rec.extra, "reruns": n}
                done(case, rec)
            if suspects is not None:
                blind = 0 if suspects else blind + 1
                for p in Path(watch).iterdir():
                    p.unlink(missing_ok=True)  # a dead worker's marker stays behind
                pool.replace_broken()
    except BaseException:
        for f in futures:
            f.cancel()
        raise
    finally:
        if watch is not None:
            shutil.rmtree(watch, ignore_errors=True)


def run_cases(
    cases: list[Case],
    job: Job,
    pool: Pool,
    on_record: Callable[[Case, CaseRecord], None],
    shared: Any = None,
    progress: str | None = None,
    unit: str = "case",
) -> None:
    """Run ``cases`` on ``pool`` and hand each record to ``on_record`` as it arrives.

    A case whose worker died is run again (at most :data:`RERUNS` times; a
    broken local process pool is replaced by a fresh one, and the cases that
    were queued on it are submitted again, not counted as reruns of theirs
    unless they were running); after that it gives a ``lost`` record. Every
    case reaches ``on_record`` exactly once; a rerun's record has ``reruns``.
    ``KeyboardInterrupt`` cancels what has not run and propagates.
    ``progress``: the label of a progress bar (``None``: no bar).
    """
    bar = None
    if progress is not None:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(cases), unit=unit, desc=progress, mininterval=0.5)
    not_ok = 0

    def done(case: Case, rec: CaseRecord) -> None:
        nonlocal not_ok
        on_record(case, rec)
        not_ok += rec.status != "ok"
        if bar is not None:
            bar.update(1)
            if not_ok:
                bar.set_postfix(not_ok=not_ok, refresh=False)

    try:
        if pool.executor is None:
            for c in cases:
                done(c, execute_case(c, job, shared))
            return
        data = pool.share(shared) if shared else None
        _run_on_executor(cases, job, pool, data, done)
    finally:
        if bar is not None:
            bar.close()


__all__ = [
    "ASSESSMENT_FIELDS", "Case", "at_least", "nonempty", "positive", "CaseRecord", "DEFAULT_ASSESSORS", "FINISHED", "Job", "NAME_PATTERN", "Pool", "RecordStore",
    "StrictModel", "canonical_json", "case_id", "check_name", "execute_case", "format_validation", "local_urdf", "machine_workers",
    "open_pool", "private_dir", "run_assessors", "run_cases", "tls_security", "urdf_of",
]
