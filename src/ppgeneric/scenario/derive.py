"""A full scenario for an arm nobody wrote one for, derived from the model alone.

``ppgeneric run --robot ARM`` (a URDF path or an example-robot-data name)
builds its scenario here, following ``shared/spec/any_arm_defaults.md``. Each
rule is a small function with its own test (``tests/test_defaults.py``):

1. tangent coordinates everywhere: home, reference and initial error are
   tangent offsets about Pinocchio's neutral configuration, errors are
   ``pin.difference`` (the rest of ppgeneric already works this way);
2. :func:`bounded_joints` -- a joint is bounded only if ``lower < upper``,
   both finite and the range under 2 pi; :func:`mid_range_home` -- home is
   mid-range for bounded joints and 0 for the rest (not Pinocchio's neutral);
3. :func:`nudge_home` -- each joint nudged by ``±min(0.3, 0.1 range)``, the
   best-conditioned sign pattern kept (Jacobian of the tip, or ``M``);
4. :func:`gravity_ratio` / :func:`holdable_home` -- gravity at home against
   the effort limits; where it exceeds half a joint's effort, a home within
   the reference margins that the actuators can hold is searched for;
5. :func:`reference_amplitudes` -- per joint ``min(0.3, 0.2 range,
   0.5 v_max / omega)``; a small initial error; initial velocity the reference's;
6. :func:`replace_missing_efforts` -- effort limits of 0 or inf replaced by
   ``2 max|tau_ref| + M_ii a_margin`` from the inverse dynamics along the reference;
7. :func:`joints_to_lock` -- gripper, finger, hand and head joints locked by
   name unless that locks most of the robot; also joints that move no
   inertia at all (their ``M_ii`` is 0, so no controller can use them);
8. gains: RL-PPFTC and computed torque multiply by ``M0``, so their default
   gains carry over from arm to arm; PD+G scales by the inertia diagonal itself;
   each controller's table is its registration's ``--robot`` defaults
   (``ControllerSpec.defaults_for``: PD+G, CTC and CTC + diagnosis at
   ``omega = 2 pi f_c / 200``, issue 17);
9. everything assumed is collected in :attr:`DerivedScenario.assumptions`,
   printed by :meth:`DerivedScenario.summary` and saved as ``assumptions.json``.
10. drives (:mod:`ppgeneric.drives`): armature, damping and Coulomb friction per joint from the
   SRDF, the URDF, the cited data of the shipped arms, else the effort rule, in the nominal model
   and (perturbed like the masses) in the plant; ``drives="bare"`` for none (recorded in the assumptions too).

Units: [rad] or [m] (prismatic), [rad/s], [N m] or [N], [s].
"""

from __future__ import annotations

import copy
import itertools
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pinocchio as pin

from ..drives import with_drives
from ..errors import PPGenericError
from ..model import GRIPPER_WORDS, Robot, load_example_robot, load_urdf, lock_joints
from .schema import Scenario, scenario_from_dict

#: Largest default reference amplitude [rad] (rule 5).
MAX_AMPLITUDE = 0.3
#: Largest home nudge [rad] (rule 3).
MAX_NUDGE = 0.3
#: Gravity at home may use at most this fraction of a joint's effort limit (rule 4).
GRAVITY_FRACTION = 0.5
#: Angular frequencies of the default sinusoids [rad/s]: joint i gets OMEGAS[i % len].
OMEGAS = (0.6, 0.75, 0.9, 1.05, 0.7, 0.85, 1.0, 0.65)
#: Default initial error size [rad] (rule 5: a few hundredths of a radian).
INITIAL_ERROR = 0.03
#: Joints whose mass-matrix diagonal is below this move no inertia [kg m^2].
NO_INERTIA = 1e-10
#: Acceleration margin of a replaced effort limit [rad/s^2] (rule 6).
EFFORT_ACCEL_MARGIN = 20.0
#: Centre-of-mass uncertainty a replaced effort limit can hold against gravity [m] (rule 6).
COM_UNCERTAINTY = 0.05


# --------------------------------------------------------------------------- rule 7: locked joints


