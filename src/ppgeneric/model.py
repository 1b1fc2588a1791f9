"""Loading any fixed-base arm into Pinocchio: from a URDF file or an example-robot-data name.

A :class:`Robot` bundles the Pinocchio model (the *nominal* model a controller
knows), its visual geometry, the URDF document it came from and the joint
limits, with the conventions ppgeneric uses everywhere:

- configurations ``q`` live in ``R^nq``, velocities and every per-joint signal
  (errors, torques) in the tangent space ``R^nv``; errors are
  ``pin.difference(q_d, q)`` and integration is ``pin.integrate``, so arms
  with continuous joints (``nq != nv``, e.g. Kinova) work unchanged;
- a URDF is first parsed safely (lxml without entity expansion, DTD loading
  or network access; a document that declares entities is refused) and read as
  a document by yourdfpy, and its physics is checked (:func:`check_urdf_physics`:
  finite inertials, mass >= 0, inertia positive semi-definite and satisfying the
  triangle inequality, non-zero joint axes, finite limits with lower <= upper),
  so that a malformed or physically impossible file gets a clear error naming
  the link or joint before Pinocchio sees it;
- ``package://NAME/...`` paths are resolved by searching upwards from the URDF
  for a folder called NAME, plus any ``package_dirs`` given.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import types
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pinocchio as pin
from lxml import etree


def _import_yourdfpy() -> types.ModuleType:
    """yourdfpy, without importing trimesh's package (and scipy) until something uses a mesh.

    yourdfpy imports ``trimesh`` at module level (seconds of imports) but its URDF
    parser and writer, all a run uses, need only ``trimesh.transformations``
    (numpy only). So, unless trimesh is already imported: that one submodule is
    loaded under a stand-in package object, yourdfpy is imported (its signatures'
    annotations ``trimesh.Trimesh`` and ``trimesh.Scene`` get placeholders), the
    stand-in is taken out of ``sys.modules`` again, and yourdfpy's ``trimesh`` becomes
    a proxy that imports the real trimesh on first use (scenes, meshes). Any other
    ``import trimesh`` is an ordinary import of the real package.
    """
    if "yourdfpy" in sys.modules or "trimesh" in sys.modules:
        import yourdfpy

        return yourdfpy
    spec = importlib.util.find_spec("trimesh")
    if spec is None or not spec.submodule_search_locations:
        import yourdfpy  # let it fail as it would

        return yourdfpy
    before = set(sys.modules)
    stand_in = types.ModuleType("trimesh")
    stand_in.__path__ = list(spec.submodule_search_locations)
    stand_in.__spec__, stand_in.__file__ = spec, spec.origin

    def placeholder(name: str):  # only yourdfpy's annotations read attributes at import time
        if name.startswith("__"):
            raise AttributeError(name)
        return type(name, (), {"__module__": "trimesh (imported on first use)"})

    stand_in.__getattr__ = placeholder
    sys.modules["trimesh"] = stand_in
    try:
        import trimesh.transformations  # noqa: F401 - numpy only

        import yourdfpy
    finally:
        for name in set(sys.modules) - before:  # the stand-in and its submodules: a later import gets the real package
            if name == "trimesh" or name.startswith("trimesh."):
                del sys.modules[name]
    yourdfpy.urdf.trimesh = _RealTrimesh("trimesh")
    return yourdfpy


class _RealTrimesh(types.ModuleType):
    """Stands for the ``trimesh`` package in yourdfpy: imports it on first attribute access."""

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        import trimesh

        return getattr(trimesh, name)


yourdfpy = _import_yourdfpy()

from .errors import FloatingBaseError, JointNotFound, URDFError

#: Gravity of the paper [m/s^2]; Pinocchio's default is 9.81.
PAPER_GRAVITY = 9.8

#: Largest URDF file read [bytes].
MAX_URDF_BYTES = 50 * 1024 * 1024
#: Relative tolerance of the inertia checks (positive semi-definite, triangle inequality),
#: times the largest principal moment: CAD exports round their moments.
INERTIA_TOLERANCE = 1e-6

#: Joint-name fragments locked by default for arms nobody wrote a scenario for.
GRIPPER_WORDS = ("finger", "gripper", "hand", "head", "jaw", "claw")


#: a URDF limit at or beyond this size [rad or m] is a placeholder for "no limit"
UNLIMITED = 1e10


def stop_joints(model: pin.Model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Joints whose URDF position limits are hard stops: ``(idx_v, idx_q, lower, upper)``.

    Every 1-dof joint with ``nq == nv == 1`` (revolute or prismatic, not
    continuous) whose URDF limits are finite, below :data:`UNLIMITED` in size
    and ordered ``lower < upper``. One rule for the true plant's stops and for
    what the diagnoser knows of them.
    """
    iv, iq, lo, hi = [], [], [], []
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if not jm.nq == jm.nv == 1:
            continue
        low, up = float(model.lowerPositionLimit[jm.idx_q]), float(model.upperPositionLimit[jm.idx_q])
        if np.isfinite(low) and np.isfinite(up) and max(abs(low), abs(up)) < UNLIMITED and low < up:
            iv.append(jm.idx_v)
            iq.append(jm.idx_q)
            lo.append(low)
            hi.append(up)
    return np.array(iv, dtype=int), np.array(iq, dtype=int), np.array(lo, dtype=float), np.array(hi, dtype=float)


