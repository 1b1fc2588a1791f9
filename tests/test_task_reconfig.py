"""``task_reconfig`` and its labelled ORACLE: the IK solved again without a lost joint, from the moment it is lost.

Short Panda runs of panda_task_circle_jammed.toml with another joint jammed early. The ORACLE
(told the fault) must reconfigure at the fault's start with that joint held, and name no lost
direction where the reduced arm still holds the pose (joint 3), one where it cannot (joint 4);
the diagnoser-driven variant reconfigures only on its diagnoser's declarations.
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import tomllib

from ppgeneric.api import run
from ppgeneric.scenario.schema import scenario_from_dict

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
JAMMED = SCENARIOS / "panda_task_circle_jammed.toml"


def _scenario(joint: str, controller: str, start: float = 0.5, horizon: float = 1.2, **options):
    d = copy.deepcopy(tomllib.loads(JAMMED.read_text()))
    d["simulation"]["horizon"] = horizon
    d["faults"] = [{"joint": joint, "mode": "jammed", "start": start}]
    d["controller"] = {"kind": controller, **options}
    return scenario_from_dict(d, SCENARIOS)


ROTATIONS = {"rx", "ry", "rz"}


@pytest.mark.parametrize("joint, priority, lost", [
    ("panda_joint3", None, set()),            # nothing lost: the default and "pose" are one solve
    ("panda_joint4", "pose", {"x"}),          # alike weights: a position direction is given up
    ("panda_joint4", None, ROTATIONS),        # the default, position first: a rotation is given up, the position held
])
def test_the_oracle_reconfigures_at_the_fault_and_names_lost_directions(joint, priority, lost):
    options = {} if priority is None else {"lost_priority": priority}
    r = run(_scenario(joint, "task_reconfig_oracle", **options), plots=False, html=False)
    rep = r.metrics["controller_report"]["task_reconfiguration"]
    assert rep["oracle"] is True
    assert rep["lost_priority"] == (priority or "position")
    (event,) = rep["events"]
    assert event["t"] == pytest.approx(0.5, abs=1e-9) and event["fixed"] == [joint]
    if lost is ROTATIONS:
        assert event["lost_directions"] and set(event["lost_directions"]) <= ROTATIONS
    else:
        assert set(event["lost_directions"]) >= lost and (lost or not event["lost_directions"])
    if not lost or lost is ROTATIONS:  # the reduced arm's IK keeps the frame's position on the path after the blend
        assert event["ik_position_error_max_m"] < 2e-4
    assert set(r.metrics["task"]["lost_directions"]) == set(rep["lost_directions"])
    assert r.metrics["task"]["post_fault"][0]["fault_start"] == 0.5


def test_without_a_declaration_the_wrapper_changes_nothing():
    plain = run(_scenario("panda_joint3", "rl_ppftc_fdi", start=0.9, horizon=0.6), plots=False, html=False)
    wrapped = run(_scenario("panda_joint3", "task_reconfig", start=0.9, horizon=0.6), plots=False, html=False)
    assert wrapped.metrics["controller_report"]["task_reconfiguration"]["events"] == []
    assert (wrapped.result.q == plain.result.q).all()


def test_on_a_joint_space_reference_the_wrapper_is_the_inner_controller():
    d = tomllib.loads((SCENARIOS / "panda_wrist_stuck.toml").read_text())
    d["simulation"]["horizon"] = 0.2
    d["faults"] = [{"joint": "panda_joint6", "mode": "stuck", "start": 0.1}]
    runs = {}
    for kind in ("rl_ppftc_fdi", "task_reconfig_oracle"):
        d["controller"] = {"kind": kind}
        runs[kind] = run(scenario_from_dict(copy.deepcopy(d), SCENARIOS), plots=False, html=False)
    rep = runs["task_reconfig_oracle"].metrics["controller_report"]["task_reconfiguration"]
    assert rep["task_reference"] is False and rep["events"] == []
    assert (runs["task_reconfig_oracle"].result.q == runs["rl_ppftc_fdi"].result.q).all()


# --------------------------------------------------------------------------- a free dead joint: fixed or passive


def _circle_reference(horizon: float, orientation: str = "hold"):
    from ppgeneric.scenario.assembly import build_reference, build_robot

    d = copy.deepcopy(tomllib.loads((SCENARIOS / "panda_task_circle.toml").read_text()))
    d["simulation"]["horizon"] = horizon
    d["reference"]["task"].update(ik_rate=100.0, orientation=orientation)
    sc = scenario_from_dict(d, SCENARIOS)
    robot = build_robot(sc)
    return robot, build_reference(sc, robot)


def test_passive_compensation_cancels_the_first_order_motion_of_the_frame():
    import numpy as np
    import pinocchio as pin

    from ppgeneric.controllers.task_reconfig import passive_compensation

    robot, ref = _circle_reference(1.0)
    model, data, fid = robot.model, robot.model.createData(), ref.frame_id
    q = ref.sample(0.7).q
    P = np.zeros(model.nv, dtype=bool)
    P[2] = True  # panda_joint3 passive: the spare joint's self-motion covers it
    mov = ~P

    def frame(q_):
        pin.framesForwardKinematics(model, data, q_)
        return data.oMf[fid].copy()

    J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
    M0 = frame(q)
    for dq in (0.01, 0.03):
        moved = q.copy()
        moved[P] += dq
        corrected = moved.copy()
        corrected[mov] += passive_compensation(J, mov, P, np.array([dq]))
        raw, fixed = frame(moved), frame(corrected)
        e_raw = np.linalg.norm(raw.translation - M0.translation)
        e_fix = np.linalg.norm(fixed.translation - M0.translation)
        r_fix = np.linalg.norm(pin.log3(M0.rotation.T @ fixed.rotation))
        assert e_raw > 1e-3 * dq / 0.01  # the passive joint alone moves the hand (> 1 mm per 0.01 rad)
        assert e_fix < 0.05 * e_raw and r_fix < 0.05 * np.linalg.norm(pin.log3(M0.rotation.T @ raw.rotation))


def test_a_passive_joint_drifting_past_the_linearisation_is_followed_and_the_frame_stays_on_the_path():
    """The wrapper alone (ORACLE, a stub inner controller): panda_joint3 dead and free from 0.2 s drifts at
    0.25 rad/s while the other joints follow exactly what the wrapper hands on. Passive: the frame stays on
    the circle (re-solved each 0.1 rad of drift); fixed: the drift moves the frame off it.
    """
    import numpy as np

    from ppgeneric.controllers.controller import Controller
    from ppgeneric.controllers.task_reconfig import TaskReconfigured
    from ppgeneric.dynamics import State
    from ppgeneric.task.metrics import task_errors

    class Follow(Controller):
        def compute(self, t, state, ref):
            self.last = ref
            return np.zeros(self.n)

    robot, ref = _circle_reference(1.2)
    errors = {}
    for mode in ("fixed", "passive"):
        inner = Follow(robot)
        w = TaskReconfigured(inner, ref, 1.2, blend=0.05, told=[(2, 0.2)], dead_joint=mode, told_passive=(2,))
        s0 = ref.sample(0.0)
        w.reset(0.0, State(s0.q, s0.v), 1e-3)
        q, ts, qs = s0.q.copy(), np.arange(0.0, 1.2, 2e-3), []
        q_p = None
        for t in ts:
            v = np.zeros(robot.nv)
            if t >= 0.2:
                q_p = q[2] if q_p is None else q_p + 0.25 * 2e-3
                q[2], v[2] = q_p, 0.25
            w.compute(float(t), State(q.copy(), v), ref.sample(float(t)))
            q = inner.last.q.copy()  # the other joints are where the wrapper asks
            if q_p is not None:
                q[2] = q_p
            qs.append(q.copy())
        pe, _, _ = task_errors(robot.model, ref.frame_id, ref.path, ts, np.array(qs))
        errors[mode] = pe[ts >= 0.4].max()
        events = w.report()["task_reconfiguration"]["events"]
        if mode == "passive":
            assert [e["why"] for e in events][:1] == ["declaration"]
            assert sum(e["why"] == "passive drift" for e in events) >= 1  # 0.2 rad of drift: re-solved past 0.1 rad
        else:
            assert len(events) == 1
    assert errors["fixed"] > 5e-3  # 0.25 rad of drift moves the hand centimetres
    assert errors["passive"] < 1e-4  # [m] (measured 0.013 mm)


def test_position_first_holds_the_position_where_a_direction_is_lost_and_names_a_rotation():
    """UR5, elbow locked at 1 s (6 joints, a 6-D task: one direction lost). Alike weights give up position
    (tens of mm); the position-first weight holds it within the IK's tolerance and gives up a rotation.
    """
    import numpy as np

    from ppgeneric.controllers.task_reconfig import POSITION_FIRST_WEIGHT
    from ppgeneric.scenario.assembly import build_reference, build_robot
    from ppgeneric.task.ik import solve_path

    d = copy.deepcopy(tomllib.loads((SCENARIOS / "ur5_task_circle.toml").read_text()))
    d["simulation"]["horizon"] = 2.5
    sc = scenario_from_dict(d, SCENARIOS)
    robot = build_robot(sc)
    ref = build_reference(sc, robot)
    k = int(np.searchsorted(ref.solution.t, 1.0))
    out = {}
    for w in (1.0, POSITION_FIRST_WEIGHT):
        red = solve_path(ref.model, ref.frame, ref.path, ref.home, 2.5, ref.options, t_start=1.0, q_start=ref.solution.q[k],
                         fixed=(2,), blend=1e-3, strict=False, orientation_weight=w)
        m = red.t >= 1.5
        out[w] = (red.position_error[m].max(), red.orientation_error[m].max(), red.lost)
    assert out[1.0][0] > 5e-3 and set(out[1.0][2]) <= {"x", "y", "z", "rx", "ry", "rz"} and out[1.0][2]
    pe, oe, lost = out[POSITION_FIRST_WEIGHT]
    assert pe < 2e-4  # the position held within the IK's tolerance
    assert oe > 0.01  # a rotation given up instead
    assert lost and set(lost) <= {"rx", "ry", "rz"}


def test_clip_to_limits_moves_only_the_moving_joints_past_a_limit_back_onto_it():
    import numpy as np

    from ppgeneric.controllers.task_reconfig import clip_to_limits

    robot, _ = _circle_reference(0.2)
    model = robot.model
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    q = 0.5 * (lo + hi)
    q[0], q[3], q[5] = lo[0] - 20.0, hi[3] + 0.3, hi[5] + 0.3  # joints 1 and 4 past a limit and moving; joint 6 past one, held
    moving = np.ones(model.nv, dtype=bool)
    moving[5] = False
    out, clipped = clip_to_limits(model, q, moving)
    assert out[0] == lo[0] and out[3] == hi[3] and out[5] == q[5]
    assert clipped.tolist() == [True, False, False, True, False, False, False]
    assert np.array_equal(np.delete(out, [0, 3]), np.delete(q, [0, 3]))


def test_a_re_solve_that_fails_is_recorded_and_the_run_goes_on_with_the_reference_it_had(monkeypatch):
    """A passive joint re-solved past its drift: the IK raising (pink's NoSolutionFound, here forced at every
    re-solve after the first) must not end the run; the event says so and the wrapper keeps the last reference."""
    import numpy as np

    import ppgeneric.task.ik as ik
    from ppgeneric.controllers.controller import Controller
    from ppgeneric.controllers.task_reconfig import TaskReconfigured
    from ppgeneric.dynamics import State

    real = ik.solve_path
    calls = []

    def flaky(*a, **k):
        calls.append(k.get("t_start"))
        if len(calls) > 1:
            raise RuntimeError("QP solver did not find a solution to the differential IK problem")
        return real(*a, **k)

    monkeypatch.setattr(ik, "solve_path", flaky)

    class Follow(Controller):
        def compute(self, t, state, ref):
            self.last = ref
            return np.zeros(self.n)

    robot, ref = _circle_reference(1.0)
    inner = Follow(robot)
    w = TaskReconfigured(inner, ref, 1.0, blend=0.05, told=[(2, 0.2)], dead_joint="passive", told_passive=(2,))
    s0 = ref.sample(0.0)
    w.reset(0.0, State(s0.q, s0.v), 1e-3)
    q = s0.q.copy()
    for t in np.arange(0.0, 1.0, 2e-3):
        v = np.zeros(robot.nv)
        if t >= 0.2:
            q[2] += 0.5 * 2e-3
            v[2] = 0.5
        w.compute(float(t), State(q.copy(), v), ref.sample(float(t)))
        assert np.all(np.isfinite(inner.last.q))
        q = np.where(np.arange(robot.nv) == 2, q, inner.last.q)
    events = w.report()["task_reconfiguration"]["events"]
    assert events[0]["why"] == "declaration" and "failed" not in events[0]
    failed = [e for e in events if e.get("failed")]
    assert failed and all(e["why"] == "passive drift" and "QP solver" in e["failed"] for e in failed)
    assert all(e["kept"] == "the previous reference" for e in failed)
    # at most one attempt per blend time, not one per step
    times = [e["t"] for e in events]
    assert np.all(np.diff(times) >= 0.05 - 1e-9)
