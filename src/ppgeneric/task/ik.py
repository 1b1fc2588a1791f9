"""Joint references from a task-space path: differential inverse kinematics with pink, checked before the run.

:func:`solve_path` marches pink's QP-based differential IK (:func:`pink.solve_ik`,
a ``FrameTask`` for the frame plus a light ``PostureTask`` that resolves the
redundancy towards the home posture, with the model's joint position and
velocity limits) along a :class:`~ppgeneric.task.path.TaskPath` at
``rate`` [Hz]. The frame task's gain is 1 and its target at step ``k`` is the
path at ``t_{k+1}``: each QP step lands on the next path point up to the
linearisation error, so the knots reproduce the path (the test checks it
by forward kinematics).

Before the march the IK converges from the home posture onto the path's
start (many small steps, like a robot moving to the start before the task).
A path the arm cannot follow raises :class:`TaskPathError` naming the first
time it fails and why: out of reach, a joint at its position or velocity
limit, or a singular frame Jacobian.

Joints can be held fixed (``fixed``: tangent indices held at their value in
``q_start``): the reduced arm that reconfiguration solves for after a joint
locks. Then the directions the reduced arm cannot move in (:func:`lost_directions`
of its Jacobian) or cannot reach (a knot's residual beyond the knot tolerance,
named by its largest world axis) are reported as lost, and the rest tracked in
the least-squares sense.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ..errors import ScenarioError
from .path import TaskPath

#: Names of the six task directions (world frame): translations, then rotations.
DIRECTIONS = ("x", "y", "z", "rx", "ry", "rz")


class TaskPathError(ScenarioError):
    """A task path the arm cannot follow: the first time it fails [s] and the reason."""

    def __init__(self, t: float, reason: str, frame: str = "") -> None:
        self.t = float(t)
        self.reason = reason
        where = f" of frame {frame!r}" if frame else ""
        super().__init__(f"reference.task: the path{where} cannot be followed at t = {t:.3f} s: {reason}")


@dataclass
class IKOptions:
    """Settings of the path IK (one set for every arm).

    Attributes:
        rate: first knots per second [Hz] (the joint reference is a C2 cubic spline through them); doubled
            until the spline between the knots follows the path (``interpolation_tolerance``).
        max_rate: the highest knot rate the refinement goes to [Hz].
        interpolation_tolerance: largest frame position error of the spline at a knot midpoint beyond its
            neighbouring knots' own errors [m]: a quarter of ``position_tolerance``.
        orientation_interpolation_tolerance: the same for the orientation [rad].
        posture_cost: weight of the posture task (redundancy resolution) [cost] / [rad].
        position_tolerance: largest frame position error at a knot [m] before the path is refused.
        orientation_tolerance: largest frame orientation error at a knot [rad] (pose paths).
        singular_threshold: smallest singular value of the frame Jacobian (translational rows in [m/rad],
            rotational rows dimensionless) below which a knot is singular.
        limit_margin: a joint this close to a position limit [rad or m] counts as at the limit.
        start_iterations: most IK steps to converge from home onto the path's start.
        solver: the qpsolvers backend.
    """

    rate: float = 50.0
    posture_cost: float = 1e-3
    position_tolerance: float = 2e-4
    orientation_tolerance: float = 2e-3
    max_rate: float = 1600.0
    interpolation_tolerance: float = 5e-5
    orientation_interpolation_tolerance: float = 5e-4
    singular_threshold: float = 2e-3
    limit_margin: float = 1e-3
    start_iterations: int = 3000
    solver: str = "daqp"


@dataclass
class PathSolution:
    """Knots of the joint reference along a path.

    Attributes:
        t: (K,) knot times [s].
        q: (K, nq) configurations.
        delta: (K, nv) tangent offsets about ``home`` (unwrapped: ``delta_{k+1} = delta_k + v_k dt``).
        position_error: (K,) frame position error at each knot [m].
        orientation_error: (K,) frame orientation error at each knot [rad] (zeros for a position path).
        sigma_min: (K,) smallest singular value of the (moving joints') task Jacobian.
        lost: task directions the reduced arm cannot move in, with the first time each is lost
            (``{"x": 4.0, ...}``; empty when the arm holds every direction of the task).
        fixed: tangent indices held fixed.
        rate: the knot rate of this solution [Hz] (``IKOptions.rate`` or a refinement of it).
        interpolation_error: largest position error of the spline at a knot midpoint beyond its knots' own [m].
        interpolation_orientation_error: the same for the orientation [rad].
    """

    t: np.ndarray
    q: np.ndarray
    delta: np.ndarray
    position_error: np.ndarray
    orientation_error: np.ndarray
    sigma_min: np.ndarray
    lost: dict[str, float] = field(default_factory=dict)
    fixed: tuple[int, ...] = ()
    rate: float = 0.0
    interpolation_error: float = 0.0
    interpolation_orientation_error: float = 0.0


def frame_id(model: pin.Model, frame: str | None) -> tuple[int, str]:
    """``(id, name)`` of ``frame`` (``None``: the frame of the last link, the body of the last joint)."""
    if frame is None:
        last = model.njoints - 1
        # the last body frame attached to the last joint
        ids = [i for i, f in enumerate(model.frames) if f.parentJoint == last and f.type == pin.FrameType.BODY]
        if not ids:
            ids = [i for i, f in enumerate(model.frames) if f.parentJoint == last]
        fid = ids[-1]
        return fid, model.frames[fid].name
    if not model.existFrame(frame):
        names = [f.name for f in model.frames if f.type in (pin.FrameType.BODY, pin.FrameType.OP_FRAME, pin.FrameType.FIXED_JOINT)]
        raise ScenarioError(f"reference.task.frame: no frame {frame!r} in the robot; valid: {', '.join(names)}")
    return model.getFrameId(frame), frame


def frame_errors(model: pin.Model, fid: int, qs: np.ndarray, p_target: np.ndarray, R_target: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Position error [m] and orientation error [rad] (angle of ``R_target^T R``) of frame ``fid`` at configurations ``qs``."""
    data = model.createData()
    pe = np.empty(len(qs))
    oe = np.zeros(len(qs))
    for k, q in enumerate(qs):
        pin.forwardKinematics(model, data, q)
        M = pin.updateFramePlacement(model, data, fid)
        pe[k] = np.linalg.norm(M.translation - p_target[k])
        if R_target is not None:
            oe[k] = np.linalg.norm(pin.log3(R_target.T @ M.rotation))
    return pe, oe


def _rotation(model, data, fid, q):
    pin.forwardKinematics(model, data, q)
    return pin.updateFramePlacement(model, data, fid).rotation


def _task_jacobian(model, data, q, fid, moving, orientation):
    J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
    J = J if orientation else J[:3]
    return J[:, moving]


def lost_directions(J: np.ndarray, threshold: float, rotation_first: bool = False) -> list[str]:
    """Task directions a Jacobian (3 or 6 rows, world-aligned) cannot move in: the world axes its small singular vectors point along.

    ``rotation_first`` (6 rows): name each lost direction by its rotational part only, as an IK that holds the
    position first gives the rotation up.
    """
    U, s, _ = np.linalg.svd(J, full_matrices=True)
    rows = J.shape[0]
    s_full = np.concatenate([s, np.zeros(rows - len(s))])
    weak = U[:, s_full < threshold]
    if weak.shape[1] == 0:
        return []
    out = []
    for c in range(weak.shape[1]):
        col = weak[:, c]
        if rotation_first and rows == 6:
            out.append(DIRECTIONS[3 + int(np.argmax(np.abs(col[3:])))])
        else:
            out.append(DIRECTIONS[int(np.argmax(np.abs(col)))])
    return sorted(set(out), key=DIRECTIONS.index)


def _reason(model, robot_names, q, v, fid, p_target, moving, orientation, opts, data) -> str:
    """Why the frame could not reach its target at a knot: reach, limits or singularity."""
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    reasons = []
    pin.forwardKinematics(model, data, q)
    M = pin.updateFramePlacement(model, data, fid)
    err = np.linalg.norm(M.translation - p_target)
    reasons.append(f"the frame is {err * 1e3:.2f} mm from its target {np.round(p_target, 4).tolist()} m")
    base = data.oMi[1].translation
    reach = sum(np.linalg.norm(model.jointPlacements[j].translation) for j in range(2, model.njoints)) + np.linalg.norm(
        model.frames[fid].placement.translation)
    if np.linalg.norm(p_target - base) > reach:
        reasons.append(f"out of reach (target {np.linalg.norm(p_target - base):.3f} m from the first joint, reach {reach:.3f} m)")
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.nq != 1 or not np.isfinite(lo[jm.idx_q]) or not np.isfinite(hi[jm.idx_q]):
            continue
        x = q[jm.idx_q]
        if x <= lo[jm.idx_q] + opts.limit_margin or x >= hi[jm.idx_q] - opts.limit_margin:
            reasons.append(f"joint {model.names[j]} at its position limit ({x:.4f} in [{lo[jm.idx_q]:.4f}, {hi[jm.idx_q]:.4f}])")
        vl = model.velocityLimit[jm.idx_v]
        if np.isfinite(vl) and vl > 0 and abs(v[jm.idx_v]) >= 0.99 * vl:
            reasons.append(f"joint {model.names[j]} at its velocity limit ({v[jm.idx_v]:.3f} of +-{vl:.3f})")
    J = _task_jacobian(model, data, q, fid, moving, orientation)
    smin = np.linalg.svd(J, compute_uv=False).min() if J.shape[1] >= J.shape[0] else 0.0
    if smin < opts.singular_threshold:
        reasons.append(f"singular (smallest singular value of the frame Jacobian {smin:.2e} < {opts.singular_threshold:g})")
    else:
        reasons.append(f"smallest singular value of the frame Jacobian {smin:.3g}")
    return "; ".join(reasons)


def solve_path(
    model: pin.Model,
    frame: str | None,
    path: TaskPath,
    home: np.ndarray,
    horizon: float,
    opts: IKOptions | None = None,
    t_start: float = 0.0,
    q_start: np.ndarray | None = None,
    fixed: tuple[int, ...] = (),
    blend: float = 0.0,
    strict: bool = True,
    blend_offset: bool = False,
    orientation_weight: float = 1.0,
) -> PathSolution:
    """Joint knots along ``path`` from ``t_start`` to ``horizon`` [s], from ``opts.rate`` refined until the spline follows the path.

    The knots are solved at ``opts.rate``, then again at twice the rate while the
    spline through them leaves the path between knots by more than
    ``opts.interpolation_tolerance`` (position) or ``opts.orientation_interpolation_tolerance``
    beyond the knots' own errors, or (``strict``, the scenario's reference) a knot itself is
    further than that from the path, up to ``opts.max_rate``; a knot beyond the knot tolerance
    is tried again up to ``4 * opts.rate`` before the path is refused. ``strict``: a path whose
    spline still leaves it by more than ``opts.position_tolerance`` at ``max_rate`` is
    refused (:class:`TaskPathError`, naming the time).

    Args:
        model: the nominal Pinocchio model.
        frame: the frame that follows the path (``None``: the last link).
        path: the target.
        home: posture target of the redundancy (nq).
        horizon: last time [s].
        q_start: configuration to start from (default ``home``, then converged onto the path's start).
        fixed: tangent indices held at their ``q_start`` value (a locked joint).
        blend: [s] with ``q_start`` given, move from the frame's pose at ``q_start`` onto the path over
            this time (smoothstep) instead of converging before ``t_start``.
        strict: raise :class:`TaskPathError` where the frame misses the path; ``False``: least squares,
            the misses and the lost directions recorded.
        blend_offset: blend the frame's start *offset* from the path away (``p(t) + (1 - s) (p_0 - p(t_start))``)
            instead of moving from the start position onto the path (``(1 - s) p_0 + s p(t)``): a start on the
            path then stays on it (a passive joint's re-solve, :mod:`ppgeneric.controllers.task_reconfig`).
    """
    opts = opts or IKOptions()
    if not (opts.rate > 0 and opts.max_rate >= opts.rate):
        raise ValueError(f"IK rates must satisfy 0 < rate <= max_rate, got rate {opts.rate}, max_rate {opts.max_rate}")
    rate = float(opts.rate)
    while True:
        try:
            sol, t_worst = _solve_at(model, frame, path, home, horizon, opts, rate, t_start, q_start, fixed, blend, strict,
                                     blend_offset, orientation_weight)
        except TaskPathError:
            # a knot off the path may be the linearisation of too long a step (a fast path): tried again up to four
            # times the first rate (the fixed 200 Hz of before) before the path is refused
            if 2 * rate > min(opts.max_rate, 4 * opts.rate):
                raise
            rate *= 2
            continue
        fine = (sol.interpolation_error <= opts.interpolation_tolerance
                and sol.interpolation_orientation_error <= opts.orientation_interpolation_tolerance)
        if strict:  # the scenario's reference: its knots as close to the path as the spline between them
            fine = (fine and float(sol.position_error.max()) <= opts.interpolation_tolerance
                    and float(sol.orientation_error.max()) <= opts.orientation_interpolation_tolerance)
        if fine or 2 * rate > opts.max_rate:
            break
        rate *= 2
    if strict and sol.interpolation_error > opts.position_tolerance:
        _, fname = frame_id(model, frame)
        raise TaskPathError(t_worst, f"between its knots the joint reference leaves the path by {sol.interpolation_error * 1e3:.3f} mm "
                            f"even at {rate:g} knots per second (a corner or a path too fast for the spline)", fname)
    return sol


def _solve_at(model, frame, path, home, horizon, opts, rate, t_start, q_start, fixed, blend, strict, blend_offset,
              orientation_weight) -> tuple[PathSolution, float]:
    """:func:`solve_path` at one knot rate; also the time of the worst knot midpoint [s]."""
    import pink
    from pink.limits import ConfigurationLimit, VelocityLimit
    from pink.tasks import FrameTask, PostureTask

    _, fname = frame_id(model, frame)
    orientation = path.has_orientation
    fixed = tuple(sorted(set(int(i) for i in fixed)))
    q_full0 = np.array(home if q_start is None else q_start, dtype=float)
    home = np.asarray(home, dtype=float)
    # the arm the IK moves: the model with the fixed joints locked at their q_start value (pinocchio's reduced model)
    lock_ids = sorted({j for j in range(1, model.njoints) for i in fixed if model.joints[j].idx_v <= i < model.joints[j].idx_v + model.joints[j].nv})
    work = pin.buildReducedModel(model, lock_ids, q_full0) if lock_ids else model.copy()
    # where each of work's joints sits in the full model's q and v
    q_map, v_map = [], []
    for j in range(1, work.njoints):
        jf = model.getJointId(work.names[j])
        q_map += list(range(model.joints[jf].idx_q, model.joints[jf].idx_q + model.joints[jf].nq))
        v_map += list(range(model.joints[jf].idx_v, model.joints[jf].idx_v + model.joints[jf].nv))
    q_map_a, v_map_a = np.array(q_map, dtype=int), np.array(v_map, dtype=int)
    vlim = np.array(work.velocityLimit, dtype=float)
    vlim[~np.isfinite(vlim) | (vlim <= 0)] = 10.0  # a URDF without velocity limits: 10 rad/s
    work.velocityLimit = vlim
    moving = list(range(work.nv))
    q0 = q_full0[q_map_a]
    fid = work.getFrameId(fname)
    data = work.createData()
    config = pink.Configuration(work, data, q0)
    task = FrameTask(fname, position_cost=1.0, orientation_cost=float(orientation_weight) if orientation else 0.0,
                     lm_damping=1e-6, gain=1.0)
    posture = PostureTask(cost=opts.posture_cost)
    posture.set_target(home[q_map_a])
    limits = [ConfigurationLimit(work), VelocityLimit(work)]
    dt = 1.0 / rate
    R = path.rotation

    def target(p, rot=None):
        if rot is None:
            rot = R if R is not None else config.get_transform_frame_to_world(fname).rotation
        return pin.SE3(rot, np.asarray(p, dtype=float))

    def step(p, dt_, rot=None):
        task.set_target(target(p, rot))
        v = pink.solve_ik(config, [task, posture], dt_, solver=opts.solver, limits=limits, safety_break=False)
        v = np.asarray(v, dtype=float)
        config.integrate_inplace(v, dt_)
        return v

    n_knots = int(np.floor((horizon - t_start) * rate + 1e-9)) + 1
    ts = t_start + np.arange(n_knots) * dt
    if ts[-1] < horizon - 1e-12:
        ts = np.append(ts, horizon)
    p_path, _ = path.positions(ts)
    M0 = config.get_transform_frame_to_world(fname).copy()
    converge = q_start is None or blend <= 0
    p_first = p_path[0].copy()
    w_blend = pin.log3(M0.rotation.T @ R) if (not converge and R is not None) else None

    def targets_at(times: np.ndarray) -> tuple[np.ndarray, list | None]:
        """The frame's target positions (K, 3) at ``times`` and its rotations (``None``: ``R`` throughout)."""
        p_t, _ = path.positions(times)
        if converge:
            return p_t, None
        # blend from the frame's pose at q_start onto the path (smoothstep over `blend` s)
        x = np.clip((times - t_start) / blend, 0.0, 1.0)
        sm = (10 * x**3 - 15 * x**4 + 6 * x**5)[:, None]
        tg = p_t + (1 - sm) * (M0.translation - p_first) if blend_offset else (1 - sm) * M0.translation + sm * p_t
        rots = None
        if w_blend is not None:  # and the orientation, along the geodesic from the start's
            rots = [M0.rotation @ pin.exp3(float(sk) * w_blend) for sk in sm[:, 0]]
        return tg, rots

    if converge:
        # converge onto the path's start before t_start
        for _ in range(opts.start_iterations):
            step(p_path[0], dt)
            pe, oe = frame_errors(work, fid, [config.q], p_path[:1], R)
            if pe[0] < 0.05 * opts.position_tolerance and oe[0] < 0.05 * opts.orientation_tolerance:
                break
        else:
            if strict:
                v = np.zeros(model.nv)
                raise TaskPathError(t_start, "the start of the path is not reached from the home posture: "
                                    + _reason(work, None, config.q, v, fid, p_path[0], moving, orientation, opts, data), fname)
        targets, rotations = p_path, None
    else:
        targets, rotations = targets_at(ts)
    qs = np.empty((len(ts), work.nq))
    vs = np.zeros((len(ts), work.nv))
    qs[0] = config.q
    for k in range(len(ts) - 1):
        vs[k] = step(targets[k + 1], ts[k + 1] - ts[k], None if rotations is None else rotations[k + 1])
        qs[k + 1] = config.q
    if rotations is None:
        pe, oe = frame_errors(work, fid, qs, targets, R)
    else:
        pe, oe = frame_errors(work, fid, qs, targets, None)
        oe = np.array([np.linalg.norm(pin.log3(rotations[k].T @ _rotation(work, data, fid, qs[k]))) for k in range(len(ts))])
    smin = np.empty(len(ts))
    lost: dict[str, float] = {}
    for k in range(len(ts)):
        J = _task_jacobian(work, data, qs[k], fid, moving, orientation)
        s_ = np.linalg.svd(J, compute_uv=False)
        smin[k] = s_.min() if J.shape[1] >= J.shape[0] else 0.0
        if smin[k] < opts.singular_threshold:
            for d in lost_directions(J, opts.singular_threshold, rotation_first=orientation_weight < 1.0):
                lost.setdefault(d, float(ts[k]))
    if not strict:
        # a direction is also lost where the reduced arm cannot reach its target, singular or not (a joint limit,
        # the workspace's edge): named by the world axis of the largest residual, from the first knot beyond tolerance
        for d, when in _residual_losses(work, data, fid, qs, targets, rotations, R, orientation, ts, opts).items():
            if when < lost.get(d, np.inf):
                lost[d] = when
    if strict:
        bad = np.flatnonzero((pe > opts.position_tolerance) | (oe > opts.orientation_tolerance) | (smin < opts.singular_threshold))
        if bad.size:
            k = int(bad[0])
            why = _reason(work, None, qs[k], vs[max(k - 1, 0)], fid, targets[k], moving, orientation, opts, data)
            if oe[k] > opts.orientation_tolerance:
                why += f"; orientation {oe[k]:.4f} rad from its target"
            raise TaskPathError(ts[k], why, fname)
    # back to the full model: the fixed joints where q_start has them
    q_full = np.repeat(q_full0[None], len(ts), axis=0)
    q_full[:, q_map_a] = qs
    delta = np.repeat(pin.difference(model, home, q_full0)[None], len(ts), axis=0)
    d0 = pin.difference(model, home, q_full[0])
    delta[0] = d0
    steps = vs[:-1] * np.diff(ts)[:, None]  # unwrapped: delta_{k+1} = delta_k + v_k dt
    delta[1:, v_map_a] = d0[v_map_a] + np.cumsum(steps, axis=0)
    # the orientation of a position-first solve (orientation_weight < 1) is not tracked: its interpolation not judged
    ie, ioe, t_worst = _interpolation_errors(model, fname, home, ts, delta, targets_at, R, pe, oe,
                                             orientation and orientation_weight >= 1.0)
    return PathSolution(ts, q_full, delta, pe, oe, smin, lost, fixed, float(rate), ie, ioe), t_worst


def joint_spline(ts: np.ndarray, delta: np.ndarray):
    """Build the joint reference's C2 (not-a-knot) cubic spline through the knots' tangent offsets ``delta`` (K, nv) at ``ts``."""
    from scipy.interpolate import CubicSpline

    return CubicSpline(ts, delta, axis=0)


def _residual_losses(model, data, fid, qs, targets, rotations, R, orientation, ts, opts) -> dict[str, float]:
    """``{direction: first time}`` of the knots whose IK residual exceeds the knot tolerance: the position residual
    named by its largest world axis (x, y, z), the orientation residual ``log(R R_target^T)`` by its (rx, ry, rz)."""
    out: dict[str, float] = {}
    for k in range(len(ts)):
        pin.forwardKinematics(model, data, qs[k])
        M = pin.updateFramePlacement(model, data, fid)
        r_p = M.translation - targets[k]
        if np.linalg.norm(r_p) > opts.position_tolerance:
            out.setdefault(DIRECTIONS[int(np.argmax(np.abs(r_p)))], float(ts[k]))
        if orientation:
            Rk = rotations[k] if rotations is not None else R
            r_o = pin.log3(M.rotation @ Rk.T)  # world frame
            if np.linalg.norm(r_o) > opts.orientation_tolerance:
                out.setdefault(DIRECTIONS[3 + int(np.argmax(np.abs(r_o)))], float(ts[k]))
    return out


def _interpolation_errors(model, fname, home, ts, delta, targets_at, R, pe, oe, orientation) -> tuple[float, float, float]:
    """How far the C2 spline through the knots leaves the target between them (at the knot midpoints).

    Returns the largest position error [m] and orientation error [rad] at a midpoint beyond the larger of
    its two knots' own errors (a knot that misses the path, least squares, does not count twice), and the
    time of the worst midpoint [s]. The spline is the one :class:`~ppgeneric.task.reference.TaskReference`
    builds: ``q = integrate(home, spline(delta))``.
    """
    if len(ts) < 2:
        return 0.0, 0.0, float(ts[0])
    tm = 0.5 * (ts[:-1] + ts[1:])
    dm = joint_spline(ts, delta)(tm)
    p_m, rots = targets_at(tm)
    data = model.createData()
    fid = model.getFrameId(fname)
    pe_m = np.empty(len(tm))
    oe_m = np.zeros(len(tm))
    for k in range(len(tm)):
        pin.forwardKinematics(model, data, pin.integrate(model, home, dm[k]))
        M = pin.updateFramePlacement(model, data, fid)
        pe_m[k] = np.linalg.norm(M.translation - p_m[k])
        if orientation:
            Rk = rots[k] if rots is not None else R
            oe_m[k] = np.linalg.norm(pin.log3(Rk.T @ M.rotation))
    excess = pe_m - np.maximum(pe[:-1], pe[1:])
    excess_o = oe_m - np.maximum(oe[:-1], oe[1:])
    k = int(np.argmax(excess))
    return max(float(excess[k]), 0.0), max(float(excess_o.max()), 0.0), float(tm[k])


__all__ = ["DIRECTIONS", "IKOptions", "PathSolution", "TaskPathError", "frame_errors", "frame_id", "joint_spline", "lost_directions",
           "solve_path"]