def joints_to_lock(model: pin.Model, words: Sequence[str] = GRIPPER_WORDS) -> tuple[list[str], str]:
    """Joints to lock by name (gripper, finger, hand, head...) and why.

    Returns ``(names, note)``. Nothing is locked when the matching joints are
    at least half of the robot's joints (a hand model, a pan-tilt head): the
    note then says what was not locked and why.
    """
    names = [model.names[j] for j in range(1, model.njoints)]
    match = [n for n in names if any(w in n.lower() for w in words)]
    if not match:
        return [], "no joint named like " + "/".join(words)
    if len(match) >= len(names) / 2:
        return [], f"joints {match} look like gripper/hand/head joints but are {len(match)} of {len(names)}: not locked (that would lock most of the robot)"
    return match, f"locked by name ({'/'.join(words)})"


def massless_joints(robot: Robot, q: np.ndarray) -> list[str]:
    """Actuated joints whose mass-matrix diagonal at ``q`` is (numerically) zero: they move no inertia."""
    M = _mass(robot.model, q)
    return [robot.joint_names[i] for i in np.flatnonzero(np.diag(M) < NO_INERTIA)]


# --------------------------------------------------------------------------- rule 2: bounds and home


def bounded_joints(robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per tangent coordinate: ``(lower, upper, bounded, range)``.

    A joint is bounded only if ``lower < upper``, both finite and the range
    under 2 pi (:meth:`Robot.position_bounds`); ``range`` is inf for the rest.
    """
    lower, upper, bounded = robot.position_bounds()
    rng = np.where(bounded, upper - lower, np.inf)
    return lower, upper, bounded, rng


def mid_range_home(robot: Robot) -> np.ndarray:
    """Home in tangent coordinates about neutral: mid-range for bounded joints, 0 for the others."""
    lower, upper, bounded, _ = bounded_joints(robot)
    home = np.zeros(robot.nv)
    home[bounded] = 0.5 * (lower[bounded] + upper[bounded])
    return home


# --------------------------------------------------------------------------- rule 3: conditioning


def _mass(model: pin.Model, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
    data = data or model.createData()
    M = np.array(pin.crba(model, data, q)).reshape(model.nv, model.nv)  # 1 x 1 for a single joint
    return np.triu(M) + np.triu(M, 1).T


def tip_frame(model: pin.Model) -> int:
    """Return the frame used as the arm's tip: on the last joint, farthest from it."""
    last = model.njoints - 1
    best, dist = None, -1.0
    for f, frame in enumerate(model.frames):
        if frame.parentJoint == last:
            d = float(np.linalg.norm(frame.placement.translation))
            if d > dist:
                best, dist = f, d
    if best is None:  # pragma: no cover - Pinocchio always adds a frame per joint
        raise PPGenericError("no frame attached to the last joint")
    return best


@dataclass
class Conditioning:
    """Condition number of ``M`` or of the tip Jacobian at configurations of one robot.

    The Jacobian (6 x nv, world-aligned at the tip) has its linear rows
    divided by the arm's reach so that metres and radians weigh alike; its
    condition number uses the ``min(6, nv)`` largest singular values, so it
    is finite for arms with fewer than six joints and infinite exactly at a
    kinematic singularity.
    """

    robot: Robot
    criterion: str = "jacobian"

    def __post_init__(self) -> None:
        if self.criterion not in ("jacobian", "mass"):
            raise ValueError(f"conditioning criterion must be 'jacobian' or 'mass', got {self.criterion!r}")
        self.model = self.robot.model
        self.data = self.model.createData()
        self.neutral = pin.neutral(self.model)
        self.frame = tip_frame(self.model)
        self.reach = max(self._reach(), 0.05)

    def _reach(self) -> float:
        q = self.neutral
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        pts = [self.data.oMi[j].translation for j in range(1, self.model.njoints)] + [self.data.oMf[self.frame].translation]
        return float(sum(np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:])))

    def __call__(self, home: np.ndarray) -> float:
        q = pin.integrate(self.model, self.neutral, np.asarray(home, dtype=float))
        if self.criterion == "mass":
            return float(np.linalg.cond(_mass(self.model, q, self.data)))
        # reshape: Pinocchio returns a single-joint arm's 6 x 1 Jacobian as a vector
        J = np.array(pin.computeFrameJacobian(self.model, self.data, q, self.frame, pin.LOCAL_WORLD_ALIGNED)).reshape(6, self.model.nv)
        J[:3] /= self.reach
        s = np.linalg.svd(J, compute_uv=False)
        k = min(6, self.model.nv)
        return float(s[0] / s[k - 1]) if s[k - 1] > 1e-12 * s[0] else float("inf")


