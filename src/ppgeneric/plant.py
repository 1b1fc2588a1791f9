"""The true plant: a perturbed copy of the robot, friction, disturbances, faults.

The controller knows the nominal :class:`~ppgeneric.model.Robot`; the plant is
the same arm with its inertial parameters perturbed *in the URDF document*
(per link: mass scale, centre-of-mass offset, inertia scale, or a seeded random
perturbation), so that the perturbed plant can be written as a URDF into every
results folder and replayed by any other simulator.

Actuation chain, per control sample held over the control period (ZOH)::

    u (command) --saturate(effort limits)--> u_sat --faults (Table I)--> tau
    M(q) a + C(q, v) v + G(q) = tau + d(t) - friction(v)

Forward dynamics is Pinocchio's ABA; integration is fixed-step RK4 or
semi-implicit Euler on the configuration manifold (``pin.integrate``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pinocchio as pin
import yourdfpy

from .disturbances import Disturbance, ZeroDisturbance
from .errors import InvalidInertia, JointNotFound
from .faults import FaultSchedule
from .model import Robot, lock_joints, model_from_urdf_xml

# ---------------------------------------------------------------------------
# Inertial perturbation
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class LinkPerturbation:
    """Perturbation of one link's inertial parameters.

    Attributes:
        mass_scale: multiplies the mass [-] (> 0).
        com_offset: added to the centre of mass, in the link's inertial frame [m].
        inertia_scale: multiplies the rotational inertia about the centre of mass [-] (> 0).
    """

    mass_scale: float = 1.0
    com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia_scale: float = 1.0


@dataclass(frozen=True)
class Perturbation:
    """How the true plant differs from the nominal model.

    Attributes:
        links: explicit per-link perturbations, by URDF link name.
        random_size: relative size ``s`` of a seeded random perturbation applied
            to every link with mass (mass and inertia scales uniform in
            ``[1 - s, 1 + s]``, centre-of-mass offset uniform in ``±s`` times
            ``max(|com|, 0.02 m)`` per axis); 0 for none. Explicit link entries
            are applied after the random part.
        seed: seed of the random part.
        viscous: viscous friction per joint [N m s/rad] (plant only).
        coulomb: Coulomb friction per joint [N m] (plant only), smoothed as
            ``coulomb * tanh(v / coulomb_velocity)``.
        coulomb_velocity: smoothing velocity of Coulomb friction [rad/s].
    """

    links: dict[str, LinkPerturbation] = field(default_factory=dict)
    random_size: float = 0.0
    seed: int = 0
    viscous: Sequence[float] | float = 0.0
    coulomb: Sequence[float] | float = 0.0
    coulomb_velocity: float = 0.01

    def is_identity(self) -> bool:
        return not self.links and self.random_size == 0.0


def check_inertia(name: str, mass: float, inertia: np.ndarray, tol: float = 1e-12) -> None:
    """Refuse a physically invalid link inertia, naming the link and the failed condition.

    Conditions: positive mass; symmetric, positive-definite rotational inertia
    whose principal moments satisfy the triangle inequality
    ``I1 + I2 >= I3`` (for every permutation).
    """
    if not np.isfinite(mass) or mass <= 0:
        raise InvalidInertia(f"link {name!r}: mass must be positive, got {mass} kg")
    inertia = np.asarray(inertia, dtype=float)
    if not np.all(np.isfinite(inertia)) or not np.allclose(inertia, inertia.T, atol=1e-12):
        raise InvalidInertia(f"link {name!r}: rotational inertia must be a finite symmetric matrix")
    eig = np.linalg.eigvalsh(inertia)
    if eig[0] <= 0:
        raise InvalidInertia(f"link {name!r}: rotational inertia is not positive definite (eigenvalues {eig})")
    scale = max(float(eig[-1]), 1e-300)
    if eig[0] + eig[1] < eig[2] - tol * scale:
        raise InvalidInertia(
            f"link {name!r}: principal moments {eig} violate the triangle inequality I1 + I2 >= I3"
        )


def _inertia_matrix(inertial: yourdfpy.Inertial) -> np.ndarray:
    return np.asarray(inertial.inertia, dtype=float).reshape(3, 3)


def perturb_document(xml_path: str, perturbation: Perturbation) -> yourdfpy.URDF:
    """The URDF document with each link's inertial parameters perturbed and checked."""
    doc = yourdfpy.URDF.load(xml_path, build_scene_graph=False, load_meshes=False, load_collision_meshes=False)
    links = {link.name: link for link in doc.robot.links}
    for name in perturbation.links:
        if name not in links:
            raise JointNotFound(name, list(links), what="link")
        if links[name].inertial is None or not (links[name].inertial.mass or 0) > 0:
            raise InvalidInertia(f"link {name!r} has no mass to perturb")
    rng = np.random.default_rng(perturbation.seed)
    s = float(perturbation.random_size)
    if not 0.0 <= s < 1.0:
        raise InvalidInertia(f"random perturbation size must be in [0, 1), got {s}")
    for link in doc.robot.links:  # document order: same seed, same plant
        inertial = link.inertial
        if inertial is None or inertial.mass is None or inertial.mass <= 0:
            continue
        origin = np.eye(4) if inertial.origin is None else np.asarray(inertial.origin, dtype=float).copy()
        mass = float(inertial.mass)
        inertia = _inertia_matrix(inertial) if inertial.inertia is not None else np.zeros((3, 3))
        if s > 0:
            ms, is_ = rng.uniform(1 - s, 1 + s, size=2)
            length = max(float(np.linalg.norm(origin[:3, 3])), 0.02)
            offset = rng.uniform(-s, s, size=3) * length
            mass *= ms
            inertia = inertia * is_
            origin[:3, 3] += origin[:3, :3] @ offset
        lp = perturbation.links.get(link.name)
        if lp is not None:
            mass *= lp.mass_scale
            inertia = inertia * lp.inertia_scale
            origin[:3, 3] += origin[:3, :3] @ np.asarray(lp.com_offset, dtype=float)
        check_inertia(link.name, mass, inertia)
        link.inertial = yourdfpy.Inertial(origin=origin, mass=mass, inertia=inertia)
    return doc


