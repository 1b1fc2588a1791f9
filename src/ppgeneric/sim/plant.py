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

Hard stops and jammed joints (docs/physics.md): every revolute or prismatic
joint with finite URDF position limits has a rigid, unilateral stop there
(continuous joints stay free); a ``jammed`` fault locks its joint. Both are
constraints of the same kind, a set ``S`` of joints held at ``v_S = 0``:

- impact: a joint reaching its stop (located inside the step) or a joint that
  jams gets the inelastic coupled velocity jump ``dv = M^-1 E_S lambda`` with
  ``v_S^+ = -e v_S^-`` (``e`` = restitution, default 0), which never adds
  kinetic energy: ``dT = -(1 - e^2)/2 v_i^2 / (M^-1)_ii`` for one joint;
- contact: while held, the free joints follow the partitioned dynamics with
  ``a_S = 0``, ``a = a_free + M^-1 E_S lambda``, ``lambda = -(M^-1)_SS^-1 a_free,S``;
  a stop is released when its ``lambda`` would pull (a unilateral constraint
  solved as a small active-set LCP), a jam only at its fault's end.

``M^-1`` is Pinocchio's ``computeMinverse`` (armature included). None of this
runs while no joint reaches a stop and none is jammed: then a step is the
plain ABA step, bitwise, plus one vector test of the result against the stops.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pinocchio as pin

from ..drives import FRICTION_VELOCITY, Drives
from ..dynamics import mirror_upper, solve_small
from ..errors import InvalidInertia, JointNotFound
from ..model import (  # noqa: F401  (UNLIMITED, stop_joints: re-exported; yourdfpy without trimesh, model.py)
    UNLIMITED,
    Robot,
    load_urdf_document,
    lock_joints,
    model_from_urdf_xml,
    stop_joints,
    yourdfpy,
)
from .disturbances import Disturbance, ZeroDisturbance
from .faults import FaultSchedule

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
    coulomb_velocity: float = FRICTION_VELOCITY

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
    doc = load_urdf_document(xml_path)  # parsed safely, as the nominal model was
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
        if not np.all(np.isfinite(origin)):
            raise InvalidInertia(f"link {link.name!r}: centre of mass is not finite (com_offset NaN or inf?)")
        link.inertial = yourdfpy.Inertial(origin=origin, mass=mass, inertia=inertia)
    return doc


@dataclass
class TruePlantModel:
    """The perturbed robot, the URDF document that describes it, and its drives.

    ``drives``: the true plant's drives (the nominal ones perturbed like the
    masses, :meth:`ppgeneric.drives.Drives.perturbed`), or ``None`` when the
    nominal robot carries none (its model's armature is then copied as it is).
    """

    model: pin.Model
    urdf_xml: str
    drives: Drives | None = None


def true_drives(robot: Robot, perturbation: Perturbation) -> Drives | None:
    """The plant's drives: the nominal robot's, each value scaled by ``U[1 - s, 1 + s]`` (``s = random_size``, same seed)."""
    if robot.drives is None:
        return None
    return robot.drives.perturbed(float(perturbation.random_size), int(perturbation.seed))


def build_true_model(robot: Robot, perturbation: Perturbation) -> TruePlantModel:
    """Perturbed copy of ``robot`` (same locked joints, gravity, limits; drives perturbed like the masses)."""
    drives = true_drives(robot, perturbation)
    if perturbation.is_identity():
        model = robot.model.copy()
        xml = robot.urdf_xml
        if _has_friction(robot, perturbation, drives):
            doc = load_urdf_document(robot.urdf_path)
            _write_friction(doc, robot, perturbation, drives)
            xml = _xml_text(doc)
    else:
        doc = perturb_document(str(robot.urdf_path), perturbation)
        _write_friction(doc, robot, perturbation, drives)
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
    if drives is not None:
        drives.apply(model)
    return TruePlantModel(model, xml, drives)


def _xml_text(doc: yourdfpy.URDF) -> str:
    """The document as URDF text (yourdfpy's ``write_xml_string`` returns bytes)."""
    xml = doc.write_xml_string()
    return xml.decode("utf-8") if isinstance(xml, bytes) else xml


