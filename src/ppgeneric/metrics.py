"""Tracking metrics of the paper's Table V: RMSE, ME, SD, MAE of ``TE = ||q - q_d||``.

Over the whole run and over the steady window ``t >= T_d``, in total and per
joint, optionally over a subset of joints (e.g. those that keep actuation).
Units are those of the joints: rad for revolute joints; a report that mixes
revolute and prismatic joints says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

if TYPE_CHECKING:
    from .sim.loop import SimulationResult


def error_stats(te: np.ndarray) -> dict[str, float]:
    """RMSE, ME, SD, MAE of a sample of non-negative tracking errors."""
    te = np.asarray(te, dtype=float)
    if te.size == 0:
        nan = float("nan")
        return {"RMSE": nan, "ME": nan, "SD": nan, "MAE": nan, "samples": 0}
    return {
        "RMSE": float(np.sqrt(np.mean(te**2))),
        "ME": float(np.mean(te)),
        "SD": float(np.std(te)),
        "MAE": float(np.max(te)),
        "samples": int(te.size),
    }


def tracking_metrics(
    t: np.ndarray,
    error: np.ndarray,
    t_steady: float,
    joint_names: Sequence[str],
    joints: Sequence[int] | None = None,
) -> dict:
    """Table V metrics over ``joints`` (default all).

    Returns ``{"whole": {...}, "steady": {...}, "per_joint": {name: {"whole", "steady"}}}``
    where the total rows use ``TE = ||e||`` over the selected joints and the
    per-joint rows ``|e_i|``.
    """
    idx = list(range(error.shape[1])) if joints is None else list(joints)
    e = np.asarray(error)[:, idx]
    steady = np.asarray(t) >= t_steady - 1e-12
    te = np.linalg.norm(e, axis=1) if idx else np.zeros(len(t))
    out = {
        "joints": [joint_names[i] for i in idx],
        "window_steady": f"t >= {t_steady:g} s",
        "whole": error_stats(te),
        "steady": error_stats(te[steady]),
        "per_joint": {},
    }
    for col, i in enumerate(idx):
        a = np.abs(e[:, col])
        out["per_joint"][joint_names[i]] = {"whole": error_stats(a), "steady": error_stats(a[steady])}
    return out


def envelope_report(t: np.ndarray, error: np.ndarray, bound: np.ndarray, joint_names: Sequence[str], t_from: float = 0.0) -> dict:
    """Where ``|e| >= bound`` (the prescribed envelope), per joint, from ``t_from`` on."""
    mask = (np.asarray(t) >= t_from)[:, None] & (np.abs(error) >= bound)
    per = {}
    for i, name in enumerate(joint_names):
        idx = np.flatnonzero(mask[:, i])
        per[name] = {
            "samples_outside": int(idx.size),
            "first_time": float(t[idx[0]]) if idx.size else None,
            "max_ratio": float(np.max(np.abs(error[idx, i]) / bound[idx, i])) if idx.size else 0.0,
        }
    return {"from": t_from, "samples_outside": int(mask.sum()), "per_joint": per}


# --------------------------------------------------------------------------- typed results


def _num(x: Any) -> Any:
    """A number read back from JSON: the strings "NaN", "Infinity", "-Infinity" become floats."""
    if isinstance(x, str) and x in ("NaN", "Infinity", "-Infinity"):
        return float(x.replace("Infinity", "inf"))
    return x


@dataclass(frozen=True)
class ErrorStats:
    """RMSE, ME, SD, MAE [joint units] of ``TE`` over one window, and how many samples it had."""

    RMSE: float
    ME: float
    SD: float
    MAE: float
    samples: int

    def to_dict(self) -> dict:
        return {"RMSE": self.RMSE, "ME": self.ME, "SD": self.SD, "MAE": self.MAE, "samples": self.samples}

    @classmethod
    def from_dict(cls, d: dict) -> "ErrorStats":
        return cls(*(float(_num(d[k])) for k in ("RMSE", "ME", "SD", "MAE")), int(d["samples"]))


@dataclass(frozen=True)
class Windows:
    """The same statistic over the whole run and over the steady window ``t >= T_d``."""

    whole: ErrorStats
    steady: ErrorStats

    def to_dict(self) -> dict:
        return {"whole": self.whole.to_dict(), "steady": self.steady.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> "Windows":
        return cls(ErrorStats.from_dict(d["whole"]), ErrorStats.from_dict(d["steady"]))

    def window(self, name: str) -> ErrorStats:
        """``"whole"`` or ``"steady"``."""
        if name not in ("whole", "steady"):
            raise KeyError(f"unknown window {name!r}; valid: whole, steady")
        return getattr(self, name)


@dataclass(frozen=True)
class JointSetMetrics:
    """Table V over a set of joints: totals (``TE = ||e||`` over the set) and per joint (``|e_i|``)."""

    joints: tuple[str, ...]
    window_steady: str
    whole: ErrorStats
    steady: ErrorStats
    per_joint: dict[str, Windows]

    def to_dict(self) -> dict:
        return {"joints": list(self.joints), "window_steady": self.window_steady, "whole": self.whole.to_dict(),
                "steady": self.steady.to_dict(), "per_joint": {k: v.to_dict() for k, v in self.per_joint.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> "JointSetMetrics":
        return cls(tuple(d["joints"]), d["window_steady"], ErrorStats.from_dict(d["whole"]), ErrorStats.from_dict(d["steady"]),
                   {k: Windows.from_dict(v) for k, v in d["per_joint"].items()})

    def window(self, name: str) -> ErrorStats:
        return Windows(self.whole, self.steady).window(name)

    def steady_max_error(self) -> float:
        """Largest ``|e_i|`` [rad] over the set on the steady window (NaN when the set or the window is empty)."""
        vals = [w.steady.MAE for w in self.per_joint.values() if w.steady.samples]
        return float(max(vals)) if vals else float("nan")


@dataclass(frozen=True)
class EnvelopeJoint:
    samples_outside: int
    first_time: float | None
    max_ratio: float


@dataclass(frozen=True)
class EnvelopeWindow:
    """Samples with ``|e| >= envelope`` from ``t_from`` [s] on, in total and per joint."""

    t_from: float
    samples_outside: int
    per_joint: dict[str, EnvelopeJoint]

    def to_dict(self) -> dict:
        return {"from": self.t_from, "samples_outside": self.samples_outside,
                "per_joint": {k: {"samples_outside": v.samples_outside, "first_time": v.first_time, "max_ratio": v.max_ratio}
                              for k, v in self.per_joint.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> "EnvelopeWindow":
        return cls(float(_num(d["from"])), int(d["samples_outside"]),
                   {k: EnvelopeJoint(int(v["samples_outside"]), None if v["first_time"] is None else float(_num(v["first_time"])),
                                     float(_num(v["max_ratio"]))) for k, v in d["per_joint"].items()})


@dataclass(frozen=True)
class Envelope:
    """The controller's own prescribed envelope: violations over the whole run and the steady window."""

    whole: EnvelopeWindow
    steady: EnvelopeWindow

    def to_dict(self) -> dict:
        return {"whole": self.whole.to_dict(), "steady": self.steady.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> "Envelope":
        return cls(EnvelopeWindow.from_dict(d["whole"]), EnvelopeWindow.from_dict(d["steady"]))


@dataclass(frozen=True)
class Divergence:
    """Where a run stopped early: time [s], joint, reason and cause (``controller`` or ``non-finite``)."""

    t: float
    joint: Any
    reason: str
    cause: str | None = None

    def to_dict(self) -> dict:
        return {"t": self.t, "joint": self.joint, "reason": self.reason, "cause": self.cause}


@dataclass(frozen=True)
class LossOfActuation:
    """A joint whose actuator was stuck, out or jammed, from ``t_from`` to ``until`` [s] (``None``: to the end)."""

    joint: str
    modes: tuple[str, ...]
    t_from: float
    until: float | None

    def to_dict(self) -> dict:
        return {"joint": self.joint, "modes": list(self.modes), "from": self.t_from, "until": self.until}

    @classmethod
    def from_dict(cls, d: dict) -> "LossOfActuation":
        return cls(d["joint"], tuple(d["modes"]), float(_num(d["from"])), None if d["until"] is None else float(_num(d["until"])))


@dataclass(frozen=True)
class Metrics:
    """Everything ``metrics.json`` holds, typed; :meth:`to_dict` gives that file's structure exactly.

    ``all_joints`` / ``actuated_joints``: Table V over every joint and over the
    joints that kept actuation; ``envelope``: the controller's own envelope
    (controllers that have one); ``torque_differs_from_command_s``: seconds the
    applied torque differed from the command, per joint [s]; ``diagnosis``:
    the fault diagnoser's scores (runs that have one).
    """

    ppgeneric_version: str
    controller: str
    completed: bool
    divergence: Divergence | None
    simulated_time: float
    units: str
    all_joints: JointSetMetrics
    actuated_joints: JointSetMetrics
    loss_of_actuation: tuple[LossOfActuation, ...]
    controller_report: dict
    envelope: Envelope | None = None
    torque_differs_from_command_s: dict[str, float] = field(default_factory=dict)
    diagnosis: dict | None = None

    def joint_set(self, which: str) -> JointSetMetrics:
        """``"all"`` or ``"actuated"``."""
        if which not in ("all", "actuated"):
            raise KeyError(f"unknown joint set {which!r}; valid: all, actuated")
        return self.all_joints if which == "all" else self.actuated_joints

    @property
    def lost_joints(self) -> list[str]:
        return [d.joint for d in self.loss_of_actuation]

    def to_dict(self) -> dict:
        m: dict[str, Any] = {
            "ppgeneric_version": self.ppgeneric_version,
            "controller": self.controller,
            "completed": self.completed,
            "divergence": None if self.divergence is None else self.divergence.to_dict(),
            "simulated_time": self.simulated_time,
            "units": self.units,
            "all_joints": self.all_joints.to_dict(),
            "actuated_joints": self.actuated_joints.to_dict(),
            "loss_of_actuation": [d.to_dict() for d in self.loss_of_actuation],
            "controller_report": self.controller_report,
        }
        if self.envelope is not None:
            m["envelope"] = self.envelope.to_dict()
        m["torque_differs_from_command_s"] = dict(self.torque_differs_from_command_s)
        if self.diagnosis is not None:
            m["diagnosis"] = self.diagnosis
        return m

    @classmethod
    def from_dict(cls, d: dict) -> "Metrics":
        div = d.get("divergence")
        return cls(
            ppgeneric_version=d.get("ppgeneric_version", ""),
            controller=d.get("controller", ""),
            completed=bool(d["completed"]),
            divergence=None if div is None else Divergence(float(_num(div["t"])), div["joint"], div["reason"], div.get("cause")),
            simulated_time=float(_num(d["simulated_time"])),
            units=d.get("units", ""),
            all_joints=JointSetMetrics.from_dict(d["all_joints"]),
            actuated_joints=JointSetMetrics.from_dict(d["actuated_joints"]),
            loss_of_actuation=tuple(LossOfActuation.from_dict(x) for x in d.get("loss_of_actuation", [])),
            controller_report=d.get("controller_report") or {},
            envelope=Envelope.from_dict(d["envelope"]) if d.get("envelope") else None,
            torque_differs_from_command_s={k: float(_num(v)) for k, v in (d.get("torque_differs_from_command_s") or {}).items()},
            diagnosis=d.get("diagnosis"),
        )

    @classmethod
    def of(cls, result: "SimulationResult", steady_from: float, faults=None) -> "Metrics":
        """The metrics of a result; ``faults`` (the plant's schedule) scores a fault diagnoser's estimates."""
        from . import __version__
        from .fdi_evaluation import diagnosis_metrics, has_diagnosis

        lost = loss_of_actuation(result)
        lost_names = {d.joint for d in lost}
        actuated = [i for i, n in enumerate(result.joint_names) if n not in lost_names]
        names = result.joint_names
        envelope = None
        if "envelope" in result.signals:
            env = result.signals["envelope"]
            envelope = Envelope(EnvelopeWindow.from_dict(envelope_report(result.t, result.error, env, names)),
                                EnvelopeWindow.from_dict(envelope_report(result.t, result.error, env, names, steady_from)))
        sat_cmd = np.abs(result.commanded_torque - result.applied_torque) > 1e-9
        dv = result.divergence
        return cls(
            ppgeneric_version=__version__,
            controller=result.controller_name,
            completed=result.completed,
            divergence=None if dv is None else Divergence(dv.t, dv.joint, dv.reason, getattr(dv, "cause", None)),
            simulated_time=float(result.t[-1] + result.dt) if len(result.t) else 0.0,
            units="rad (revolute joints), m (prismatic joints); TE = ||q - q_d|| over the joints listed",
            all_joints=JointSetMetrics.from_dict(tracking_metrics(result.t, result.error, steady_from, names)),
            actuated_joints=JointSetMetrics.from_dict(tracking_metrics(result.t, result.error, steady_from, names, actuated)),
            loss_of_actuation=tuple(lost),
            controller_report=result.controller_report,
            envelope=envelope,
            torque_differs_from_command_s=dict(zip(names, (sat_cmd.sum(axis=0) * result.dt).tolist())),
            diagnosis=diagnosis_metrics(result, faults) if faults is not None and has_diagnosis(result) else None,
        )


def loss_of_actuation(result: "SimulationResult") -> list[LossOfActuation]:
    """Joints whose actuator was stuck, out or jammed, from when to when (from the recorded fault modes)."""
    from .sim.faults import MODES, TOTAL_LOSS

    out = []
    fm = result.fault_mode
    total = np.isin(fm, [MODES.index(m) for m in TOTAL_LOSS])
    for i, name in enumerate(result.joint_names):
        idx = np.flatnonzero(total[:, i])
        if idx.size:
            modes = tuple(sorted({MODES[c] for c in fm[idx, i]}))
            end = None if total[-1, i] else float(result.t[idx[-1]] + result.dt)
            out.append(LossOfActuation(name, modes, float(result.t[idx[0]]), end))
    return out


def compute_metrics(result: "SimulationResult", steady_from: float, faults=None) -> dict:
    """Everything ``metrics.json`` holds, from a result (:meth:`Metrics.of` as the file's dict).

    ``faults``: the plant's :class:`~ppgeneric.sim.faults.FaultSchedule`; with it, a
    run that recorded a fault diagnoser gets its estimates scored against the
    truth (``diagnosis``).
    """
    return Metrics.of(result, steady_from, faults).to_dict()


def joint_positions(result: "SimulationResult", model=None) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions and reference as angles [rad] (tangent coordinates about neutral, unwrapped)."""
    if result.q.shape[1] == result.n or model is None:
        return result.q[:, : result.n], result.q_ref[:, : result.n]
    import pinocchio as pin

    neutral = pin.neutral(model)
    q_ref_t = np.unwrap(np.array([pin.difference(model, neutral, q) for q in result.q_ref]), axis=0)
    return q_ref_t + result.error, q_ref_t