@dataclass
class TruePlantModel:
    """The perturbed robot and the URDF document that describes it."""

    model: pin.Model
    urdf_xml: str


def build_true_model(robot: Robot, perturbation: Perturbation) -> TruePlantModel:
    """Perturbed copy of ``robot`` (same locked joints, gravity, limits and armature)."""
    if perturbation.is_identity():
        xml = robot.urdf_xml
        model = robot.model.copy()
    else:
        doc = perturb_document(str(robot.urdf_path), perturbation)
        _write_friction(doc, robot, perturbation)
        xml = _xml_text(doc)
        full = model_from_urdf_xml(xml)
        model, _, _ = lock_joints(full, pin.GeometryModel(), list(robot.locked_joints), robot.locked_joints)
        if model.nv != robot.nv or [model.names[j] for j in range(1, model.njoints)] != robot.joint_names:
            raise InvalidInertia("perturbed model does not have the nominal model's joints")
        model.gravity = robot.model.gravity
        model.armature = robot.model.armature.copy()
        model.effortLimit = robot.model.effortLimit.copy()
        model.velocityLimit = robot.model.velocityLimit.copy()
        model.lowerPositionLimit = robot.model.lowerPositionLimit.copy()
        model.upperPositionLimit = robot.model.upperPositionLimit.copy()
        return TruePlantModel(model, xml)
    if np.any(np.asarray(perturbation.viscous) != 0) or np.any(np.asarray(perturbation.coulomb) != 0):
        doc = yourdfpy.URDF.load(str(robot.urdf_path), build_scene_graph=False, load_meshes=False)
        _write_friction(doc, robot, perturbation)
        xml = _xml_text(doc)
    return TruePlantModel(model, xml)


def _xml_text(doc: yourdfpy.URDF) -> str:
    """The document as URDF text (yourdfpy's ``write_xml_string`` returns bytes)."""
    xml = doc.write_xml_string()
    return xml.decode("utf-8") if isinstance(xml, bytes) else xml


def _write_friction(doc: yourdfpy.URDF, robot: Robot, p: Perturbation) -> None:
    """Record the plant's friction as URDF ``<dynamics>`` so other simulators can replay it."""
    viscous = np.broadcast_to(np.asarray(p.viscous, dtype=float), (robot.nv,))
    coulomb = np.broadcast_to(np.asarray(p.coulomb, dtype=float), (robot.nv,))
    if not (np.any(viscous) or np.any(coulomb)):
        return
    names = robot.joint_names
    for joint in doc.robot.joints:
        if joint.name in names:
            i = names.index(joint.name)
            joint.dynamics = yourdfpy.Dynamics(damping=float(viscous[i]), friction=float(coulomb[i]))


# ---------------------------------------------------------------------------
# The plant
# ---------------------------------------------------------------------------

INTEGRATORS = ("rk4", "euler")