def nudge_sizes(rng: np.ndarray) -> np.ndarray:
    """Per joint ``min(0.3, 0.1 range)`` [rad]; 0.3 for unbounded joints."""
    return np.minimum(MAX_NUDGE, 0.1 * np.asarray(rng, dtype=float))


def nudge_home(
    robot: Robot, home: np.ndarray, criterion: str = "jacobian", max_patterns: int = 256, seed: int = 0
) -> tuple[np.ndarray, dict]:
    """Move ``home`` off singular configurations (rule 3).

    Every joint is nudged by ``±min(0.3, 0.1 range)``; of the sign patterns
    tried (all ``2^n`` up to ``max_patterns``, else a seeded sample of them)
    the best conditioned is kept. Returns the new home and what was done.
    """
    _, _, _, rng = bounded_joints(robot)
    size = nudge_sizes(rng)
    n = robot.nv
    cond = Conditioning(robot, criterion)
    if 2**n <= max_patterns:
        patterns = np.array(list(itertools.product((1.0, -1.0), repeat=n)))
    else:
        g = np.random.default_rng(seed)
        patterns = np.vstack([np.ones(n), g.choice((1.0, -1.0), size=(max_patterns - 1, n))])
    scores = np.array([cond(home + p * size) for p in patterns])
    best = int(np.argmin(scores))
    new = home + patterns[best] * size
    return new, {
        "criterion": f"condition number of {'M' if criterion == 'mass' else 'the tip Jacobian (linear rows / reach)'}",
        "before": cond(home),
        "after": float(scores[best]),
        "patterns_tried": int(len(patterns)),
        "nudge": (patterns[best] * size).tolist(),
    }


# --------------------------------------------------------------------------- rule 4: gravity vs effort


def known_efforts(robot: Robot) -> np.ndarray:
    """Effort limits [N m] with missing ones (0, negative, inf, NaN) as NaN."""
    eff = robot.effort_limit.copy()
    eff[~np.isfinite(eff) | (eff <= 0)] = np.nan
    return eff


def gravity_ratio(robot: Robot, home: np.ndarray, effort: np.ndarray | None = None, data: pin.Data | None = None) -> np.ndarray:
    """``|G_i(home)| / effort_i`` per joint (NaN where the effort is missing)."""
    model = robot.model
    data = data or model.createData()
    q = pin.integrate(model, pin.neutral(model), np.asarray(home, dtype=float))
    eff = known_efforts(robot) if effort is None else effort
    return np.abs(pin.computeGeneralizedGravity(model, data, q)) / eff


def _worst(ratio: np.ndarray) -> float:
    r = ratio[np.isfinite(ratio)]
    return float(r.max()) if r.size else 0.0


