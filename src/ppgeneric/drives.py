"""Joint drives: armature (reflected rotor inertia), viscous damping and Coulomb friction, per joint.

A real joint is driven through a gear: its rotor's inertia ``J_m`` appears at
the joint multiplied by the square of the reduction ``N``, the *armature*
``N^2 J_m`` that Pinocchio adds to the mass matrix's diagonal
(``model.armature``: ``crba``, ``rnea``, ``aba`` and ``computeMinverse`` all
include it). The drive also dissipates: viscous damping ``D v`` and Coulomb
friction ``F tanh(v / v_c)`` (the plant's smoothing, :class:`ppgeneric.sim.Plant`).

:func:`resolve_drives` finds each actuated joint's three numbers, from the
first source that has them (docs/physics.md, "Drives"):

1. an SRDF's ``<rotor_params>`` read by :func:`pinocchio.loadRotorParameters`:
   armature = rotor inertia x gear ratio^2 (example-robot-data's TALOS arm:
   1e-5 x 100^2 = 0.1 kg m^2);
2. the URDF: ``<dynamics damping friction>`` (non-zero values; ``0.0`` is
   read as "not given", as most ROS URDFs write it), and a ``<transmission>``
   whose actuator gives ``<motorInertia>`` with a ``<mechanicalReduction>``:
   armature = motorInertia x reduction^2;
3. :data:`SHIPPED`, the cited drive data of the arms the project ships
   scenarios for (MuJoCo Menagerie's MJCF models, by file and commit);
4. :func:`rule_drives`, for anything still missing, from the joint's effort
   limit: armature = effort / :data:`RULE_ACCELERATION`, damping = effort /
   :data:`RULE_DAMPING_SPEED`, friction = :data:`RULE_FRICTION_FRACTION` x
   effort. The three constants are the medians of the same ratios over the cited
   joints of :data:`SHIPPED` (computed from the table, :func:`rule_constants`):
   the drive of a typical cited arm joint, scaled to this joint's torque.

``drives = "bare"`` (a scenario's ``robot.drives``) is the URDF's inertias
alone: no armature, no damping, no friction, the plant ppgeneric had before
drives (a stress setting; the paper's two-link scenarios use it, the paper's
model has no drives).

Units: armature [kg m^2] (revolute) or [kg] (prismatic), damping [N m s/rad],
friction [N m].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
import pinocchio as pin
from lxml import etree

from .errors import URDFError

if TYPE_CHECKING:
    from .model import Robot

#: the scenario settings of ``robot.drives``
DRIVE_SETTINGS = ("auto", "bare")
DriveSetting = Literal["auto", "bare"]

#: MuJoCo Menagerie, the source of :data:`SHIPPED` (github.com/google-deepmind/mujoco_menagerie)
MENAGERIE = "MuJoCo Menagerie"


@dataclass(frozen=True)
class CitedDrive:
    """One joint's drive data from a public source. ``None``: the source gives no value."""

    effort: float  # the joint's URDF effort limit [N m] (for the rule's ratios)
    armature: float | None
    damping: float | None
    friction: float | None
    source: str


def _entries(joints, efforts, armature, damping, friction, source) -> dict[str, CitedDrive]:
    return {j: CitedDrive(e, a, d, f, source) for j, e, a, d, f in zip(joints, efforts, armature, damping, friction)}


_UR5E = f"{MENAGERIE} universal_robots_ur5e/ur5e.xml @1b428b08 (UR5e values; example-robot-data ships the UR5)"
_PANDA = f"{MENAGERIE} franka_emika_panda/panda.xml @1b428b08"
_XARM7 = f"{MENAGERIE} ufactory_xarm7/xarm7.xml @4f04d622"
_Z1 = f"{MENAGERIE} unitree_z1/z1.xml @19b9576c (no armature given)"

#: Cited drive data per URDF file name (example-robot-data 4.x) and joint name.
#: Kinova (example-robot-data's Jaco2 ``kinova.urdf``): Menagerie models the Gen3 only, without armature,
#: so it has no entry: the rule gives its drives.
SHIPPED: dict[str, dict[str, CitedDrive]] = {
    "ur5_robot.urdf": _entries(
        ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"],
        [150, 150, 150, 28, 28, 28], [0.1] * 6, [200, 200, 200, 15, 15, 15], [None] * 6, _UR5E),
    "panda.urdf": _entries(
        [f"panda_joint{i}" for i in range(1, 8)], [87, 87, 87, 87, 12, 12, 12], [0.1] * 7, [1.0] * 7, [None] * 7, _PANDA),
    "xarm7.urdf": _entries(
        [f"joint{i}" for i in range(1, 8)], [50, 50, 30, 30, 30, 20, 20], [0.1] * 7, [10, 10, 5, 5, 5, 2, 2], [1.0] * 7, _XARM7),
    "z1.urdf": _entries(
        [f"joint{i}" for i in range(1, 7)], [30, 60, 30, 30, 30, 30], [None] * 6, [1, 2, 1, 1, 1, 1], [1, 2, 1, 1, 1, 1], _Z1),
}