@dataclass
class Robot:
    """A fixed-base arm: Pinocchio model, geometry and the URDF it came from.

    Attributes:
        model: Pinocchio model of the actuated joints (locked joints removed).
        visual_model: visual geometry (may be empty), reduced like ``model``.
        urdf_path: the URDF file the model was built from.
        urdf_xml: the URDF document as text (used to build perturbed plants).
        package_dirs: folders used to resolve ``package://`` paths.
        locked_joints: names of joints removed from the model, with their
            locked positions [rad or m].
        source: how the robot was named (URDF path or example-robot-data name).
        srdf_path: the SRDF its example-robot-data loader names (rotor parameters), if any.
        drives: the drive parameters its model carries (:class:`ppgeneric.drives.Drives`), or
            ``None``: the model as loaded (no drive applied; the plant then adds no drive friction).
    """

    model: pin.Model
    visual_model: pin.GeometryModel
    urdf_path: Path
    urdf_xml: str
    package_dirs: list[str]
    locked_joints: dict[str, float] = field(default_factory=dict)
    source: str = ""
    srdf_path: str | None = None
    drives: Any = None

    # ----------------------------------------------------------------- sizes
    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def nv(self) -> int:
        return self.model.nv

    @property
    def joint_names(self) -> list[str]:
        """Names of the actuated joints, one per tangent coordinate."""
        return [self.model.names[j] for j in range(1, self.model.njoints)]

    # ---------------------------------------------------------------- limits
    @property
    def effort_limit(self) -> np.ndarray:
        """Effort limits [N m or N] per velocity coordinate (0 or inf: missing)."""
        return np.array(self.model.effortLimit, dtype=float)

    @property
    def velocity_limit(self) -> np.ndarray:
        """Velocity limits [rad/s or m/s] per velocity coordinate (0: missing)."""
        return np.array(self.model.velocityLimit, dtype=float)

    def position_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-joint (lower, upper, bounded) in tangent coordinates.

        A joint is bounded only if ``lower < upper``, both finite and the range
        under 2 pi (continuous joints and placeholder limits are unbounded).
        """
        lower = np.full(self.nv, -np.inf)
        upper = np.full(self.nv, np.inf)
        bounded = np.zeros(self.nv, dtype=bool)
        for j in range(1, self.model.njoints):
            jm = self.model.joints[j]
            if jm.nq != jm.nv or jm.nv != 1:
                continue  # continuous (cos/sin) or multi-dof: no scalar bound
            lo = self.model.lowerPositionLimit[jm.idx_q]
            hi = self.model.upperPositionLimit[jm.idx_q]
            if np.isfinite(lo) and np.isfinite(hi) and lo < hi and hi - lo < 2 * np.pi - 1e-9:
                lower[jm.idx_v], upper[jm.idx_v], bounded[jm.idx_v] = lo, hi, True
        return lower, upper, bounded

    def hard_stops(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The joints whose position limits are hard stops: ``(idx_v, idx_q, lower, upper)``.

        The plant's rule (:func:`stop_joints`) on the nominal model: what the URDF says a
        controller may know (issue 17: the diagnoser knows the stops).
        """
        return stop_joints(self.model)

    def is_revolute(self) -> np.ndarray:
        """True per velocity coordinate for rotational joints (rad), False for prismatic (m)."""
        out = np.ones(self.nv, dtype=bool)
        for j in range(1, self.model.njoints):
            jm = self.model.joints[j]
            kind = jm.shortname()  # JointModelPX/PY/PZ, JointModelPrismaticUnaligned
            if "Prismatic" in kind or kind in ("JointModelPX", "JointModelPY", "JointModelPZ"):
                out[jm.idx_v : jm.idx_v + jm.nv] = False
        return out

    # ----------------------------------------------------------------- misc
    def joint_index(self, name: str) -> int:
        """Tangent index of an actuated joint by name; :class:`JointNotFound` otherwise."""
        names = self.joint_names
        if name not in names:
            raise JointNotFound(name, names)
        return self.model.joints[self.model.getJointId(name)].idx_v

    def set_gravity(self, g: float) -> None:
        """Gravity magnitude [m/s^2] along world -z."""
        self.model.gravity.linear = np.array([0.0, 0.0, -float(g)])

    @property
    def gravity(self) -> float:
        return float(-self.model.gravity.linear[2])

    def copy(self) -> "Robot":
        return Robot(
            model=self.model.copy(),
            visual_model=self.visual_model.copy(),
            urdf_path=self.urdf_path,
            urdf_xml=self.urdf_xml,
            package_dirs=list(self.package_dirs),
            locked_joints=dict(self.locked_joints),
            source=self.source,
            srdf_path=self.srdf_path,
            drives=self.drives,
        )