def holdable_home(
    robot: Robot,
    home: np.ndarray,
    margins: np.ndarray,
    fraction: float = GRAVITY_FRACTION,
    samples: int = 3000,
    seed: int = 0,
    criterion: str = "jacobian",
) -> tuple[np.ndarray, dict]:
    """Find a home the actuators can hold: gravity at most ``fraction`` of every known effort (rule 4).

    If ``home`` already qualifies it is kept. Otherwise seeded random homes
    are drawn within the reference margins (bounded joints: ``[lower + m,
    upper - m]``; others: ``home ± pi``), first near ``home`` and then
    farther (a quarter, half, then all of the admissible box); the first
    stage with a holdable candidate wins, and of its candidates the best
    conditioned is kept. If none qualifies, the candidate with the lowest
    worst-case ratio is returned and the report says so.
    """
    effort = known_efforts(robot)
    data = robot.model.createData()
    ratio0 = gravity_ratio(robot, home, effort, data)
    info: dict[str, Any] = {
        "rule": f"|G(home)| <= {fraction:g} x effort limit for every joint with a known effort",
        "ratio_at_home": _nan_to_none(ratio0),
        "searched": False,
    }
    if _worst(ratio0) <= fraction:
        info["holdable"] = True
        return np.asarray(home, dtype=float), info
    lower, upper, bounded, _ = bounded_joints(robot)
    lo = np.where(bounded, lower + margins, home - np.pi)
    hi = np.where(bounded, upper - margins, home + np.pi)
    lo, hi = np.minimum(lo, home), np.maximum(hi, home)
    g = np.random.default_rng(seed)
    cond = Conditioning(robot, criterion)
    best_any, best_any_ratio = np.asarray(home, dtype=float), _worst(ratio0)
    per_stage = max(samples // 3, 1)
    for stage, scale in enumerate((0.25, 0.5, 1.0)):
        a = home + scale * (lo - home)
        b = home + scale * (hi - home)
        cands = a + (b - a) * g.random((per_stage, robot.nv))
        worst = np.array([_worst(gravity_ratio(robot, c, effort, data)) for c in cands])
        k = int(np.argmin(worst))
        if worst[k] < best_any_ratio:
            best_any, best_any_ratio = cands[k], float(worst[k])
        ok = np.flatnonzero(worst <= fraction)
        if ok.size:
            scores = np.array([cond(cands[i]) for i in ok])
            pick = cands[ok[int(np.argmin(scores))]]
            info.update(searched=True, holdable=True, stage=f"within {scale:g} of the admissible box", candidates=int((stage + 1) * per_stage),
                        ratio_at_new_home=_nan_to_none(gravity_ratio(robot, pick, effort, data)))
            return pick, info
    info.update(searched=True, holdable=False, candidates=3 * per_stage, best_worst_ratio=best_any_ratio,
                ratio_at_new_home=_nan_to_none(gravity_ratio(robot, best_any, effort, data)))
    return best_any, info


def _nan_to_none(a: np.ndarray) -> list[float | None]:
    return [None if not np.isfinite(x) else float(x) for x in np.asarray(a, dtype=float)]


# --------------------------------------------------------------------------- rule 5: reference


def reference_amplitudes(rng: np.ndarray, v_max: np.ndarray, omega: np.ndarray, cap: float = MAX_AMPLITUDE) -> np.ndarray:
    """Per joint ``min(cap, 0.2 range, 0.5 v_max / omega)`` [rad].

    Unbounded joints (range inf) and missing velocity limits (0, negative,
    inf) drop out of the minimum.
    """
    rng = np.asarray(rng, dtype=float)
    v = np.asarray(v_max, dtype=float)
    omega = np.asarray(omega, dtype=float)
    a = np.full(rng.shape, float(cap))
    a = np.minimum(a, np.where(np.isfinite(rng), 0.2 * rng, np.inf))
    known_v = np.isfinite(v) & (v > 0)
    return np.minimum(a, np.where(known_v, 0.5 * np.where(known_v, v, 0.0) / omega, np.inf))


def default_omegas(n: int) -> np.ndarray:
    """Distinct angular frequencies [rad/s] per joint, so the joints do not move in lockstep."""
    return np.array([OMEGAS[i % len(OMEGAS)] for i in range(n)])


def initial_error(n: int, size: float = INITIAL_ERROR) -> np.ndarray:
    """Alternating-sign initial offsets from the reference (rule 5), [rad]."""
    return size * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)


# --------------------------------------------------------------------------- rule 6: missing efforts


def reference_torques(robot: Robot, home: np.ndarray, amplitude: np.ndarray, omega: np.ndarray, horizon: float, samples: int = 400) -> np.ndarray:
    """Inverse dynamics (nominal model) along the default sinusoid reference: (samples, nv) [N m]."""
    model = robot.model
    data = model.createData()
    q0 = pin.integrate(model, pin.neutral(model), np.asarray(home, dtype=float))
    out = np.empty((samples, model.nv))
    for k, t in enumerate(np.linspace(0.0, horizon, samples)):
        d = amplitude * np.sin(omega * t)
        dv = amplitude * omega * np.cos(omega * t)
        da = -amplitude * omega**2 * np.sin(omega * t)
        out[k] = pin.rnea(model, data, pin.integrate(model, q0, d), dv, da)
    return out