def rule_constants(table: dict[str, dict[str, CitedDrive]] | None = None) -> tuple[float, float, float]:
    """``(acceleration [rad/s^2], damping speed [rad/s], friction fraction [-])`` of the rule.

    Medians over every cited joint of ``table`` (default :data:`SHIPPED`) that
    gives the value: ``effort / armature``, ``effort / damping`` and
    ``friction / effort``.
    """
    rows = [c for arm in (table or SHIPPED).values() for c in arm.values()]
    acc = [c.effort / c.armature for c in rows if c.armature]
    speed = [c.effort / c.damping for c in rows if c.damping]
    frac = [c.friction / c.effort for c in rows if c.friction]
    return float(np.median(acc)), float(np.median(speed)), float(np.median(frac))


RULE_ACCELERATION, RULE_DAMPING_SPEED, RULE_FRICTION_FRACTION = rule_constants()

#: ``v_c`` [rad/s] of Coulomb friction ``F tanh(v / v_c)``: the plant's default smoothing, and what the nominal
#: models (the diagnoser's residual, RL-PPFTC's drive-loss feedforward) assume.
FRICTION_VELOCITY = 0.01


def drive_loss(damping: np.ndarray, friction: np.ndarray, v: np.ndarray, v_c: float = FRICTION_VELOCITY) -> np.ndarray:
    """``D v + F tanh(v / v_c)`` [N m]: the drives' loss at the velocity ``v``."""
    return damping * v + friction * np.tanh(v / v_c)


@dataclass
class Drives:
    """Per-joint drive parameters of a robot, and where each value came from.

    Attributes:
        joints: actuated joint names (one per velocity coordinate).
        armature: reflected rotor inertia [kg m^2 or kg] per joint.
        damping: viscous damping [N m s/rad] per joint.
        friction: Coulomb friction [N m] per joint.
        sources: per joint, ``{"armature": ..., "damping": ..., "friction": ...}``, the source of each.
        setting: ``"auto"`` (the sources above) or ``"bare"`` (all zero).
    """

    joints: list[str]
    armature: np.ndarray
    damping: np.ndarray
    friction: np.ndarray
    sources: dict[str, dict[str, str]] = field(default_factory=dict)
    setting: str = "auto"

    @classmethod
    def bare(cls, joints: list[str]) -> "Drives":
        n = len(joints)
        src = {j: {k: "bare (no drive)" for k in ("armature", "damping", "friction")} for j in joints}
        return cls(list(joints), np.zeros(n), np.zeros(n), np.zeros(n), src, "bare")

    def is_bare(self) -> bool:
        return not (np.any(self.armature) or np.any(self.damping) or np.any(self.friction))

    def perturbed(self, size: float, seed: int) -> "Drives":
        """A copy with every value scaled by ``U[1 - size, 1 + size]``, per joint and quantity (seeded).

        The plant's drive perturbation: its own random stream (``[seed, 17]``), so
        the link perturbation of a seed is the same with or without drives.
        """
        if size == 0:
            return Drives(list(self.joints), self.armature.copy(), self.damping.copy(), self.friction.copy(),
                          dict(self.sources), self.setting)
        g = np.random.default_rng([int(seed), 17])
        s = g.uniform(1 - size, 1 + size, size=(3, len(self.joints)))
        return Drives(list(self.joints), self.armature * s[0], self.damping * s[1], self.friction * s[2], dict(self.sources), self.setting)

    def to_json(self) -> dict:
        """The documented side file ``plant_drives.json`` (and the drives of ``assumptions.json``)."""
        return {
            "setting": self.setting,
            "units": {"armature": "kg m^2 (revolute) / kg (prismatic)", "damping": "N m s/rad", "friction": "N m (Coulomb, plant: F tanh(v / v_c))"},
            "joints": {j: {"armature": float(self.armature[i]), "damping": float(self.damping[i]), "friction": float(self.friction[i]),
                           "source": self.sources.get(j, {})} for i, j in enumerate(self.joints)},
            "rule": rule_text(),
        }

    def apply(self, model: pin.Model) -> None:
        """Write the drives into a Pinocchio model (``armature``, ``damping``, ``friction``)."""
        if model.nv != len(self.joints):
            raise ValueError(f"drives for {len(self.joints)} joints, model has nv = {model.nv}")
        model.armature = np.asarray(self.armature, dtype=float).copy()
        model.damping = np.asarray(self.damping, dtype=float).copy()
        model.friction = np.asarray(self.friction, dtype=float).copy()


