"""Reconfiguration for a task-space reference: the IK solved again without a joint the diagnoser declares dead.

``task_reconfig`` wraps the recommended controller (``rl_ppftc_fdi``: RL-PPFTC +
diagnosis + accommodation) of a scenario whose reference is a task-space path
(``[reference] kind = "task"``). While every joint is healthy the inner
controller tracks the scenario's joint reference (the IK of the path,
computed before the run) unchanged. When the inner controller's own
diagnoser declares a joint dead (the same declaration that swaps its
dynamics to the partitioned one), this wrapper solves pink's IK again from
that moment to the end of the run with that joint held at its measured
position (a locked joint, or a dead one resting where it is), blending over
``blend`` seconds from where the reference was onto the path, and hands the
inner controller that joint reference instead.

If the reduced arm cannot hold every task direction (a 6-joint arm that
loses a joint; a singular reduced arm), the IK tracks the path in the
least-squares sense within the joint limits, and the report names the lost
directions and from when (``controller_report.task_reconfiguration``).

A free dead joint (a TLOE joint the diagnoser declares dead but not locked, e.g. an
outage: it moves under gravity and the arm's reaction) is held fixed by default
(``dead_joint = "fixed"``: the IK assumes it stays where it was measured at the
declaration). ``dead_joint = "passive"`` treats it as a passive, measured joint
instead: at every control step the passive joint is put at its measured position in
the reference and the moving joints are corrected so that the frame stays where the
IK's reference puts it (two Gauss-Newton steps ``dq_O = -J_O^+ e`` on the frame's
error, the first being ``-J_O^+ J_P dq_P`` for the drift ``dq_P`` from the value the
IK assumed; velocities ``dv_O = -J_O^+ J_P v_P``; ``J`` the task Jacobian, least
squares), and the IK is solved again with the passive joint at its measured
position whenever the drift exceeds ``replan_drift`` [rad] (so that the posture
task and the joint limits act on the actual configuration), at most once per
``blend`` seconds (a joint swinging faster is followed by the compensation alone).
A locked joint (a jam, or a dead joint the diagnoser finds resting on a stop)
is always held fixed.

Where the reduced arm loses a direction, ``lost_priority = "position"`` (the default)
solves the reconfiguration again with the orientation weighted
:data:`POSITION_FIRST_WEIGHT` of the position, so that the position is held where the
reduced arm can reach it and a rotation is the direction given up (the report then
names each lost direction by its rotational part): a tool path is a path of positions
first. ``lost_priority = "pose"`` keeps the least-squares IK's weighting of position and
orientation alike, which gives up some of each: measured on the UR5, Panda and xArm7 jam
sweeps (docs/task_space.md), alike weights left the hand 9-64 mm off the path where
position first kept it within 2 mm; where no direction is lost the two are the same
solve.

``task_reconfig_oracle`` is the labelled ORACLE: told the faults (copied from
the scenario), it reconfigures at each total-loss fault's start instead of
waiting for the diagnoser; it bounds what the diagnosis could achieve.

Solving the remaining path takes a moment once per declaration (about 0.25 s
of CPU for 4 s of path at 50 knots/s); it is done inside the control step,
as an offline replan would be on a real arm. The moving joints start the re-solve
inside their position limits, and a passive joint's compensation never pushes a
joint past one. A re-solve that fails (pink finds no feasible step) is recorded
in the report (``events[].failed``) and the run goes on with the reference it had.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import pinocchio as pin
from pydantic import Field

from ..dynamics import State
from ..fault_modes import PASSIVE, TOTAL_LOSS
from ..model import Robot
from ..reference import RefSample
from .controller import Controller

#: Seconds over which the new reference moves from the old one onto the path.
DEFAULT_BLEND = 0.5
#: Orientation weight (against the position's 1) of a reconfiguration that puts the position first.
POSITION_FIRST_WEIGHT = 1e-3
#: Drift [rad] of a passive joint from the value the IK assumed before the IK is solved again.
DEFAULT_REPLAN_DRIFT = 0.1


def passive_compensation(J: np.ndarray, moving: np.ndarray, passive: np.ndarray, x_p: np.ndarray) -> np.ndarray:
    """The moving joints' change ``-J_O^+ J_P x_P`` that cancels, to first order, the frame's motion when the passive
    joints move by ``x_p`` (a displacement or a velocity): least squares in the task rows of ``J`` (``rcond`` 1e-6)."""
    rhs = J[:, passive] @ x_p
    return -np.linalg.lstsq(J[:, moving], rhs, rcond=1e-6)[0]


def limited_coordinates(model: pin.Model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(v index, q index, lower, upper)`` of the one-coordinate joints with finite position limits (made once per model)."""
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    rows = [(jm.idx_v, jm.idx_q) for jm in list(model.joints)[1:]
            if jm.nq == 1 and jm.nv == 1 and np.isfinite(lo[jm.idx_q]) and np.isfinite(hi[jm.idx_q])]
    iv = np.array([r[0] for r in rows], dtype=int)
    iq = np.array([r[1] for r in rows], dtype=int)
    return iv, iq, np.array(lo[iq], dtype=float), np.array(hi[iq], dtype=float)


