"""MJCF export of a Pinocchio model: the true plant as MuJoCo reads it (``plant.xml`` of a results folder).

One MuJoCo body per Pinocchio joint, placed as ``model.jointPlacements``
places it, carrying the joint's inertia ``model.inertias`` (the URDF links
rigidly attached to it, already merged by Pinocchio: mass, centre of mass,
rotational inertia about it); the joint itself is a ``hinge`` (revolute,
continuous) or ``slide`` (prismatic) with

- ``armature``: ``model.armature`` (MuJoCo adds it to the mass matrix's diagonal, as Pinocchio does);
- ``damping``: the plant's viscous coefficient [N m s/rad];
- ``frictionloss``: the plant's Coulomb coefficient [N m] (MuJoCo solves dry
  friction as a constraint; ppgeneric's plant smooths it as ``F tanh(v / v_c)``,
  so a replay differs there at velocities below about ``v_c``);
- ``range``/``limited``: the plant's hard stops (finite limits of revolute and prismatic joints).

Each joint gets a ``motor`` actuator with the effort limit as its force range,
the gravity is the model's, the integrator RK4. No geometry is exported (the
dynamics needs none); ``tests/test_mjcf.py`` checks MuJoCo's mass matrix and
bias forces from this file against Pinocchio's. Needs no MuJoCo to write.
"""

from __future__ import annotations

from typing import Sequence
from xml.sax.saxutils import quoteattr

import numpy as np
import pinocchio as pin


def _f(x: float) -> str:
    return repr(float(x))


def _v(xs) -> str:
    return " ".join(_f(x) for x in np.asarray(xs, dtype=float).ravel())


def _axis_and_type(jm) -> tuple[str, np.ndarray, bool]:
    """``(mjcf type, axis, continuous)`` of a 1-dof Pinocchio joint model."""
    short = jm.shortname()
    table = {"JointModelRX": ("hinge", (1, 0, 0)), "JointModelRY": ("hinge", (0, 1, 0)), "JointModelRZ": ("hinge", (0, 0, 1)),
             "JointModelRUBX": ("hinge", (1, 0, 0)), "JointModelRUBY": ("hinge", (0, 1, 0)), "JointModelRUBZ": ("hinge", (0, 0, 1)),
             "JointModelPX": ("slide", (1, 0, 0)), "JointModelPY": ("slide", (0, 1, 0)), "JointModelPZ": ("slide", (0, 0, 1))}
    if short in table:
        kind, axis = table[short]
        return kind, np.array(axis, dtype=float), "RUB" in short
    inner = jm.extract() if hasattr(jm, "extract") else jm
    axis = getattr(inner, "axis", None)
    if axis is None:
        raise ValueError(f"joint model {short} has no MJCF equivalent (1-dof revolute, continuous or prismatic only)")
    kind = "slide" if "Prismatic" in short else "hinge"
    return kind, np.asarray(axis, dtype=float), "Unbounded" in short