def rule_text() -> str:
    return (f"joints with no drive data: armature = effort / {RULE_ACCELERATION:.4g} rad/s^2, damping = effort / "
            f"{RULE_DAMPING_SPEED:.4g} rad/s, Coulomb friction = {RULE_FRICTION_FRACTION:.4g} x effort (medians of these ratios "
            f"over the cited joints of ppgeneric.drives.SHIPPED, {MENAGERIE})")


# --------------------------------------------------------------------------- sources


def srdf_path_of(robot: "Robot") -> Path | None:
    """The robot's SRDF: the one its example-robot-data loader names, else ``NAME.srdf`` beside the URDF or in ``../srdf/``."""
    if robot.srdf_path:
        p = Path(robot.srdf_path)
        return p if p.is_file() else None
    urdf = Path(robot.urdf_path)
    for p in (urdf.with_suffix(".srdf"), urdf.parent.parent / "srdf" / (urdf.stem + ".srdf")):
        if p.is_file():
            return p
    return None


def srdf_rotor_armature(model: pin.Model, srdf: str | Path) -> dict[str, float]:
    """Armature per joint from an SRDF's ``<rotor_params>`` (``pinocchio.loadRotorParameters``).

    armature = rotor inertia x gear ratio^2, for the joints the SRDF names
    (and the model has). Pinocchio 3+ also adds that product to ``model.armature``;
    the copy used here starts from zero so the result is the SRDF's alone.
    """
    text = Path(srdf).read_text()
    if "rotor_params" not in text:
        return {}
    m = model.copy()
    m.armature = np.zeros(m.nv)
    m.rotorInertia = np.zeros(m.nv)
    m.rotorGearRatio = np.ones(m.nv)
    try:
        pin.loadRotorParameters(m, str(srdf), False)
    except Exception as e:  # a joint the reduced model lacks, a malformed file
        raise URDFError(f"{srdf}: <rotor_params> could not be read by pinocchio.loadRotorParameters: {e}") from None
    root = etree.fromstring(text.encode(), etree.XMLParser(resolve_entities=False, no_network=True))
    named = {j.get("name") for rp in root.iter("rotor_params") for j in rp.iter("joint")}
    out = {}
    for jid in range(1, m.njoints):
        name = m.names[jid]
        if name in named:
            iv = m.joints[jid].idx_v
            out[name] = float(m.rotorInertia[iv] * m.rotorGearRatio[iv] ** 2)
    return out


def urdf_drive_data(urdf_xml: str) -> dict[str, dict[str, float]]:
    """Per joint name, the drive data the URDF gives.

    ``damping``, ``friction`` (non-zero ``<dynamics>``), ``reduction`` and
    ``armature`` (``<transmission>``: motorInertia x mechanicalReduction^2).
    """
    root = etree.fromstring(urdf_xml.encode(), etree.XMLParser(resolve_entities=False, no_network=True, remove_comments=True))
    out: dict[str, dict[str, float]] = {}
    for joint in root.iter("joint"):
        dyn = joint.find("dynamics")
        if dyn is None or joint.get("name") is None:
            continue
        row = out.setdefault(joint.get("name"), {})
        for key in ("damping", "friction"):
            try:
                x = float(dyn.get(key, "0"))
            except ValueError:
                raise URDFError(f"joint {joint.get('name')!r}: <dynamics {key}={dyn.get(key)!r}> is not a number") from None
            if not np.isfinite(x) or x < 0:
                raise URDFError(f"joint {joint.get('name')!r}: <dynamics {key}> must be finite and >= 0, got {x}")
            if x > 0:
                row[key] = x
    for tr in root.iter("transmission"):
        jn = tr.find("joint")
        act = tr.find("actuator")
        if jn is None or act is None or jn.get("name") is None:
            continue
        red = act.findtext("mechanicalReduction") or tr.findtext("mechanicalReduction")
        inertia = act.findtext("motorInertia") or tr.findtext("motorInertia")
        row = out.setdefault(jn.get("name"), {})
        try:
            if red is not None:
                row["reduction"] = abs(float(red))
            if inertia is not None and red is not None and float(inertia) > 0:
                row["armature"] = float(inertia) * float(red) ** 2
        except ValueError:
            raise URDFError(f"transmission {tr.get('name')!r}: mechanicalReduction / motorInertia is not a number") from None
    return out