def clip_to_limits(model: pin.Model, q: np.ndarray, moving: np.ndarray, limited=None) -> tuple[np.ndarray, np.ndarray]:
    """``q`` with the moving one-coordinate joints (tangent mask ``moving``) clipped into their finite position limits,
    and the tangent mask of the joints that were clipped: an IK started from a configuration past a limit has no
    feasible step (pink's configuration limit), and a reference past a limit is one the arm cannot follow.
    ``limited``: :func:`limited_coordinates` of ``model``, if the caller keeps it."""
    iv, iq, lo, hi = limited_coordinates(model) if limited is None else limited
    q = np.array(q, dtype=float)
    clipped = np.zeros(model.nv, dtype=bool)
    m = np.asarray(moving, dtype=bool)[iv]
    x = np.minimum(np.maximum(q[iq], lo), hi)
    changed = m & (x != q[iq])
    q[iq[changed]] = x[changed]
    clipped[iv[changed]] = True
    return q, clipped


class TaskReconfigured(Controller):
    """A controller whose joint reference is re-solved by the IK when a joint is declared dead.

    Args:
        inner: the controller to wrap; its ``diagnoser.estimate().dead`` is read after every step
            (an :class:`~ppgeneric.controllers.accommodated.Accommodated` controller).
        task: the scenario's :class:`~ppgeneric.task.reference.TaskReference`; ``None`` (a joint-space
            reference): nothing to re-solve, the inner controller runs unchanged.
        horizon: end of the run [s] (the new IK is solved up to it).
        blend: [s] from the old reference onto the path after a reconfiguration.
        told: (ORACLE only) ``[(joint index, start [s])]`` of the total-loss faults.
        name: report name.
        dead_joint: ``"fixed"`` (a dead joint held where it was measured) or ``"passive"`` (a free dead
            joint measured and compensated by the other joints; module docstring).
        replan_drift: [rad] (passive) drift after which the IK is solved again.
        told_passive: (ORACLE only) joint indices of the told faults that leave the joint free (not locked).
    """

    def __init__(self, inner: Controller, task: Any, horizon: float, blend: float = DEFAULT_BLEND,
                 told: list[tuple[int, float]] | None = None, name: str = "task_reconfig",
                 dead_joint: str = "fixed", replan_drift: float = DEFAULT_REPLAN_DRIFT,
                 told_passive: tuple[int, ...] = (), lost_priority: str = "position") -> None:
        super().__init__(inner.robot, inner.torque_limit)
        if not blend > 0:
            raise ValueError(f"blend must be > 0 s, got {blend}")
        if dead_joint not in ("fixed", "passive"):
            raise ValueError(f"dead_joint must be 'fixed' or 'passive', got {dead_joint!r}")
        if not replan_drift > 0:
            raise ValueError(f"replan_drift must be > 0 rad, got {replan_drift}")
        if lost_priority not in ("pose", "position"):
            raise ValueError(f"lost_priority must be 'pose' or 'position', got {lost_priority!r}")
        self.lost_priority = lost_priority
        self.dead_joint = dead_joint
        self.replan_drift = float(replan_drift)
        self.told_passive = tuple(int(i) for i in told_passive)
        self.inner = inner
        self.task = task
        self.horizon = float(horizon)
        self.blend = float(blend)
        self.told = None if told is None else sorted(told, key=lambda x: x[1])
        self.name = name
        self.display = name
        self._fixed = np.zeros(self.n, dtype=bool)
        self._passive = np.zeros(self.n, dtype=bool)
        self._assumed = np.zeros(self.n)
        self._ref = None
        self._events: list[dict] = []
        self._data = None
        self._last_solve = -np.inf
        self._limited = None if task is None else limited_coordinates(task.model)

    @property
    def oracle(self) -> bool:
        return self.told is not None

    def reset(self, t0: float, state: State, dt: float) -> None:
        super().reset(t0, state, dt)
        self.inner.reset(t0, state, dt)
        self._fixed = np.zeros(self.n, dtype=bool)
        self._passive = np.zeros(self.n, dtype=bool)
        self._assumed = np.zeros(self.n)
        self._ref = None
        self._events = []
        self._last_solve = -np.inf

    def _free(self, t: float) -> np.ndarray:
        """Declared dead joints that are not locked (what ``dead_joint = "passive"`` treats as passive)."""
        free = np.zeros(self.n, dtype=bool)
        if self.dead_joint != "passive":
            return free
        if self.told is not None:
            for j, start in self.told:
                if j in self.told_passive and t >= start - 1e-12:
                    free[j] = True
            return free
        diag = getattr(self.inner, "diagnoser", None)
        if diag is None:
            return free
        dead = np.asarray(diag.estimate().dead, dtype=bool)
        locked = getattr(diag, "locked", None)
        return dead & ~np.asarray(locked, dtype=bool) if locked is not None else dead

    def _declared(self, t: float) -> np.ndarray:
        if self.told is not None:
            dead = np.zeros(self.n, dtype=bool)
            for j, start in self.told:
                if t >= start - 1e-12:
                    dead[j] = True
            return dead
        diag = getattr(self.inner, "diagnoser", None)
        if diag is None:
            return self._fixed
        est = diag.estimate()
        dead = np.asarray(est.dead, dtype=bool)
        locked = getattr(est, "locked", None)  # a diagnoser that also declares locked (jammed) joints
        return dead | np.asarray(locked, dtype=bool) if locked is not None else dead

    def _reconfigure(self, t: float, state: State, ref: RefSample, fixed: np.ndarray, why: str = "declaration") -> None:
        from ..task.ik import solve_path
        from ..task.reference import TaskReference

        task = self.task
        model = task.model
        # start where the reference is, the fixed joints where they are measured
        d_ref = pin.difference(model, task.home, ref.q)
        d_meas = pin.difference(model, task.home, state.q)
        d0 = np.where(fixed, d_meas, d_ref)
        # the moving joints start inside their limits (a reference pushed past one has no feasible IK step)
        q_start, _ = clip_to_limits(model, pin.integrate(model, task.home, d0), ~fixed, self._limited)
        d0 = np.where(fixed, d0, pin.difference(model, task.home, q_start))
        idx = tuple(int(i) for i in np.flatnonzero(fixed))
        end = max(self.horizon, t + 2.0 / task.options.rate)
        try:
            sol = solve_path(model, task.frame, task.path, task.home, end, task.options, t_start=t, q_start=q_start, fixed=idx,
                             blend=self.blend, strict=False, blend_offset=why == "passive drift")
            if sol.lost and self.lost_priority == "position" and task.path.has_orientation:
                # solved again with the position first: the lost directions are then named by their rotations
                sol = solve_path(model, task.frame, task.path, task.home, end, task.options, t_start=t, q_start=q_start,
                                 fixed=idx, blend=self.blend, strict=False, blend_offset=why == "passive drift",
                                 orientation_weight=POSITION_FIRST_WEIGHT)
        except Exception as e:  # noqa: BLE001 - a re-solve that fails is recorded, and the run goes on with the reference it had
            sol = None
            failure = f"{type(e).__name__}: {e}"
        self._last_solve = float(t)
        names = self.robot.joint_names
        event = {"t": float(t), "why": why, "passive": [names[i] for i in np.flatnonzero(self._passive)],
                 "fixed": [names[i] for i in idx], "fixed_at": [float(d0[i]) for i in idx],
                 "source": "ORACLE (told the fault)" if self.oracle else "diagnoser"}
        if sol is None:
            self._assumed = np.where(fixed, d_meas, self._assumed)  # the next attempt only after another replan_drift
            self._events.append({**event, "failed": failure, "lost_directions": {},
                                 "kept": "the previous reference" if self._ref is not None else "the scenario's reference"})
            return
        sol.delta[:] = sol.delta - sol.delta[0] + d0  # unwrapped offsets from the start's
        self._ref = TaskReference(model, task.home, task.path, task.frame, sol, task.options)
        self._assumed = d0.copy()
        settled = sol.t >= t + self.blend
        self._events.append({
            **event,
            "lost_directions": dict(sol.lost),
            "ik_rate_hz": float(sol.rate),
            "ik_interpolation_error_m": float(sol.interpolation_error),
            "ik_position_error_max_m": float(np.max(sol.position_error[settled])) if settled.any() else float("nan"),
            "ik_orientation_error_max_rad": float(np.max(sol.orientation_error[settled])) if settled.any() else float("nan"),
        })

    def compute(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        dead = self._declared(t) if self.task is not None else self._fixed  # a joint-space reference: nothing to re-solve
        if np.any(dead & ~self._fixed):
            self._fixed = self._fixed | dead
            self._passive = self._fixed & self._free(t)
            self._reconfigure(t, state, ref if self._ref is None else self._ref.sample(t), self._fixed)
        elif self._passive.any():
            self._passive &= self._free(t)  # a passive joint the diagnoser now finds locked (on its stop) is held fixed
        if self._ref is not None:
            ref = self._ref.sample(t)
            if self._passive.any():
                ref = self._compensate(t, state, ref)
        self.inner.telemetry_row = self.telemetry_row
        return self.inner.compute(t, state, ref)

    def _compensate(self, t: float, state: State, ref: RefSample) -> RefSample:
        """The reference corrected for the passive joints' measured drift (module docstring); the IK again past ``replan_drift``."""
        P = self._passive
        d_meas = pin.difference(self.task.model, self.task.home, state.q)
        corrected = self._corrected(ref, state, d_meas)
        if np.max(np.abs(d_meas[P] - self._assumed[P])) > self.replan_drift and t >= self._last_solve + self.blend - 1e-12:
            # solve again from the corrected reference (on the path), the passive joints where they are measured;
            # at most once per blend time (a re-solve blends over `blend` s: a swinging joint re-solved more often
            # would never let a blend finish, and costs a solve per step); in between, the compensation follows it
            self._reconfigure(t, state, corrected, self._fixed, why="passive drift")
            corrected = self._corrected(self._ref.sample(t), state, d_meas)
        return corrected

    def _corrected(self, ref: RefSample, state: State, d_meas: np.ndarray, iterations: int = 2) -> RefSample:
        """``ref`` with the passive joints at their measured position and the moving joints moved so that the frame is
        where ``ref`` puts it: Gauss-Newton steps ``dq_O = -J_O^+ e`` on the frame's error ``e`` (the first is
        :func:`passive_compensation` of the drift, to first order); velocities ``v_O += -J_O^+ J_P v_P``."""
        task = self.task
        model = task.model
        if self._data is None:
            self._data = model.createData()
        data, fid = self._data, task.frame_id
        P, mov = self._passive, ~self._fixed
        rows = 6 if task.path.has_orientation else 3
        pin.framesForwardKinematics(model, data, ref.q)
        target = data.oMf[fid].copy()
        d = pin.difference(model, task.home, ref.q)
        d[P] = d_meas[P]
        q_c = pin.integrate(model, task.home, d)
        for _ in range(iterations):
            pin.framesForwardKinematics(model, data, q_c)
            M = data.oMf[fid]
            err = np.concatenate([M.translation - target.translation, pin.log3(M.rotation @ target.rotation.T)])[:rows]
            J = pin.computeFrameJacobian(model, data, q_c, fid, pin.LOCAL_WORLD_ALIGNED)[:rows]
            d[mov] -= np.linalg.lstsq(J[:, mov], err, rcond=1e-6)[0]
            q_c = pin.integrate(model, task.home, d)
        q_c, clipped = clip_to_limits(model, q_c, mov, self._limited)  # where the compensation would push a joint past its limit
        J = pin.computeFrameJacobian(model, data, q_c, fid, pin.LOCAL_WORLD_ALIGNED)[:rows]
        v = np.array(ref.v, dtype=float)
        v[P] = state.v[P]
        v[mov] += passive_compensation(J, mov, P, state.v[P])
        v[clipped] = 0.0
        return RefSample(q_c, v, ref.a)

    # telemetry and report: the inner controller's, plus the reconfigurations
    def telemetry(self) -> dict[str, np.ndarray]:
        return self.inner.telemetry()

    def telemetry_layout(self):
        return self.inner.telemetry_layout()

    def bind_telemetry(self, buffers) -> None:
        self.inner.bind_telemetry(buffers)

    def set_effectiveness(self, xi_hat: np.ndarray) -> None:
        self.inner.set_effectiveness(xi_hat)

    def report(self) -> dict:
        out = dict(self.inner.report())
        lost: dict[str, float] = {}
        for e in self._events:
            for d, when in e["lost_directions"].items():
                lost.setdefault(d, when)
        out["task_reconfiguration"] = {"oracle": self.oracle, "blend_s": self.blend, "dead_joint": self.dead_joint,
                                       "lost_priority": self.lost_priority,
                                       "events": list(self._events),
                                       "lost_directions": lost, "task_reference": self.task is not None}
        return out


def _register() -> None:
    from . import registry as reg
    from .accommodated import ORACLE_LABEL

    class TaskReconfigParams(dict.__getitem__(reg.REGISTRY, "rl_ppftc_fdi").params):  # type: ignore[misc]
        """The recommended controller's parameters plus the reconfiguration's ``blend`` [s]."""

        blend: float = Field(default=DEFAULT_BLEND, gt=0, le=10.0)
        dead_joint: Literal["fixed", "passive"] = Field(
            default="fixed", description="a free dead joint: held fixed where measured, or passive (measured, compensated)")
        replan_drift: float = Field(default=DEFAULT_REPLAN_DRIFT, gt=0, le=3.2,
                                    description="[rad] drift of a passive joint before the IK is solved again")
        lost_priority: Literal["pose", "position"] = Field(
            default="position", description="where a direction is lost: the position first (a rotation given up), or position and orientation alike")

    class TaskReconfigOracleParams(TaskReconfigParams):
        """As ``task_reconfig``, told the faults (``"scenario"``: copied from the scenario's ``[[faults]]``)."""

        faults: list[dict] | Literal["scenario"] = "scenario"

    def _inner(robot: Robot, p: Any, ctx: dict) -> Controller:
        spec = reg.REGISTRY["rl_ppftc_fdi"]
        keep = set(spec.params.model_fields)
        return spec.factory(robot, spec.params.model_validate(p.model_dump(include=keep)), ctx)

    def task_reconfig(robot: Robot, p: TaskReconfigParams, ctx: dict) -> Controller:
        return TaskReconfigured(_inner(robot, p, ctx), ctx.get("task"), ctx.get("horizon", np.inf), p.blend,
                                dead_joint=p.dead_joint, replan_drift=p.replan_drift, lost_priority=p.lost_priority)

    def task_reconfig_oracle(robot: Robot, p: TaskReconfigOracleParams, ctx: dict) -> Controller:
        if p.faults == "scenario":
            raise ValueError("task_reconfig_oracle: faults = 'scenario' but the scenario builder did not copy the scenario's faults")
        names = robot.joint_names
        told = [(names.index(f["joint"]), float(f["start"])) for f in p.faults if f["mode"] in TOTAL_LOSS]
        told_passive = tuple(names.index(f["joint"]) for f in p.faults if f["mode"] in PASSIVE)
        return TaskReconfigured(_inner(robot, p, ctx), ctx.get("task"), ctx.get("horizon", np.inf), p.blend, told=told,
                                name="task_reconfig_oracle", dead_joint=p.dead_joint, replan_drift=p.replan_drift,
                                told_passive=told_passive, lost_priority=p.lost_priority)

    reg.register("task_reconfig", TaskReconfigParams, task_reconfig,
                 "RL-PPFTC + diagnosis + accommodation, the task-space IK solved again without a joint declared dead",
                 display="RL-PPFTC+FDI+task reconfiguration")
    reg.register("task_reconfig_oracle", TaskReconfigOracleParams, task_reconfig_oracle,
                 f"task_reconfig, {ORACLE_LABEL}: reconfigures at the fault's start", display="task reconfiguration ORACLE")


_register()

__all__ = ["DEFAULT_BLEND", "DEFAULT_REPLAN_DRIFT", "POSITION_FIRST_WEIGHT", "TaskReconfigured", "clip_to_limits", "limited_coordinates",
           "passive_compensation"]