def replace_missing_efforts(
    robot: Robot, tau_ref: np.ndarray, home: np.ndarray, accel_margin: float = EFFORT_ACCEL_MARGIN
) -> tuple[np.ndarray, dict]:
    """Effort limits with the missing ones replaced (rule 6).

    A missing limit (0, inf) becomes ``2 max_t |tau_ref,i| + M_ii(home) a +
    m_i g c``: twice what the reference needs on the nominal model, room to
    accelerate the joint's own inertia by ``a = accel_margin`` [rad/s^2], and
    enough to hold the weight ``m_i g`` of everything the joint carries with
    its centre of mass ``c = COM_UNCERTAINTY`` off where the model says (a
    light wrist whose nominal gravity load is nearly 0 otherwise gets a limit
    the true, perturbed arm exceeds). Known limits far above that need (x100)
    are kept but flagged as likely placeholders.
    """
    eff = known_efforts(robot)
    model = robot.model
    data = model.createData()
    q = pin.integrate(model, pin.neutral(model), np.asarray(home, dtype=float))
    Mii = np.diag(_mass(model, q, data))
    pin.computeSubtreeMasses(model, data)
    carried = np.zeros(model.nv)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        carried[jm.idx_v:jm.idx_v + jm.nv] = data.mass[j]
    g = float(np.linalg.norm(model.gravity.linear))
    need = 2.0 * np.abs(tau_ref).max(axis=0) + Mii * accel_margin + carried * g * COM_UNCERTAINTY
    out = np.where(np.isfinite(eff), eff, need)
    names = robot.joint_names
    replaced = {names[i]: float(need[i]) for i in np.flatnonzero(~np.isfinite(eff))}
    placeholder = {names[i]: float(eff[i]) for i in np.flatnonzero(np.isfinite(eff) & (eff > 100.0 * need))}
    info = {
        "rule": f"missing (0 or inf) -> 2 max|tau_ref| + M_ii x {accel_margin:g} rad/s^2 + carried mass x g x {COM_UNCERTAINTY:g} m",
        "replaced": replaced,
        "likely_placeholders_kept": placeholder,
        "peak_reference_torque": dict(zip(names, np.abs(tau_ref).max(axis=0).tolist())),
        "peak_reference_torque_over_limit": dict(zip(names, (np.abs(tau_ref).max(axis=0) / out).tolist())),
    }
    return out, info


# --------------------------------------------------------------------------- the whole scenario


@dataclass
class DerivedScenario:
    """A scenario derived from a model, with everything it assumed.

    Attributes:
        scenario: the validated :class:`~ppgeneric.scenario.Scenario`.
        robot: the robot it was derived for (locked joints removed).
        assumptions: what was assumed and why (JSON-ready): home, amplitudes,
            replaced limits, locked joints, units, controller.

    """

    scenario: Scenario
    robot: Robot
    assumptions: dict = field(default_factory=dict)

    def summary(self) -> str:
        """Return the assumptions as lines of text (what ``ppgeneric run --robot`` prints)."""
        a = self.assumptions
        names = a["joints"]
        out = [f"no scenario for {a['source']!r}: derived one from the model (shared/spec/any_arm_defaults.md); assumed:"]
        out.append(f"  model: {Path(a['urdf_path']).name}, nq = {a['nq']}, nv = {a['nv']} ({len(names)} actuated joints: {', '.join(names)})")
        lk = a["locked_joints"]
        out.append(f"  locked joints: {lk['locked'] or 'none'} ({lk['note']})")
        if lk.get("massless"):
            out.append(f"  also locked (move no inertia, M_ii = 0): {lk['massless']}")
        b = a["bounds"]
        if b["unbounded"]:
            out.append(f"  unbounded (no usable limits, continuous, or range >= 2 pi): {', '.join(b['unbounded'])}")
        out.append(f"  home [rad] (mid-range / 0, nudged off singularity): {_fmt(a['home'])}")
        nd = a["nudge"]
        out.append(f"    nudge {_fmt(nd['nudge'])}: {nd['criterion']} {nd['before']:.3g} -> {nd['after']:.3g}")
        gr = a["gravity_check"]
        if gr["searched"]:
            verdict = "found" if gr["holdable"] else "NOT found (best kept; the arm may sag)"
            out.append(f"    gravity at mid-range home exceeded {GRAVITY_FRACTION:g} x effort: searched; holdable home {verdict}")
        worst = max((x for x in gr.get("ratio_at_new_home", gr["ratio_at_home"]) if x is not None), default=0.0)
        out.append(f"    gravity at home uses at most {100 * worst:.0f} % of a joint's effort limit")
        r = a["reference"]
        out.append(f"  reference: home + A_i sin(omega_i t), A = min({MAX_AMPLITUDE}, 0.2 range, 0.5 v_max/omega)")
        out.append(f"    A [rad] {_fmt(r['amplitude'])}")
        out.append(f"    omega [rad/s] {_fmt(r['omega'])}")
        if r["missing_velocity_limits"]:
            out.append(f"    missing velocity limits (ignored): {', '.join(r['missing_velocity_limits'])}")
        out.append(f"  initial error [rad] {_fmt(a['initial']['error'])}, initial velocity = the reference's")
        ef = a["effort_limits"]
        if ef["replaced"]:
            out.append(f"  missing effort limits replaced ({ef['rule']}): " + ", ".join(f"{k} {v:.3g}" for k, v in ef["replaced"].items()))
        if ef["likely_placeholders_kept"]:
            out.append("  effort limits > 100 x what the reference needs (placeholders?), kept: "
                       + ", ".join(f"{k} {v:.3g}" for k, v in ef["likely_placeholders_kept"].items()))
        out.append(f"  torque limits [N m] {_fmt(a['torque_limit'])}")
        out.append(f"  plant: {a['plant']}")
        dr = a.get("drives")
        if dr is not None:
            out.append(f"  drives ({dr['setting']}): armature [kg m^2] / damping [N m s/rad] / Coulomb friction [N m] per joint:")
            for j, row in dr["joints"].items():
                src = "; ".join(sorted(set(row["source"].values())))
                out.append(f"    {j}: {row['armature']:.3g} / {row['damping']:.3g} / {row['friction']:.3g}  ({src})")
        ctrl = {k: v for k, v in a["controller"].items() if k not in ("kind", "note")}
        out.append(f"  controller: {a['controller']['kind']} {ctrl or '(its defaults)'}; {a['controller']['note']}")
        sim = a["simulation"]
        out.append(f"  simulation: {sim['horizon']:g} s, T_d = {sim['T_d']:g} s (steady window t >= T_d), g = {sim['gravity']:g} m/s^2")
        out.append(f"  units: {a['units']}")
        for w in a["warnings"]:
            out.append(f"  WARNING: {w}")
        return "\n".join(out)


    def toml(self) -> str:
        """Return the derived scenario as a TOML scenario file, its assumptions as a comment header.

        A starting point for a hand-written scenario: edit it and run it with
        ``ppgeneric run FILE.toml``.
        """
        from .schema import scenario_to_dict
        from .toml import dumps

        header = "Scenario derived by ppgeneric.scenario.derive (ppgeneric run --robot); edit it and run it with\n"
        header += "`ppgeneric run THIS_FILE.toml`. How to choose the numbers: docs/arms.md.\n\n" + self.summary()
        return dumps(scenario_to_dict(self.scenario), header=header)