# ---------------------------------------------------------------------------
# URDF documents
# ---------------------------------------------------------------------------


def _safe_xml(path: Path) -> etree._Element:
    """The URDF's root element, parsed strictly and safely (no recovery, no entities, no DTD, no network)."""
    if path.stat().st_size > MAX_URDF_BYTES:
        raise URDFError(f"{path} is not a valid URDF: larger than {MAX_URDF_BYTES // (1024 * 1024)} MiB")
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False, dtd_validation=False,
                             huge_tree=False, recover=False, remove_blank_text=True)
    try:
        tree = etree.parse(str(path), parser)
    except etree.XMLSyntaxError as e:
        raise URDFError(f"{path} is not a valid URDF: malformed XML: {e}") from None
    dtd = tree.docinfo.internalDTD
    if dtd is not None and (list(dtd.iterentities()) or list(dtd.elements())):
        raise URDFError(f"{path} is not a valid URDF: it declares XML entities or a DTD (<!DOCTYPE ... [<!ENTITY ...]>); "
                        "refused, entities are not expanded")
    root = tree.getroot()
    if root is None or root.tag != "robot":
        raise URDFError(f"{path} is not a valid URDF: the root element is <{getattr(root, 'tag', None)}>, not <robot>")
    for node in root.iter():
        if isinstance(node, etree._Entity):
            raise URDFError(f"{path} is not a valid URDF: it uses the XML entity {node.text!r}; refused, entities are not expanded")
    etree.strip_tags(root, etree.Comment)
    etree.cleanup_namespaces(root)
    return root


def load_urdf_document(path: str | os.PathLike) -> yourdfpy.URDF:
    """The URDF at ``path`` as a yourdfpy document, parsed safely (never with yourdfpy's ``recover=True`` fallback).

    :class:`URDFError` with the reason for a missing, malformed or entity-declaring file.
    """
    path = Path(path)
    if not path.is_file():
        raise URDFError(f"URDF file not found: {path}")
    root = _safe_xml(path)
    try:
        with np.errstate(invalid="ignore", over="ignore"):  # a NaN origin: refused by check_urdf_physics, quietly
            robot = yourdfpy.URDF._parse_robot(xml_element=root)
        return yourdfpy.URDF(robot=robot, build_scene_graph=False, load_meshes=False, load_collision_meshes=False,
                             mesh_dir=str(path.parent))
    except Exception as e:  # yourdfpy raises many types on a bad attribute; wrap them all
        raise URDFError(f"{path} is not a valid URDF: {type(e).__name__}: {e}") from None


def _floats(values, what: str) -> np.ndarray:
    try:
        return np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise URDFError(f"{what}: not a number ({values!r})") from None