def model_to_mjcf(
    model: pin.Model,
    damping: Sequence[float] | None = None,
    frictionloss: Sequence[float] | None = None,
    effort: Sequence[float] | None = None,
    stops: Sequence[bool] | None = None,
    name: str = "plant",
    timestep: float = 1e-3,
) -> str:
    """MJCF text of ``model`` (fixed base), with the drives and limits given per velocity coordinate.

    Args:
        model: the Pinocchio model (its ``armature`` is written per joint).
        damping: viscous damping per joint [N m s/rad] (default 0).
        frictionloss: Coulomb friction per joint [N m] (default 0).
        effort: actuator force range per joint [N m]; inf or 0: unlimited.
        stops: per joint, whether the position limits are hard stops (default: finite, ordered limits).
        name: the MJCF model name.
        timestep: MuJoCo's time step [s].
    """
    nv = model.nv
    damping = np.zeros(nv) if damping is None else np.asarray(damping, dtype=float)
    frictionloss = np.zeros(nv) if frictionloss is None else np.asarray(frictionloss, dtype=float)
    effort = np.full(nv, np.inf) if effort is None else np.asarray(effort, dtype=float)
    children: dict[int, list[int]] = {}
    for j in range(1, model.njoints):
        if model.joints[j].nv != 1:
            raise ValueError(f"joint {model.names[j]!r} has {model.joints[j].nv} velocity coordinates; MJCF export needs 1-dof joints")
        children.setdefault(int(model.parents[j]), []).append(j)
    g = np.asarray(model.gravity.linear, dtype=float)
    lines = [f"<mujoco model={quoteattr(name)}>",
             '  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>',
             f'  <option gravity="{_v(g)}" timestep="{_f(timestep)}" integrator="RK4"/>',
             "  <worldbody>"]

    def body(j: int, depth: int) -> None:
        pad = "  " * depth
        jm = model.joints[j]
        iv = jm.idx_v
        M = model.jointPlacements[j]
        q = pin.Quaternion(M.rotation)
        quat = (q.w, q.x, q.y, q.z)
        lines.append(f"{pad}<body name={quoteattr(model.names[j] + '_body')} pos=\"{_v(M.translation)}\" quat=\"{_v(quat)}\">")
        inertia = model.inertias[j]
        rot = np.asarray(inertia.inertia, dtype=float)
        mass = float(inertia.mass)
        if mass > 0:
            full = (rot[0, 0], rot[1, 1], rot[2, 2], rot[0, 1], rot[0, 2], rot[1, 2])
            lines.append(f'{pad}  <inertial pos="{_v(inertia.lever)}" mass="{_f(mass)}" fullinertia="{_v(full)}"/>')
        kind, axis, continuous = _axis_and_type(jm)
        attrs = [f"name={quoteattr(model.names[j])}", f'type="{kind}"', f'axis="{_v(axis)}"',
                 f'armature="{_f(model.armature[iv])}"', f'damping="{_f(damping[iv])}"', f'frictionloss="{_f(frictionloss[iv])}"']
        lo, hi = float(model.lowerPositionLimit[jm.idx_q]), float(model.upperPositionLimit[jm.idx_q])
        limited = (stops[iv] if stops is not None else (np.isfinite(lo) and np.isfinite(hi) and lo < hi and max(abs(lo), abs(hi)) < 1e10))
        if limited and not continuous:
            attrs.append(f'range="{_f(lo)} {_f(hi)}" limited="true"')
        else:
            attrs.append('limited="false"')
        lines.append(f"{pad}  <joint {' '.join(attrs)}/>")
        for c in children.get(j, []):
            body(c, depth + 1)
        lines.append(f"{pad}</body>")

    for j in children.get(0, []):
        body(j, 2)
    lines.append("  </worldbody>")
    lines.append("  <actuator>")
    for j in range(1, model.njoints):
        iv = model.joints[j].idx_v
        e = effort[iv]
        rng = f' ctrlrange="{_f(-e)} {_f(e)}" ctrllimited="true"' if np.isfinite(e) and e > 0 else ' ctrllimited="false"'
        lines.append(f"    <motor name={quoteattr(model.names[j] + '_motor')} joint={quoteattr(model.names[j])} gear=\"1\"{rng}/>")
    lines.append("  </actuator>")
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"


def mjcf_qpos(model: pin.Model, q: np.ndarray) -> np.ndarray:
    """MuJoCo's ``qpos`` (one angle per hinge) of Pinocchio's configuration ``q`` (continuous joints as cos/sin)."""
    out = np.zeros(model.nv)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.nq == 2:
            out[jm.idx_v] = np.arctan2(q[jm.idx_q + 1], q[jm.idx_q])
        else:
            out[jm.idx_v] = q[jm.idx_q]
    return out


__all__ = ["mjcf_qpos", "model_to_mjcf"]