def _fmt(x) -> str:
    return "[" + ", ".join("-" if v is None else f"{v:.3g}" for v in x) + "]"


#: The recommended fault-tolerant controller, the default of ``ppgeneric run --robot`` (issue 11).
#: Every controller's own ``run --robot`` defaults come from its registration (nothing per arm:
#: the RL-PPFTC family runs on its preset "default").
RECOMMENDED_CONTROLLER = "rl_ppftc_fdi"


def _is_file(source: str | os.PathLike) -> bool:
    s = str(source)
    return s.lower().endswith(".urdf") or os.path.sep in s or Path(s).is_file()


def _load_full(source: str | os.PathLike) -> Robot:
    """Load the robot with no joint locked (URDF file or example-robot-data name)."""
    return load_urdf(source) if _is_file(source) else load_example_robot(str(source))


def _lock(full: Robot, names: Sequence[str], positions: dict[str, float] | None = None) -> Robot:
    """``full`` with ``names`` locked (at ``positions``, default 0 clipped to the limits)."""
    model, visual, locked = lock_joints(full.model, full.visual_model, list(names), positions)
    return Robot(model, visual, full.urdf_path, full.urdf_xml, list(full.package_dirs), locked, full.source, srdf_path=full.srdf_path)


def _usable_perturbation(robot: Robot, size: float, seed: int, warnings: list[str]) -> tuple[float, str]:
    """Return the perturbation size the plant accepts, and what the plant is.

    The plant refuses to perturb a URDF with a physically invalid link inertia
    (e.g. a point mass with zero rotational inertia, common on sensor links);
    then the plant is the nominal model and a warning says why.
    """
    from ..errors import InvalidInertia
    from ..sim.plant import Perturbation, perturb_document

    rest = "no friction, no disturbance, no fault"
    if size > 0:
        try:
            perturb_document(str(robot.urdf_path), Perturbation(random_size=size, seed=seed))
        except InvalidInertia as e:
            warnings.append(f"plant not perturbed (true plant = nominal model): {e}")
            return 0.0, f"the nominal model (no perturbation: {e}); {rest}"
        return size, f"seeded random perturbation of every link's mass, inertia and centre of mass by {100 * size:g} % (seed {seed}); {rest}"
    return 0.0, f"the nominal model (no perturbation); {rest}"