def check_urdf_physics(doc: yourdfpy.URDF, where: str = "URDF") -> list[str]:
    """Refuse a URDF whose inertials, axes or limits are not physical; return the links without mass.

    Every ``<inertial>``: origin, mass and inertia finite, mass >= 0, rotational
    inertia positive semi-definite and its principal moments satisfying the
    triangle inequality ``I1 + I2 >= I3`` (both up to :data:`INERTIA_TOLERANCE`
    of the largest moment). A point mass (mass > 0, zero rotational inertia) and a
    link without ``<inertial>`` are accepted: that is the documented point-mass
    case (the plant then refuses to *perturb* that link; ``ppgeneric run --robot``
    runs the nominal plant and says so). Every revolute, continuous and prismatic
    joint: origin and axis finite, axis non-zero, limits finite or absent,
    ``lower <= upper``, effort and velocity >= 0.
    If no link has mass, the model is kinematic-only: refused, naming the links.
    """
    massless: list[str] = []
    for link in doc.robot.links:
        inertial = link.inertial
        what = f"{where}: link {link.name!r}"
        if inertial is None:
            massless.append(link.name)
            continue
        mass = 0.0 if inertial.mass is None else float(_floats(inertial.mass, what + " mass"))
        if not np.isfinite(mass) or mass < 0:
            raise URDFError(f"{what}: mass must be finite and >= 0 kg, got {mass}")
        if inertial.origin is not None and not np.all(np.isfinite(_floats(inertial.origin, what + " inertial origin"))):
            raise URDFError(f"{what}: the centre of mass (inertial origin) is not finite")
        inertia = np.zeros((3, 3)) if inertial.inertia is None else _floats(inertial.inertia, what + " inertia").reshape(3, 3)
        if not np.all(np.isfinite(inertia)):
            raise URDFError(f"{what}: the rotational inertia is not finite ({inertia.ravel().tolist()})")
        eig = np.linalg.eigvalsh(0.5 * (inertia + inertia.T))
        tol = INERTIA_TOLERANCE * max(abs(float(eig[-1])), abs(float(eig[0])), 1e-300)
        if eig[0] < -tol:
            raise URDFError(f"{what}: the rotational inertia is not positive semi-definite (principal moments {eig.tolist()} kg m^2)")
        if eig[0] + eig[1] < eig[2] - tol:
            raise URDFError(f"{what}: principal moments {eig.tolist()} kg m^2 violate the triangle inequality I1 + I2 >= I3")
        if mass == 0:
            massless.append(link.name)
    for joint in doc.robot.joints:
        what = f"{where}: joint {joint.name!r}"
        if joint.origin is not None and not np.all(np.isfinite(_floats(joint.origin, what + " origin"))):
            raise URDFError(f"{what}: the origin is not finite")
        if joint.type not in ("revolute", "continuous", "prismatic"):
            continue
        axis = _floats(joint.axis if joint.axis is not None else [1.0, 0.0, 0.0], what + " axis")
        if axis.shape != (3,) or not np.all(np.isfinite(axis)):
            raise URDFError(f"{what}: the axis must be 3 finite numbers, got {axis.tolist()}")
        if np.linalg.norm(axis) < 1e-9:
            raise URDFError(f"{what}: the axis is zero ({axis.tolist()}); a joint needs a direction")
        lim = joint.limit
        if lim is not None:
            for name in ("lower", "upper", "effort", "velocity"):
                x = getattr(lim, name)
                if x is not None and not np.isfinite(float(x)):
                    raise URDFError(f"{what}: limit {name} must be finite or absent, got {x}")
            for name in ("effort", "velocity"):
                x = getattr(lim, name)
                if x is not None and float(x) < 0:
                    raise URDFError(f"{what}: limit {name} must be >= 0, got {x}")
            if joint.type != "continuous" and lim.lower is not None and lim.upper is not None and float(lim.lower) > float(lim.upper):
                raise URDFError(f"{what}: limit lower = {lim.lower} > upper = {lim.upper}")
    if len(massless) == len(doc.robot.links):
        raise URDFError(f"{where} is a kinematic-only model: no link has mass or inertia (links {massless} have no <inertial> "
                        "or zero mass); a dynamics simulation needs the mass and inertia of the moving links")
    return massless


def read_urdf_document(path: str | os.PathLike) -> yourdfpy.URDF:
    """Read and check a URDF, raising :class:`URDFError` with the reason.

    Checks: the file exists, parses safely as XML with a ``<robot>`` root
    (:func:`load_urdf_document`), its inertials, axes and limits are physical
    (:func:`check_urdf_physics`), it has at least one actuated (non-fixed)
    joint, and no floating or planar joint (a floating base is out of scope
    for ppgeneric).
    """
    path = Path(path)
    doc = load_urdf_document(path)
    if doc.robot is None:
        raise URDFError(f"{path} is not a valid URDF: no <robot> element")
    kinds = {j.name: j.type for j in doc.robot.joints}
    floating = [n for n, k in kinds.items() if k in ("floating", "planar")]
    if floating:
        raise FloatingBaseError(
            f"{path}: joint(s) {floating} are floating/planar; ppgeneric handles fixed-base "
            "arms only (a floating base is out of scope)"
        )
    if not any(k in ("revolute", "continuous", "prismatic") for k in kinds.values()):
        raise URDFError(f"{path} has no actuated joint (all joints are fixed); nothing to control")
    check_urdf_physics(doc, str(path))
    return doc