class Plant:
    """True dynamics of the arm: saturation, faults, disturbance, friction, ABA.

    Args:
        robot: the nominal robot (only its structure and limits are used).
        perturbation: how the true plant differs from the nominal model.
        disturbance: ``d(t)`` [N m]; default none.
        faults: actuator fault schedule; default none.
        torque_limit: saturation of the command per joint [N m]; ``None`` uses
            the URDF's effort limits (missing ones, 0 or inf, do not saturate);
            ``np.inf`` disables saturation.
    """

    def __init__(
        self,
        robot: Robot,
        perturbation: Perturbation | None = None,
        disturbance: Disturbance | None = None,
        faults: FaultSchedule | None = None,
        torque_limit: np.ndarray | float | None = None,
    ) -> None:
        self.robot = robot
        self.perturbation = perturbation or Perturbation()
        true = build_true_model(robot, self.perturbation)
        self.model: pin.Model = true.model
        self.urdf_xml: str = true.urdf_xml
        self.data = self.model.createData()
        n = robot.nv
        self.n = n
        self.disturbance = disturbance or ZeroDisturbance(n)
        self.faults = faults or FaultSchedule(n)
        if torque_limit is None:
            lim = robot.effort_limit.copy()
            lim[(lim <= 0) | ~np.isfinite(lim)] = np.inf
        else:
            lim = np.broadcast_to(np.asarray(torque_limit, dtype=float), (n,)).copy()
        if np.any(lim <= 0):
            raise ValueError(f"torque limits must be positive, got {lim}")
        self.torque_limit = lim
        self._neg_limit = -lim
        self._unlimited = bool(np.all(np.isinf(lim)))
        self.viscous = np.broadcast_to(np.asarray(self.perturbation.viscous, float), (n,)).copy()
        self.coulomb = np.broadcast_to(np.asarray(self.perturbation.coulomb, float), (n,)).copy()
        self.coulomb_velocity = float(self.perturbation.coulomb_velocity)
        self._has_friction = bool(np.any(self.viscous) or np.any(self.coulomb))
        from .controllers.controller import is_flat  # structural helper only, no controller state

        #: revolute/prismatic joints only: ``pin.integrate(q, d) == q + d`` exactly
        self.flat = is_flat(self.model)

    # ---------------------------------------------------------------- actuation
    def reset(self) -> None:
        self.faults.reset()

    def saturate(self, u: np.ndarray) -> np.ndarray:
        if self._unlimited:
            return np.array(u, dtype=float, copy=True)
        return np.minimum(np.maximum(u, self._neg_limit), self.torque_limit)

    def actuate(self, t: float, u: np.ndarray) -> np.ndarray:
        """Applied actuator torque ``tau`` for command ``u`` at ``t``: saturation, then faults."""
        return self.faults.apply(t, self.saturate(u))

    def friction(self, v: np.ndarray) -> np.ndarray:
        return self.viscous * v + self.coulomb * np.tanh(v / self.coulomb_velocity)

    # ---------------------------------------------------------------- dynamics
    def acceleration(self, t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, d: np.ndarray | None = None) -> np.ndarray:
        """Joint accelerations of the true arm under actuator torque ``tau`` at time ``t``.

        ``d`` is the disturbance at ``t`` if the caller has it already.
        """
        total = tau + (self.disturbance(t) if d is None else d)
        if self._has_friction:
            total -= self.friction(v)
        return pin.aba(self.model, self.data, q, v, total)

    def _integrate(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        return q + dq if self.flat else pin.integrate(self.model, q, dq)

    def step(
        self, t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float, integrator: str = "rk4"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance ``(q, v)`` by ``dt`` [s] with the actuator torque ``tau`` held constant."""
        if integrator == "rk4":
            h = 0.5 * dt
            d0, dm, d1 = self.disturbance(t), self.disturbance(t + h), self.disturbance(t + dt)
            a1 = self.acceleration(t, q, v, tau, d0)
            v2 = v + h * a1
            a2 = self.acceleration(t + h, self._integrate(q, h * v), v2, tau, dm)
            v3 = v + h * a2
            a3 = self.acceleration(t + h, self._integrate(q, h * v2), v3, tau, dm)
            v4 = v + dt * a3
            a4 = self.acceleration(t + dt, self._integrate(q, dt * v3), v4, tau, d1)
            q_next = self._integrate(q, (dt / 6.0) * (v + 2.0 * (v2 + v3) + v4))
            v_next = v + (dt / 6.0) * (a1 + 2.0 * (a2 + a3) + a4)
            return q_next, v_next
        if integrator == "euler":  # semi-implicit Euler
            v_next = v + dt * self.acceleration(t, q, v, tau)
            return self._integrate(q, dt * v_next), v_next
        raise ValueError(f"unknown integrator {integrator!r}; valid: {', '.join(INTEGRATORS)}")

    def compiled_step_supported(self) -> bool:
        """True when :func:`~ppgeneric.simulate.simulate` may run this plant's step in compiled kernels.

        The kernels (``_loop_kernels``) do exactly :meth:`step`'s arithmetic for
        revolute/prismatic arms (``q + h v``); any other plant uses :meth:`step`.
        A subclass (or an instance) that replaces :meth:`step`, :meth:`acceleration`,
        :meth:`actuate` or :meth:`saturate` gets :meth:`step`.
        """
        cls, mine = type(self), vars(self)
        hooks = ("step", "acceleration", "actuate", "saturate", "friction")
        return self.flat and all(getattr(cls, k) is getattr(Plant, k) and k not in mine for k in hooks)

    # ---------------------------------------------------------------- energy
    def energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """Kinetic plus potential energy of the true arm [J].

        Includes the rotor (armature) energy ``0.5 sum armature v^2``, which ABA
        accounts for but ``pin.computeKineticEnergy`` does not.
        """
        return float(
            pin.computeKineticEnergy(self.model, self.data, q, v)
            + 0.5 * np.dot(self.model.armature, np.square(v))
            + pin.computePotentialEnergy(self.model, self.data, q)
        )

    def write_urdf(self, path) -> None:
        """Write the true plant as a URDF document (atomically)."""
        from .io import atomic_write_text

        atomic_write_text(path, self.urdf_xml)