def rule_drives(effort: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(armature, damping, friction)`` of the rule from the effort limits [N m] (see the module docstring)."""
    e = np.asarray(effort, dtype=float)
    return e / RULE_ACCELERATION, e / RULE_DAMPING_SPEED, RULE_FRICTION_FRACTION * e


def resolve_drives(robot: "Robot", setting: str = "auto", effort: np.ndarray | None = None) -> Drives:
    """Each actuated joint's drive, from the first source that has it (module docstring).

    ``effort``: the effort limits the rule scales by (default the robot's; a
    missing one, 0 or inf, must be replaced first, as ``run --robot`` does).
    """
    names = robot.joint_names
    if setting == "bare":
        return Drives.bare(names)
    if setting != "auto":
        raise ValueError(f"unknown drives setting {setting!r}; valid: {', '.join(DRIVE_SETTINGS)}")
    model = robot.model
    n = robot.nv
    if any(model.joints[j].nv != 1 for j in range(1, model.njoints)):
        raise URDFError("drives: every actuated joint must have one velocity coordinate")
    eff = robot.effort_limit if effort is None else np.asarray(effort, dtype=float)
    arm, damp, fric = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    src: dict[str, dict[str, str]] = {j: {} for j in names}

    def put(i: int, key: str, value: float, source: str) -> None:
        target = {"armature": arm, "damping": damp, "friction": fric}[key]
        if np.isnan(target[i]):
            target[i] = float(value)
            src[names[i]][key] = source

    srdf = srdf_path_of(robot)
    if srdf is not None:
        for name, a in srdf_rotor_armature(model, srdf).items():
            if name in names:
                put(names.index(name), "armature", a, f"SRDF {srdf.name} <rotor_params> (pinocchio.loadRotorParameters)")
    urdf = urdf_drive_data(robot.urdf_xml)
    fname = Path(robot.urdf_path).name
    for i, name in enumerate(names):
        row = urdf.get(name, {})
        if "armature" in row:
            put(i, "armature", row["armature"], f"URDF {fname} <transmission> motorInertia x mechanicalReduction^2")
        for key in ("damping", "friction"):
            if key in row:
                put(i, key, row[key], f"URDF {fname} <dynamics {key}>")
    cited = SHIPPED.get(fname, {})
    for i, name in enumerate(names):
        c = cited.get(name)
        if c is None:
            continue
        for key in ("armature", "damping", "friction"):
            if getattr(c, key) is not None:
                put(i, key, getattr(c, key), c.source)
    missing = np.isnan(arm) | np.isnan(damp) | np.isnan(fric)
    if missing.any():
        bad = [names[i] for i in np.flatnonzero(missing & ~(np.isfinite(eff) & (eff > 0)))]
        if bad:
            raise URDFError(f"drives: joints {bad} have no drive data and no effort limit for the rule to scale "
                            "(give <limit effort>, or drives = \"bare\")")
        ra, rd, rf = rule_drives(np.where(np.isfinite(eff) & (eff > 0), eff, 0.0))
        for i in np.flatnonzero(missing):
            for key, value in (("armature", ra[i]), ("damping", rd[i]), ("friction", rf[i])):
                put(int(i), key, value, f"rule from effort {eff[i]:.4g} N m (ppgeneric.drives.rule_drives)")
    return Drives(list(names), arm, damp, fric, src, "auto")


def with_drives(robot: "Robot", setting: str = "auto", effort: np.ndarray | None = None) -> "Robot":
    """A copy of ``robot`` whose nominal model carries the drives of ``setting`` (:func:`resolve_drives`)."""
    out = robot.copy()
    drives = resolve_drives(robot, setting, effort)
    drives.apply(out.model)
    out.drives = drives
    return out


def drives_table(drives: Drives) -> str:
    """Markdown table of the drives (docs and ``ppgeneric run --robot``'s summary)."""
    lines = ["| joint | armature [kg m^2] | damping [N m s/rad] | friction [N m] | source |", "|---|---|---|---|---|"]
    for i, j in enumerate(drives.joints):
        s = drives.sources.get(j, {})
        srcs = sorted(set(s.values()))
        lines.append(f"| {j} | {drives.armature[i]:.4g} | {drives.damping[i]:.4g} | {drives.friction[i]:.4g} | {'; '.join(srcs)} |")
    return "\n".join(lines)


__all__ = [
    "DRIVE_SETTINGS",
    "SHIPPED",
    "CitedDrive",
    "Drives",
    "drives_table",
    "resolve_drives",
    "rule_constants",
    "rule_drives",
    "srdf_rotor_armature",
    "urdf_drive_data",
    "with_drives",
]