def _package_dirs_for(urdf_path: Path, xml: str, extra: Sequence[str] = ()) -> list[str]:
    """Folders that resolve every ``package://NAME/`` used by the URDF."""
    import re

    dirs: list[str] = [str(Path(d)) for d in extra]
    for name in sorted(set(re.findall(r"package://([^/]+)/", xml))):
        for parent in urdf_path.resolve().parents:
            if (parent / name).is_dir():
                if str(parent) not in dirs:
                    dirs.append(str(parent))
                break
    if str(urdf_path.resolve().parent) not in dirs:
        dirs.append(str(urdf_path.resolve().parent))
    return dirs


def _build_visual(model: pin.Model, urdf_path: Path, package_dirs: list[str]) -> pin.GeometryModel:
    try:
        return pin.buildGeomFromUrdf(model, str(urdf_path), pin.GeometryType.VISUAL, package_dirs=package_dirs)
    except Exception as e:  # missing meshes must not stop the dynamics
        warnings.warn(f"visual geometry of {urdf_path} not loaded ({e}); continuing without it")
        return pin.GeometryModel()


def model_from_urdf_xml(xml: str) -> pin.Model:
    """Pinocchio model (fixed base) from URDF text."""
    try:
        return pin.buildModelFromXML(xml)
    except Exception as e:
        raise URDFError(f"Pinocchio could not build the model: {e}") from e


def _check_fixed_base(model: pin.Model, where: str) -> None:
    if model.njoints > 1:
        first = model.joints[1].shortname()
        if "FreeFlyer" in first or "Planar" in first:
            raise FloatingBaseError(
                f"{where} has a floating base ({first}); ppgeneric handles fixed-base arms only "
                "(a floating base is out of scope)"
            )


def lock_joints(
    model: pin.Model,
    visual: pin.GeometryModel,
    names: Sequence[str],
    positions: dict[str, float] | None = None,
) -> tuple[pin.Model, pin.GeometryModel, dict[str, float]]:
    """Remove joints from a model through Pinocchio's reduced models.

    Each locked joint is held at ``positions[name]`` if given, else at 0 clipped
    to its limits. Raises :class:`JointNotFound` for a name the model lacks.
    """
    positions = dict(positions or {})
    valid = [model.names[j] for j in range(1, model.njoints)]
    for name in list(names) + list(positions):
        if name not in valid:
            raise JointNotFound(name, valid, what="joint to lock")
    if not names:
        return model, visual, {}
    q_ref = pin.neutral(model)
    locked: dict[str, float] = {}
    ids = []
    for name in names:
        jid = model.getJointId(name)
        jm = model.joints[jid]
        if jm.nq != 1:
            raise URDFError(f"joint {name!r} has {jm.nq} configuration coordinates; only 1-dof joints can be locked")
        lo, hi = model.lowerPositionLimit[jm.idx_q], model.upperPositionLimit[jm.idx_q]
        value = positions.get(name, 0.0)
        if np.isfinite(lo) and np.isfinite(hi) and lo <= hi:
            value = float(np.clip(value, lo, hi))
        q_ref[jm.idx_q] = value
        locked[name] = float(value)
        ids.append(jid)
    if len(ids) >= model.njoints - 1:
        raise URDFError("locking these joints leaves no actuated joint")
    if visual.ngeoms:
        reduced, reduced_visual = pin.buildReducedModel(model, visual, ids, q_ref)
    else:
        reduced, reduced_visual = pin.buildReducedModel(model, ids, q_ref), pin.GeometryModel()
    return reduced, reduced_visual, locked


def default_locked_joints(model: pin.Model) -> list[str]:
    """Gripper, finger, hand and head joints (by name), unless that locks most of the robot."""
    names = [model.names[j] for j in range(1, model.njoints)]
    locked = [n for n in names if any(w in n.lower() for w in GRIPPER_WORDS)]
    return locked if len(locked) < len(names) / 2 else []


# ---------------------------------------------------------------------------
# Public loaders
# ---------------------------------------------------------------------------