def plant_friction(robot: Robot, p: Perturbation, drives: Drives | None) -> tuple[np.ndarray, np.ndarray]:
    """``(viscous, coulomb)`` of the plant per joint: the perturbation's extra friction plus the drives'."""
    viscous = np.broadcast_to(np.asarray(p.viscous, dtype=float), (robot.nv,)).copy()
    coulomb = np.broadcast_to(np.asarray(p.coulomb, dtype=float), (robot.nv,)).copy()
    if drives is not None:
        viscous += drives.damping
        coulomb += drives.friction
    return viscous, coulomb


def _has_friction(robot: Robot, p: Perturbation, drives: Drives | None) -> bool:
    viscous, coulomb = plant_friction(robot, p, drives)
    return bool(np.any(viscous) or np.any(coulomb))


def _write_friction(doc: yourdfpy.URDF, robot: Robot, p: Perturbation, drives: Drives | None = None) -> None:
    """Record the plant's friction (drives' and extra) as URDF ``<dynamics>`` so other simulators can replay it."""
    viscous, coulomb = plant_friction(robot, p, drives)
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

#: at most this many stop impacts are located inside one plant step
MAX_EVENTS_PER_STEP = 8
_NO_JOINTS = np.zeros(0, dtype=int)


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
        hard_stops: rigid unilateral stops at the URDF position limits of
            revolute and prismatic joints (see :func:`stop_joints`); ``False``
            for the old stop-less plant.
        restitution: coefficient ``e`` in [0, 1) of a stop impact (0: inelastic).
        bounce_velocity: impacts slower than this [rad/s or m/s] are inelastic
            whatever ``e`` (ends the infinite sequence of ever smaller bounces).
    """

    def __init__(
        self,
        robot: Robot,
        perturbation: Perturbation | None = None,
        disturbance: Disturbance | None = None,
        faults: FaultSchedule | None = None,
        torque_limit: np.ndarray | float | None = None,
        hard_stops: bool = True,
        restitution: float = 0.0,
        bounce_velocity: float = 1e-2,
    ) -> None:
        self.robot = robot
        self.perturbation = perturbation or Perturbation()
        true = build_true_model(robot, self.perturbation)
        self.model: pin.Model = true.model
        self.urdf_xml: str = true.urdf_xml
        #: the true plant's drives (armature in ``self.model``, damping and friction in ``viscous``/``coulomb``), or None
        self.drives: Drives | None = true.drives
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
        self.viscous, self.coulomb = plant_friction(robot, self.perturbation, self.drives)
        self.coulomb_velocity = float(self.perturbation.coulomb_velocity)
        self._has_friction = bool(np.any(self.viscous) or np.any(self.coulomb))
        from ..dynamics import is_flat

        #: revolute/prismatic joints only: ``pin.integrate(q, d) == q + d`` exactly
        self.flat = is_flat(self.model)
        if not 0.0 <= restitution < 1.0:
            raise ValueError(f"restitution must be in [0, 1), got {restitution}")
        self.restitution = float(restitution)
        self.bounce_velocity = float(bounce_velocity)
        self.hard_stops = bool(hard_stops)
        if hard_stops:
            self.stop_v, self._stop_q, self.stop_lower, self.stop_upper = stop_joints(self.model)
        else:
            self.stop_v, self._stop_q = _NO_JOINTS, _NO_JOINTS
            self.stop_lower, self.stop_upper = np.zeros(0), np.zeros(0)
        self._has_stops = bool(self.stop_v.size)
        # the stops over the whole configuration vector (+-inf elsewhere): no fancy index per step
        self._q_lower = np.full(self.model.nq, -np.inf)
        self._q_upper = np.full(self.model.nq, np.inf)
        self._q_lower[self._stop_q] = self.stop_lower
        self._q_upper[self._stop_q] = self.stop_upper
        self._strictly_lower = np.tri(n, n, -1, dtype=bool)
        #: number of stop impacts and jam engagements so far (diagnostics)
        self.impacts = 0

    # ---------------------------------------------------------------- actuation
    def reset(self) -> None:
        self.faults.reset()
        self.impacts = 0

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
        """Advance ``(q, v)`` by ``dt`` [s] with the actuator torque ``tau`` held constant.

        Hard stops and jammed joints are handled here (see the module
        docstring); while no joint touches a stop and none is jammed this is
        one plain RK4 or Euler step.
        """
        locked = self.faults.locked_joints(t) if self.faults.has_locking else _NO_JOINTS
        if locked.size:
            return self._constrained_step(t, q, v, tau, dt, integrator, locked)
        # A joint resting on a stop (or hitting one) shows as a free step that ends beyond it:
        # then the step is redone from (q, v) with the stop. One test per step, no Pinocchio call.
        q_next, v_next = self._step(t, q, v, tau, dt, integrator, None)
        if self._has_stops and self._beyond(q_next):
            return self._constrained_step(t, q, v, tau, dt, integrator, locked)
        return q_next, v_next

    def _step(
        self, t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float, integrator: str, locked: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 or semi-implicit Euler step; joints in ``locked`` held at ``v = a = 0``."""
        acc = self.acceleration if locked is None else (lambda t_, q_, v_, tau_, d_=None: self._held_acceleration(t_, q_, v_, tau_, d_, locked))
        if integrator == "rk4":
            h = 0.5 * dt
            d0, dm, d1 = self.disturbance(t), self.disturbance(t + h), self.disturbance(t + dt)
            a1 = acc(t, q, v, tau, d0)
            v2 = v + h * a1
            a2 = acc(t + h, self._integrate(q, h * v), v2, tau, dm)
            v3 = v + h * a2
            a3 = acc(t + h, self._integrate(q, h * v2), v3, tau, dm)
            v4 = v + dt * a3
            a4 = acc(t + dt, self._integrate(q, dt * v3), v4, tau, d1)
            q_next = self._integrate(q, (dt / 6.0) * (v + 2.0 * (v2 + v3) + v4))
            v_next = v + (dt / 6.0) * (a1 + 2.0 * (a2 + a3) + a4)
            return q_next, v_next
        if integrator == "euler":  # semi-implicit Euler
            v_next = v + dt * acc(t, q, v, tau)
            return self._integrate(q, dt * v_next), v_next
        raise ValueError(f"unknown integrator {integrator!r}; valid: {', '.join(INTEGRATORS)}")

    # ---------------------------------------------------------------- stops and locks
    def inverse_mass(self, q: np.ndarray) -> np.ndarray:
        """``M(q)^-1`` of the true arm (nv, nv), armature included (Pinocchio ``computeMinverse``)."""
        return mirror_upper(pin.computeMinverse(self.model, self.data, q), self._strictly_lower)  # the upper triangle is filled

    def _held_acceleration(self, t, q, v, tau, d, locked: np.ndarray) -> np.ndarray:
        """Accelerations with the joints ``locked`` held: ``a = a_free + M^-1 E lambda``, ``a_locked = 0``."""
        a = self.acceleration(t, q, v, tau, d)
        if locked.size == 1:
            i = int(locked[0])
            # column i of the symmetrised M^-1 from its upper triangle (what inverse_mass mirrors), unmirrored
            W = pin.computeMinverse(self.model, self.data, q)
            a -= np.concatenate((W[: i + 1, i], W[i, i + 1 :])) * (a[i] / W[i, i])
        else:
            W = self.inverse_mass(q)
            WS = W[:, locked]
            a -= WS @ solve_small(WS[locked], a[locked])
        a[locked] = 0.0
        return a

    def constraint_torque(self, t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, locked: Sequence[int]) -> np.ndarray:
        """Generalised force ``lambda`` [N m] the locks/stops on ``locked`` exert to hold ``a_locked = 0``."""
        locked = np.asarray(locked, dtype=int)
        a = self.acceleration(t, q, v, tau)
        W = self.inverse_mass(q)
        return np.linalg.solve(W[np.ix_(locked, locked)], -a[locked])

    def outside_stops(self, q: np.ndarray, tol: float = 1e-9) -> list[tuple[str, float, float, float]]:
        """``(joint, position, lower, upper)`` of every joint of ``q`` beyond its stops by more than ``tol``."""
        names = self.robot.joint_names
        out = []
        for k, i in enumerate(self.stop_v):
            x = float(q[self._stop_q[k]])
            if x > self.stop_upper[k] + tol or x < self.stop_lower[k] - tol:
                out.append((names[i], x, float(self.stop_lower[k]), float(self.stop_upper[k])))
        return out

    @property
    def has_stops(self) -> bool:
        """Some joint has hard stops (finite URDF limits, ``hard_stops`` on)."""
        return self._has_stops

    def beyond_stops(self, q: np.ndarray) -> bool:
        """Some joint strictly beyond a stop (or a NaN): a free step ending here must be redone with the stops."""
        return self._beyond(q)

    def _beyond(self, q: np.ndarray) -> bool:
        """Some joint strictly beyond a stop (or a NaN): the cheap test of every step."""
        return not ((self._q_lower <= q).all() and (q <= self._q_upper).all())

    def _contacts(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Masks over the stop joints: at (or beyond) the upper stop, at the lower stop."""
        qs = q[self._stop_q]
        return qs >= self.stop_upper, qs <= self.stop_lower

    def _impact(self, q: np.ndarray, v: np.ndarray, locked: np.ndarray) -> np.ndarray:
        """Velocity after the impulses of this instant: jammed joints stop, joints hitting a stop rebound.

        ``dv = M^-1 E_S Lambda`` with ``v_S^+`` prescribed (0 for a lock, ``-e v`` for an
        impact, 0 for a joint resting at a stop that the impulse would push into it).
        """
        S: list[int] = [int(i) for i in locked if v[i] != 0.0]
        target: list[float] = [0.0] * len(S)
        if self._has_stops:
            upper, lower = self._contacts(q)
            vs = v[self.stop_v]
            into = (upper & (vs > 0)) | (lower & (vs < 0))
            for k in np.flatnonzero(into):
                i = int(self.stop_v[k])
                if i in locked:
                    continue
                S.append(i)
                target.append(-self.restitution * v[i] if abs(v[i]) > self.bounce_velocity else 0.0)
        if not S:
            return v
        W = self.inverse_mass(q)
        for _ in range(self.stop_v.size + 1):
            idx = np.array(S, dtype=int)
            lam = np.linalg.solve(W[np.ix_(idx, idx)], np.array(target) - v[idx])
            v_new = v + W[:, idx] @ lam
            v_new[idx] = target
            if not self._has_stops:
                break
            vs = v_new[self.stop_v]
            pushed = ((upper & (vs > 0)) | (lower & (vs < 0))) & ~np.isin(self.stop_v, idx)
            if not pushed.any():
                break
            for k in np.flatnonzero(pushed):  # held at rest by the stop it would be pushed into
                S.append(int(self.stop_v[k]))
                target.append(0.0)
        self.impacts += 1
        v_new[locked] = 0.0
        return v_new

    def _held_set(self, t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, locked: np.ndarray) -> np.ndarray | None:
        """Joints held over the next step: the locked ones and every stop that pushes (active-set LCP)."""
        cand: list[int] = []
        sign: dict[int, float] = {}
        if self._has_stops:
            upper, lower = self._contacts(q)
            vs = v[self.stop_v]
            for k in np.flatnonzero((upper & (vs >= 0)) | (lower & (vs <= 0))):
                i = int(self.stop_v[k])
                if i not in locked:
                    cand.append(i)
                    sign[i] = 1.0 if upper[k] else -1.0  # a stop at the upper limit may only push down
        if not cand:
            return locked if locked.size else None
        a = self.acceleration(t, q, v, tau)
        W = self.inverse_mass(q)
        while cand:
            idx = np.array(list(locked) + cand, dtype=int)
            lam = solve_small(W[np.ix_(idx, idx)], -a[idx])
            pull = {i: sign[i] * lam[len(locked) + k] for k, i in enumerate(cand)}
            worst = max(pull, key=pull.get)
            if pull[worst] <= 0.0:
                return idx
            cand.remove(worst)  # that stop would have to pull: the joint leaves it
        return locked if locked.size else None

    def _gap(self, q: np.ndarray) -> np.ndarray:
        """Per stop joint, how far beyond its nearer stop it is [rad or m] (> 0: beyond)."""
        qs = q[self._stop_q]
        return np.maximum(qs - self.stop_upper, self.stop_lower - qs)

    def _constrained_step(self, t, q, v, tau, dt, integrator, locked) -> tuple[np.ndarray, np.ndarray]:
        """A step with stops and locks: impulses, held joints, impacts located inside the step."""
        q, v = np.array(q, dtype=float), np.array(v, dtype=float)
        t0, remaining = float(t), float(dt)
        for _ in range(MAX_EVENTS_PER_STEP):
            self._project(q)
            v = self._impact(q, v, locked)
            held = self._held_set(t0, q, v, tau, locked)
            q1, v1 = self._step(t0, q, v, tau, remaining, integrator, held)
            if not (self._has_stops and self._beyond(q1)) or not np.isfinite(q1).all():
                return q1, v1  # (a NaN is left to the caller's divergence check)
            s, k, q, v = self._locate(t0, q, v, tau, remaining, integrator, held, q1)
            iq = self._stop_q[k]  # on the stop to within 1e-12: put it there
            q[iq] = self.stop_upper[k] if q[iq] - self.stop_upper[k] > self.stop_lower[k] - q[iq] else self.stop_lower[k]
            t0 += s * remaining
            remaining -= s * remaining
            if remaining <= 1e-9 * dt:
                break
        self._project(q)
        return q, self._impact(q, v, locked)

    def _project(self, q: np.ndarray) -> None:
        if self._has_stops:
            q[self._stop_q] = np.clip(q[self._stop_q], self.stop_lower, self.stop_upper)

    def _locate(self, t, q, v, tau, dt, integrator, held, q1) -> tuple[float, int, np.ndarray, np.ndarray]:
        """Earliest fraction ``s`` of the step at which a free joint reaches its stop, and the state there.

        Illinois (modified regula falsi) on the stop gap of the joint that
        crosses first, each evaluation a partial step of ``s dt``; the gap at
        the returned state is below 1e-12 [rad or m] (or 60 iterations).
        """
        g0_all, g1_all = self._gap(q), self._gap(q1)
        crossing = np.flatnonzero(g1_all > 0)
        frac = -g0_all[crossing] / np.maximum(g1_all[crossing] - g0_all[crossing], 1e-300)
        k = int(crossing[np.argmin(frac)])
        a, ga = 0.0, min(float(g0_all[k]), -1e-300)
        b, gb = 1.0, float(g1_all[k])
        qs, vs, s = q1, None, 1.0
        side = 0
        for _ in range(60):
            s = b - gb * (b - a) / (gb - ga)
            s = min(max(s, a + 1e-12 * (b - a)), b)
            qs, vs = self._step(t, q, v, tau, s * dt, integrator, held)
            gaps = self._gap(qs)
            other = gaps > 1e-12
            other[k] = False
            if other.any():  # another joint crossed earlier: locate that one inside [a, s]
                k = int(np.flatnonzero(other)[np.argmax(gaps[other])])
                b, gb = s, float(gaps[k])
                ga = min(float(g0_all[k]), -1e-300)
                a, side = 0.0, 0
                continue
            gs = float(gaps[k])
            if abs(gs) <= 1e-12:
                break
            if gs > 0:
                b, gb = s, gs
                if side == -1:
                    ga *= 0.5
                side = -1
            else:
                a, ga = s, gs
                if side == 1:
                    gb *= 0.5
                side = 1
        return s, k, np.array(qs, dtype=float), np.array(vs, dtype=float)

    def compiled_step_supported(self) -> bool:
        """True when :func:`~ppgeneric.sim.loop.simulate` may run this plant's step in compiled kernels.

        The kernels (``_loop_kernels``) do exactly the free step's arithmetic for
        revolute/prismatic arms (``q + h v``); a step that ends beyond a stop, or one
        with a jammed joint, is redone by :meth:`step` (the same test :meth:`step`
        makes); any other plant uses :meth:`step` throughout.
        A subclass (or an instance) that replaces :meth:`step`, :meth:`acceleration`,
        :meth:`actuate` or :meth:`saturate` gets :meth:`step`.
        """
        cls, mine = type(self), vars(self)
        hooks = ("step", "acceleration", "actuate", "saturate", "friction")
        return self.flat and all(getattr(cls, k) is getattr(Plant, k) and k not in mine for k in hooks)

    # ---------------------------------------------------------------- energy
    def energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """Kinetic plus potential energy of the true arm [J].

        Kinetic energy ``0.5 v^T M(q) v`` from ``crba``, whose ``M`` includes the
        rotor (armature) energy ``0.5 sum armature v^2`` (``pin.computeKineticEnergy``
        includes the armature from Pinocchio 4 on, not before, so it is not used).
        """
        M = np.array(pin.crba(self.model, self.data, q))
        M = np.triu(M) + np.triu(M, 1).T
        return float(0.5 * v @ M @ v + pin.computePotentialEnergy(self.model, self.data, q))

    def drives_json(self) -> dict:
        """``plant_drives.json``: the true plant's drives per joint (what URDF cannot say: the armature).

        ``armature`` [kg m^2 or kg] is the plant model's; ``damping`` and ``friction``
        are the plant's total viscous and Coulomb coefficients (drives plus any extra
        friction of the perturbation), exactly what ``plant.urdf``'s ``<dynamics>`` says;
        ``coulomb_velocity`` [rad/s] the smoothing of ``F tanh(v / v_c)``.
        """
        names = self.robot.joint_names
        nominal = self.robot.drives
        return {
            "what": "drives of the true plant; plant.urdf carries damping and friction as <dynamics>, this file adds the armature "
                    "(reflected rotor inertia, Pinocchio's model.armature, MJCF's joint armature); docs/physics.md",
            "setting": None if nominal is None else nominal.setting,
            "coulomb_velocity": self.coulomb_velocity,
            "units": {"armature": "kg m^2 (revolute) / kg (prismatic)", "damping": "N m s/rad", "friction": "N m"},
            "joints": {j: {"armature": float(self.model.armature[i]), "damping": float(self.viscous[i]), "friction": float(self.coulomb[i]),
                           "nominal": None if nominal is None else {"armature": float(nominal.armature[i]), "damping": float(nominal.damping[i]),
                                                                    "friction": float(nominal.friction[i]), "source": nominal.sources.get(j, {})}}
                       for i, j in enumerate(names)},
        }

    def mjcf(self) -> str:
        """The true plant as MJCF (:func:`ppgeneric.sim.mjcf.model_to_mjcf`): armature, damping, friction, stops, effort limits."""
        from .mjcf import model_to_mjcf

        stops = np.zeros(self.n, dtype=bool)
        stops[self.stop_v] = True
        return model_to_mjcf(self.model, self.viscous, self.coulomb, self.torque_limit, stops,
                             name=f"{self.robot.model.name or 'robot'}_plant")

    def replay_files(self) -> dict[str, str]:
        """What replays this plant elsewhere, by file name: ``plant.urdf``, ``plant_drives.json``, ``plant.xml``.

        ``plant.xml`` is omitted (and ``plant_drives.json`` says why) for a model MJCF cannot express.
        """
        import json

        info = self.drives_json()
        files = {"plant.urdf": self.urdf_xml}
        try:
            files["plant.xml"] = self.mjcf()
            info["mjcf"] = "plant.xml: the true plant as MJCF (ppgeneric.sim.mjcf; no geometry, smoothed Coulomb friction becomes frictionloss)"
        except ValueError as e:
            info["mjcf"] = f"plant.xml not written: {e}"
        files["plant_drives.json"] = json.dumps(info, indent=1)
        return files

    def write_urdf(self, path) -> None:
        """Write the true plant as a URDF document (atomically)."""
        from ..storage import atomic_write_text

        atomic_write_text(path, self.urdf_xml)