def derive_scenario(
    source: str | os.PathLike,
    controller: str = RECOMMENDED_CONTROLLER,
    horizon: float = 10.0,
    T_d: float = 2.0,
    gravity: float = 9.81,
    criterion: str = "jacobian",
    perturbation: float = 0.1,
    seed: int = 0,
    drives: str = "auto",
) -> DerivedScenario:
    """Derive a whole scenario for the arm at ``source`` (URDF path or example-robot-data name).

    Args:
        source: URDF file or example-robot-data name.
        controller: registered controller kind.
        horizon: simulated time [s].
        T_d: prescribed time of the envelope [s], also the start of the steady window.
        gravity: [m/s^2].
        criterion: home conditioning by the tip ``"jacobian"`` or ``"mass"`` matrix.
        perturbation: relative size of the seeded random plant perturbation.
        seed: seed of the perturbation and of the searches.
        drives: ``"auto"`` (armature, damping, friction from the description, cited data or the
            rule, :mod:`ppgeneric.drives`; the plant perturbs them like the masses) or ``"bare"``.

    """
    from ..controllers.registry import REGISTRY, controller_names

    if controller not in REGISTRY:
        raise PPGenericError(f"unknown controller {controller!r}; valid: {', '.join(controller_names())}")
    warnings: list[str] = []
    # rule 7: locked joints, by name, on the full model
    is_file = _is_file(source)
    full = _load_full(source)
    locked, lock_note = joints_to_lock(full.model)
    if not is_file:
        token = str(source).split("_")[0].lower()
        if token not in full.urdf_path.name.lower():
            warnings.append(f"example-robot-data's loader for {str(source)!r} gave {full.urdf_path.name}: check it is the robot you meant "
                            "(in example-robot-data 5.0.0 'ur3' loads the UR5)")
    robot = _lock(full, locked)
    robot.set_gravity(gravity)
    # rule 2: bounds and home
    lower, upper, bounded, rng = bounded_joints(robot)
    home = mid_range_home(robot)
    massless = massless_joints(robot, pin.integrate(robot.model, pin.neutral(robot.model), home))
    if massless and len(massless) == robot.nv:  # issue 14: say so instead of "locking leaves no actuated joint"
        from ..model import check_urdf_physics, load_urdf_document

        links = check_urdf_physics(load_urdf_document(robot.urdf_path), str(robot.urdf_path))
        raise PPGenericError(f"{source}: no actuated joint moves any mass (joints {massless}; links without mass or inertia: "
                             f"{links}): a dynamics simulation needs the mass and inertia of the moving links "
                             "(a kinematic-only model?)")
    if massless:
        locked = locked + massless
        positions = {n: float(home[robot.joint_index(n)]) for n in massless}
        robot = _lock(full, locked, {**robot.locked_joints, **positions})
        robot.set_gravity(gravity)
        lower, upper, bounded, rng = bounded_joints(robot)
        home = mid_range_home(robot)
    n, names = robot.nv, robot.joint_names
    # rule 5 (amplitudes first: they set the margins of the home search)
    omega = default_omegas(n)
    v_max = robot.velocity_limit
    amp = reference_amplitudes(rng, v_max, omega)
    e0 = initial_error(n)
    margins = amp + np.abs(e0) + 0.02
    # rule 3: off singular configurations
    home, nudge = nudge_home(robot, home, criterion, seed=seed)
    # rule 4: gravity vs effort
    home, grav = holdable_home(robot, home, margins, seed=seed, criterion=criterion)
    if not grav["holdable"]:
        warnings.append(f"no home found where gravity uses <= {GRAVITY_FRACTION:g} of every effort limit "
                        f"(best worst-case ratio {grav['best_worst_ratio']:.2f}); the arm may sag or collapse")
    if bounded.any():
        inside = (home - margins >= lower - 1e-9) | ~bounded
        inside &= (home + margins <= upper + 1e-9) | ~bounded
        if not inside.all():
            warnings.append(f"reference leaves the joint limits of {[names[i] for i in np.flatnonzero(~inside)]}")
    # rule 6: missing efforts from the inverse dynamics along the reference
    tau_ref = reference_torques(robot, home, amp, omega, horizon)
    limits, eff_info = replace_missing_efforts(robot, tau_ref, home)
    over = [names[i] for i in np.flatnonzero(np.abs(tau_ref).max(axis=0) > limits)]
    if over:
        warnings.append(f"the reference needs more torque than the limits of {over} allow")
    perturbation, plant_note = _usable_perturbation(robot, perturbation, seed, warnings)
    # rule 10: drives, after the effort limits (the rule scales by them)
    try:
        robot = with_drives(robot, drives, limits)
    except PPGenericError as e:
        raise PPGenericError(f"{source}: {e}") from None
    if drives == "auto":
        plant_note = plant_note.replace("no friction, ", "drives perturbed like the masses (see drives), ")
    missing_v = [names[i] for i in np.flatnonzero(~(np.isfinite(v_max) & (v_max > 0)))]
    revolute = robot.is_revolute()
    if revolute.all():
        units = "rad (all joints revolute)"
    else:
        units = (f"MIXED: revolute joints in rad, prismatic joints {[names[i] for i in np.flatnonzero(~revolute)]} in m; "
                 "the total TE mixes them, read the per-joint rows")
    ctrl = {"kind": controller, **copy.deepcopy(REGISTRY[controller].defaults_for(robot, home))}
    src = str(Path(source).resolve()) if is_file else str(source)
    data = {
        "name": f"{Path(src).stem if is_file else src}_defaults",
        "description": f"derived by ppgeneric.defaults for {src} (no scenario file)",
        "robot": {"source": src, "locked_joints": list(locked), "locked_positions": {k: float(v) for k, v in robot.locked_joints.items()},
                  "gravity": float(gravity), "drives": drives},
        "plant": {
            "torque_limit": "urdf" if not eff_info["replaced"] else [float(x) for x in limits],
            "perturbation": {"random_size": float(perturbation), "seed": int(seed)},
        },
        "reference": {
            "kind": "sinusoid",
            "home": [float(x) for x in home],
            "terms": [{"joint": names[i], "amplitude": float(amp[i]), "omega": float(omega[i]), "phase": -np.pi / 2} for i in range(n) if amp[i] > 0],
        },
        "initial": {"error": [float(x) for x in e0], "v": "reference"},
        "controller": ctrl,
        "simulation": {"horizon": float(horizon), "T_d": float(T_d), "control_rate": 1000.0, "integrator": "rk4"},
        "metrics": {"steady_from": float(T_d)},
    }
    sc = scenario_from_dict(data, base_dir=".", where=f"(derived for {src})")
    assumptions = {
        "source": src,
        "loaded_from": "URDF file" if is_file else "example-robot-data",
        "urdf_path": str(robot.urdf_path),
        "nq": robot.nq,
        "nv": robot.nv,
        "joints": names,
        "locked_joints": {"locked": dict(robot.locked_joints), "note": lock_note, "massless": massless},
        "bounds": {
            "rule": "bounded only if lower < upper, both finite, range < 2 pi",
            "lower": _nan_to_none(np.where(bounded, lower, np.nan)),
            "upper": _nan_to_none(np.where(bounded, upper, np.nan)),
            "unbounded": [names[i] for i in np.flatnonzero(~bounded)],
        },
        "home": [float(x) for x in home],
        "home_rule": "mid-range (bounded) / 0 (others), tangent coordinates about Pinocchio's neutral",
        "nudge": nudge,
        "gravity_check": grav,
        "reference": {"amplitude": amp.tolist(), "omega": omega.tolist(), "form": "home + A sin(omega t)", "missing_velocity_limits": missing_v},
        "initial": {"error": e0.tolist(), "v": "reference"},
        "effort_limits": eff_info,
        "torque_limit": limits.tolist(),
        "plant": plant_note,
        "drives": robot.drives.to_json(),
        "controller": ctrl | {"note": "one set of defaults for every arm, nothing rescaled per arm: RL-PPFTC and CTC multiply by M0, PD+G by diag M0(home); "
                      "PD+G and CTC at omega = 2 pi f_c / 200 (docs/arms.md)"},
        "simulation": {"horizon": horizon, "T_d": T_d, "gravity": gravity},
        "units": units,
        "warnings": warnings,
    }
    return DerivedScenario(sc, robot, assumptions)


__all__ = [
    "Conditioning",
    "DerivedScenario",
    "bounded_joints",
    "default_omegas",
    "derive_scenario",
    "gravity_ratio",
    "holdable_home",
    "initial_error",
    "joints_to_lock",
    "massless_joints",
    "mid_range_home",
    "nudge_home",
    "reference_amplitudes",
    "reference_torques",
    "replace_missing_efforts",
]