def load_urdf(
    path: str | os.PathLike,
    locked_joints: Sequence[str] = (),
    locked_positions: dict[str, float] | None = None,
    package_dirs: Sequence[str] = (),
    gravity: float | None = None,
) -> Robot:
    """Load a fixed-base arm from a URDF file.

    Args:
        path: URDF file.
        locked_joints: joints to remove (held fixed), e.g. Panda's fingers.
        locked_positions: where each locked joint is held [rad or m] (default 0).
        package_dirs: extra folders for ``package://`` paths.
        gravity: gravity magnitude [m/s^2]; default Pinocchio's 9.81.
    """
    path = Path(path)
    read_urdf_document(path)
    xml = path.read_text()
    dirs = _package_dirs_for(path, xml, package_dirs)
    model = model_from_urdf_xml(xml)
    _check_fixed_base(model, str(path))
    visual = _build_visual(model, path, dirs)
    model, visual, locked = lock_joints(model, visual, locked_joints, locked_positions)
    robot = Robot(model, visual, path, xml, dirs, locked, source=str(path))
    if gravity is not None:
        robot.set_gravity(gravity)
    return robot


def example_robot_names() -> list[str]:
    """Names that example-robot-data's loaders know."""
    from example_robot_data import robots_loader

    return sorted(robots_loader.ROBOTS)


def load_example_robot(
    name: str,
    locked_joints: Sequence[str] = (),
    locked_positions: dict[str, float] | None = None,
    gravity: float | None = None,
) -> Robot:
    """Load an arm of example-robot-data by name (``ur5``, ``panda``, ``kinova``, ``z1``, ...).

    The model is the loader's own (so any rotor parameters it reads from its
    SRDF are kept); the URDF path it came from is recorded for the plant.
    """
    from example_robot_data import robots_loader

    if name not in robots_loader.ROBOTS:
        raise URDFError(
            f"unknown example-robot-data robot {name!r}; known names: {', '.join(example_robot_names())}"
        )
    cls = robots_loader.ROBOTS[name]
    if getattr(cls, "free_flyer", False):
        raise FloatingBaseError(
            f"example-robot-data robot {name!r} has a floating base; ppgeneric handles fixed-base "
            "arms only (a floating base is out of scope)"
        )
    if not getattr(cls, "urdf_filename", ""):
        raise URDFError(f"example-robot-data robot {name!r} has no URDF (SDF only); not supported")
    inst = robots_loader.loader(name)
    urdf_path = Path(inst.df_path)
    read_urdf_document(urdf_path)
    xml = urdf_path.read_text()
    model = inst.robot.model.copy()
    _check_fixed_base(model, f"example-robot-data robot {name!r}")
    visual = inst.robot.visual_model.copy()
    dirs = _package_dirs_for(urdf_path, xml, [os.path.normpath(os.path.join(inst.model_path, "../.."))])
    model, visual, locked = lock_joints(model, visual, locked_joints, locked_positions)
    srdf = getattr(inst, "srdf_path", None)
    robot = Robot(model, visual, urdf_path, xml, dirs, locked, source=name,
                  srdf_path=str(srdf) if srdf and Path(srdf).is_file() else None)
    if gravity is not None:
        robot.set_gravity(gravity)
    return robot


def load_robot(
    source: str | os.PathLike,
    locked_joints: Sequence[str] | None = (),
    locked_positions: dict[str, float] | None = None,
    gravity: float | None = None,
) -> Robot:
    """Load a robot from a URDF path (``*.urdf`` or an existing file) or an example-robot-data name.

    ``locked_joints=None`` locks the default gripper/finger/hand/head joints.
    """
    s = str(source)
    is_file = s.lower().endswith(".urdf") or os.path.sep in s or Path(s).is_file()
    if locked_joints is None:
        if is_file:
            read_urdf_document(s)
            base = model_from_urdf_xml(Path(s).read_text())
        else:
            base = load_example_robot(s).model
        locked_joints = default_locked_joints(base)
    if is_file:
        return load_urdf(s, locked_joints, locked_positions, gravity=gravity)
    return load_example_robot(s, locked_joints, locked_positions, gravity=gravity)


__all__ = [
    "PAPER_GRAVITY",
    "Robot",
    "default_locked_joints",
    "example_robot_names",
    "load_example_robot",
    "load_robot",
    "load_urdf",
    "load_urdf_document",
    "check_urdf_physics",
    "lock_joints",
    "model_from_urdf_xml",
    "read_urdf_document",
]

