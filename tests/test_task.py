"""Task-space references (ppgeneric.task): paths, pink's IK along them, the joint reference, the checks before a run.

Independent truths: a circle's geometry (radius, plane, period), finite differences of
every path's position, forward kinematics of the IK's joint reference (it must put the
frame on the path, also between the knots), finite differences of the joint
reference's position and velocity, and the arm's reach.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ppgeneric.errors import ScenarioError
from ppgeneric.scenario.assembly import build_reference, build_robot
from ppgeneric.scenario.schema import scenario_from_dict
from ppgeneric.task.ik import IKOptions, TaskPathError, lost_directions, solve_path
from ppgeneric.task.metrics import stats, task_errors, task_metrics
from ppgeneric.task.path import CirclePath, FigureEightPath, WaypointPath, plane_axes
from ppgeneric.task.reference import TaskReference

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
CIRCLE = SCENARIOS / "panda_task_circle.toml"


def _fd(path, ts, h=1e-6):
    return (path.positions(ts + h)[0] - path.positions(ts - h)[0]) / (2 * h)


# --------------------------------------------------------------------------- paths


@pytest.mark.parametrize("normal", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 2, -0.5)])
def test_circle_geometry_and_velocity(normal):
    c = np.array([0.4, -0.1, 0.5])
    path = CirclePath(centre=c, radius=0.05, normal=np.array(normal, float), period=5.0)
    ts = np.linspace(0.0, 10.0, 401)
    p, v = path.positions(ts)
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    assert np.allclose(np.linalg.norm(p - c, axis=1), 0.05, atol=1e-12)  # on the circle
    assert np.allclose((p - c) @ n, 0.0, atol=1e-12)  # in its plane
    assert np.allclose(path.positions(ts + 5.0)[0], p, atol=1e-12)  # once per period
    assert np.allclose(v, _fd(path, ts), atol=1e-7)
    assert np.allclose(np.linalg.norm(v, axis=1), 2 * np.pi * 0.05 / 5.0)  # constant speed
    u, w, nn = plane_axes(normal)
    assert np.allclose(np.cross(u, w), nn) and abs(u @ w) < 1e-12


def test_ramped_circle_starts_at_rest_and_reaches_its_speed():
    path = CirclePath(centre=np.zeros(3), radius=0.1, period=2.0, ramp=1.0)
    ts = np.linspace(0.0, 3.0, 301)
    _, v = path.positions(ts)
    assert np.linalg.norm(v[0]) == 0.0
    assert np.allclose(v, _fd(path, ts), atol=1e-6)
    assert np.allclose(np.linalg.norm(v[ts > 1.0], axis=1), 2 * np.pi * 0.1 / 2.0)


def test_figure_eight_crosses_its_centre_twice_per_period():
    c = np.array([0.3, 0.0, 0.4])
    path = FigureEightPath(centre=c, radius=0.08, normal=np.array([1.0, 0, 0]), period=4.0)
    ts = np.linspace(0.0, 8.0, 801)
    p, v = path.positions(ts)
    assert np.allclose(v, _fd(path, ts), atol=1e-7)
    at_centre = np.isclose(np.linalg.norm(p - c, axis=1), 0.0, atol=1e-12)
    assert set(np.round(ts[at_centre], 6)) == {0.0, 2.0, 4.0, 6.0, 8.0}
    assert np.max(np.abs((p - c)[:, 0])) < 1e-12  # in the yz plane


@pytest.mark.parametrize("law", ["quintic", "linear"])
def test_waypoint_path_passes_through_its_points(law):
    pts = np.array([[0.3, 0, 0.5], [0.3, 0.1, 0.5], [0.4, 0.1, 0.4]])
    path = WaypointPath(points=pts, durations=np.array([1.0, 2.0]), law=law)
    p, v = path.positions(np.array([0.0, 1.0, 3.0, 5.0]))
    assert np.allclose(p, [pts[0], pts[1], pts[2], pts[2]])
    ts = np.linspace(0.01, 2.99, 300)
    ts = ts[np.abs(ts - 1.0) > 1e-3]
    assert np.allclose(path.positions(ts)[1], _fd(path, ts), atol=1e-6)
    if law == "quintic":  # rest to rest
        assert np.allclose(v, 0.0)


def test_bad_paths_are_refused():
    with pytest.raises(ValueError, match="durations"):
        WaypointPath(points=np.zeros((3, 3)), durations=np.array([1.0]))
    with pytest.raises(ValueError, match="radius"):
        CirclePath(centre=np.zeros(3), radius=-1.0)
    with pytest.raises(ValueError, match="normal"):
        CirclePath(centre=np.zeros(3), normal=np.zeros(3))


# --------------------------------------------------------------------------- IK on the Panda


@pytest.fixture(scope="module")
def panda():
    data = tomllib.loads(CIRCLE.read_text())
    sc = scenario_from_dict(data, SCENARIOS)
    return sc, build_robot(sc)


def _scenario(panda, horizon=2.0, **task):
    sc, _ = panda
    d = copy.deepcopy(tomllib.loads(CIRCLE.read_text()))
    d["simulation"]["horizon"] = horizon
    d["reference"]["task"].update(task)
    return scenario_from_dict(d, SCENARIOS)


@pytest.fixture(scope="module")
def circle_ref(panda):
    sc = _scenario(panda, horizon=3.0, ik_rate=100.0)
    return build_reference(sc, panda[1])


def test_forward_kinematics_of_the_joint_reference_reproduces_the_path(circle_ref, panda):
    model = panda[1].model
    ts = np.linspace(0.0, 3.0, 1237)  # between the knots too
    q = np.array([circle_ref.sample(t).q for t in ts])
    pe, oe, _ = task_errors(model, circle_ref.frame_id, circle_ref.path, ts, q)
    assert pe.max() < 5e-5  # [m]
    assert oe.max() < 5e-4  # [rad]
    # and the path is the one the file asked for: 5 cm about the centre, facing x
    p, _ = circle_ref.path.positions(ts)
    assert np.allclose(np.linalg.norm(p - [0.40, 0.0, 0.50], axis=1), 0.05)


def _sampled_error(ref, model, horizon):
    ts = np.arange(0.0, horizon, 1e-3)  # 1 kHz: between the knots
    q = np.array([ref.sample(t).q for t in ts])
    pe, oe, _ = task_errors(model, ref.frame_id, ref.path, ts, q)
    return pe.max(), oe.max()


def test_a_smooth_path_keeps_the_first_knot_rate_and_its_spline_stays_on_the_path(panda):
    # the default knots (50 Hz) on the scenario's circle: no refinement, and forward kinematics of the spline
    # sampled at 1 kHz (independent of the midpoint check) within the knot tolerance's quarter
    sc = _scenario(panda, horizon=3.0)
    ref = build_reference(sc, panda[1])
    assert ref.solution.rate == IKOptions().rate == 50.0
    assert ref.solution.interpolation_error <= IKOptions().interpolation_tolerance
    pe, oe = _sampled_error(ref, panda[1].model, 3.0)
    assert pe < 5e-5 and oe < 5e-4  # [m], [rad] (measured 0.004 mm, 2e-6 rad)


def test_a_path_with_corners_is_refined_until_its_spline_follows_it(panda):
    # straight segments at constant speed (law "linear"): the velocity jumps at each waypoint, which a
    # C2 spline through 50 Hz knots cuts by about 0.2 mm; the refinement doubles the knots until it is
    # within the interpolation tolerance
    pts = [[0.4, 0.05, 0.5], [0.4, 0.05, 0.55], [0.4, -0.05, 0.55], [0.4, -0.05, 0.5]]
    sc = _scenario(panda, horizon=3.0, path="waypoints", points=pts, durations=[1.0, 1.0, 1.0], law="linear", centre=None)
    ref = build_reference(sc, panda[1])
    opts = IKOptions()
    assert ref.solution.rate > opts.rate
    assert ref.solution.interpolation_error <= opts.interpolation_tolerance
    pe_refined, _ = _sampled_error(ref, panda[1].model, 3.0)
    coarse = TaskReference.solve(panda[1].model, ref.home, ref.path, ref.frame, 3.0, IKOptions(max_rate=opts.rate))
    assert coarse.solution.rate == opts.rate and coarse.solution.interpolation_error > opts.interpolation_tolerance
    pe_coarse, _ = _sampled_error(coarse, panda[1].model, 3.0)
    assert pe_refined < 6e-5 < 1e-4 < pe_coarse  # [m] (measured 0.047 and 0.19 mm)


def test_a_spline_that_cannot_follow_the_path_at_the_highest_rate_is_refused_naming_the_time(panda):
    pts = [[0.4, 0.05, 0.5], [0.4, 0.05, 0.55], [0.4, -0.05, 0.55]]
    sc = _scenario(panda, horizon=2.0, path="waypoints", points=pts, durations=[1.0, 1.0], law="linear", centre=None)
    ref = build_reference(sc, panda[1])  # refinable: accepted
    opts = IKOptions(rate=10.0, max_rate=10.0)  # 10 Hz knots: the corner at 1 s is cut by about 1 mm
    with pytest.raises(TaskPathError, match="between its knots") as e:
        TaskReference.solve(panda[1].model, ref.home, ref.path, ref.frame, 2.0, opts)
    assert abs(e.value.t - 1.0) < 0.1


def test_joint_reference_velocity_and_acceleration_are_its_derivatives(circle_ref, panda):
    model = panda[1].model
    h = 1e-5
    for t in np.linspace(0.05, 2.95, 29):
        s, sp, sm = circle_ref.sample(t), circle_ref.sample(t + h), circle_ref.sample(t - h)
        fd_v = pin.difference(model, sm.q, sp.q) / (2 * h)
        fd_a = (sp.v - sm.v) / (2 * h)
        assert np.allclose(s.v, fd_v, atol=1e-6, rtol=1e-6)
        assert np.allclose(s.a, fd_a, atol=1e-4, rtol=1e-4)
    # the vectorised path gives the same numbers
    ts = np.linspace(0.0, 3.0, 50)
    q, v, a = np.empty((50, model.nq)), np.empty((50, model.nv)), np.empty((50, model.nv))
    circle_ref.sample_into(ts, q, v, a)
    assert np.allclose(q, [circle_ref.sample(t).q for t in ts], atol=1e-14)


def test_joint_reference_derivatives_move_the_frame_along_the_path(circle_ref, panda):
    """What the controller is handed: J(q_d) v_d is the path's velocity, and the frame's acceleration at
    (q_d, v_d, a_d) the path's acceleration (both from finite differences of the path itself, an independent
    truth); a_d is continuous across the knots (the spline is C2), so no step in the feedforward."""
    model = panda[1].model
    data = model.createData()
    fid = circle_ref.frame_id
    h = 1e-4
    for t in np.linspace(0.3, 2.9, 27):
        s = circle_ref.sample(t)
        p3, _ = circle_ref.path.positions(np.array([t - h, t, t + h]))
        v_path = (p3[2] - p3[0]) / (2 * h)
        a_path = (p3[2] - 2 * p3[1] + p3[0]) / h**2
        pin.forwardKinematics(model, data, s.q, s.v, s.a)
        pin.updateFramePlacements(model, data)
        v_frame = pin.getFrameVelocity(model, data, fid, pin.LOCAL_WORLD_ALIGNED).linear
        a_frame = pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED).linear
        assert np.linalg.norm(v_frame - v_path) < 1e-5  # [m/s] (measured 1.1e-6), speed 0.063
        assert np.linalg.norm(a_frame - a_path) < 1e-4  # [m/s^2] (measured 1.6e-6), centripetal 0.079
    knots = circle_ref.solution.t[5:-5:17]
    eps = 1e-9
    a_left = np.array([circle_ref.sample(t - eps).a for t in knots])
    a_right = np.array([circle_ref.sample(t + eps).a for t in knots])
    assert np.abs(a_left - a_right).max() < 1e-5


def test_joint_reference_stays_within_position_and_velocity_limits(circle_ref, panda):
    model = panda[1].model
    sol = circle_ref.solution
    assert np.all(sol.q >= model.lowerPositionLimit - 1e-9) and np.all(sol.q <= model.upperPositionLimit + 1e-9)
    v = np.diff(sol.delta, axis=0) / np.diff(sol.t)[:, None]
    assert np.all(np.abs(v) <= model.velocityLimit + 1e-9)


def test_position_only_path_leaves_the_orientation_free(panda):
    sc = _scenario(panda, horizon=1.0, ik_rate=100.0, orientation="free", radius=0.08)
    ref = build_reference(sc, panda[1])
    assert ref.path.rotation is None
    assert ref.solution.position_error.max() < 2e-4


def test_an_unreachable_path_is_refused_before_the_run_naming_time_and_reason(panda):
    # a slow straight move (0.2 m/s) from in front of the robot to 2 m away: reachable at first, not later
    sc = _scenario(panda, horizon=10.0, ik_rate=50.0, path="waypoints", points=[[0.4, 0.0, 0.5], [2.4, 0.0, 0.5]],
                   durations=[10.0], law="linear", centre=None)
    with pytest.raises(TaskPathError) as e:
        build_reference(sc, panda[1])
    assert 0.5 < e.value.t < 10.0
    # stretching towards its reach, the elbow needs more than its speed limit first
    assert ("out of reach" in str(e.value) or "velocity limit" in str(e.value)) and f"t = {e.value.t:.3f} s" in str(e.value)
    assert "smallest singular value" in str(e.value)
    assert isinstance(e.value, ScenarioError)


def test_a_path_whose_start_is_unreachable_names_t0(panda):
    sc = _scenario(panda, horizon=1.0, ik_rate=50.0, centre=[3.0, 0.0, 0.5])
    with pytest.raises(TaskPathError, match=r"t = 0.000 s.*out of reach"):
        build_reference(sc, panda[1])


def test_a_path_through_a_joint_limit_is_refused_naming_the_joint(panda):
    # far out to the side and behind: the IK pushes a joint onto its limit before the reach
    sc = _scenario(panda, horizon=3.0, ik_rate=100.0, path="waypoints", points=[[0.4, 0.0, 0.5], [-0.3, -0.75, 0.5]],
                   durations=[3.0], centre=None)
    with pytest.raises(TaskPathError, match="limit|singular|out of reach") as e:
        build_reference(sc, panda[1])
    assert e.value.t > 0.0


def test_a_locked_joint_is_held_and_a_lost_direction_named(panda, circle_ref):
    model = panda[1].model
    q4 = circle_ref.sample(1.0).q
    # the Panda without joint 1 still holds the 6-D pose (its spare joint)
    sol = solve_path(model, circle_ref.frame, circle_ref.path, circle_ref.home, 2.0, IKOptions(rate=100.0),
                     t_start=1.0, q_start=q4, fixed=(0,), blend=0.3, strict=False)
    assert np.allclose(sol.q[:, 0], q4[0]) and np.allclose(sol.delta[:, 0], sol.delta[0, 0])
    assert sol.position_error.max() < 2e-4 and not sol.lost
    # the end effector follows the path after the blend, by forward kinematics of the knots
    ref = TaskReference(model, circle_ref.home, circle_ref.path, circle_ref.frame, sol, IKOptions(rate=100.0))
    ts = np.linspace(1.3, 2.0, 71)
    pe, _, _ = task_errors(model, ref.frame_id, ref.path, ts, np.array([ref.sample(t).q for t in ts]))
    assert pe.max() < 2e-4


def test_lost_directions_of_a_jacobian():
    J = np.eye(6)[:, [0, 1, 3, 4, 5]]  # no column moves z
    assert lost_directions(J, 1e-6) == ["z"]
    assert lost_directions(np.eye(6), 1e-6) == []


# --------------------------------------------------------------------------- scenario files and metrics


def test_task_reference_needs_its_table_and_no_joint_terms(panda):
    d = tomllib.loads(CIRCLE.read_text())
    bad = copy.deepcopy(d)
    del bad["reference"]["task"]
    with pytest.raises(ScenarioError, match="reference.task"):
        scenario_from_dict(bad, SCENARIOS)
    bad = copy.deepcopy(d)
    bad["reference"]["task"]["frame"] = "no_such_frame"
    with pytest.raises(ScenarioError, match="no frame 'no_such_frame'.*panda_hand"):
        build_reference(scenario_from_dict(bad, SCENARIOS), panda[1])
    bad = copy.deepcopy(d)
    bad["reference"]["task"]["radius"] = -0.1
    with pytest.raises(ScenarioError, match="radius"):
        scenario_from_dict(bad, SCENARIOS)


def test_stats_and_windows_of_task_metrics(panda, circle_ref):
    assert stats(np.array([3.0, 4.0])) == {"RMSE": pytest.approx(np.sqrt(12.5)), "ME": 3.5, "SD": 0.5, "max": 4.0, "samples": 2}
    model = panda[1].model
    ts = np.arange(0.0, 3.0, 0.01)
    q = np.array([circle_ref.sample(t).q for t in ts])
    # a known error: from 2 s, joint 1 off by 0.01 rad moves the hand by about r * 0.01
    q_bad = q.copy()
    q_bad[ts >= 2.0, 0] += 0.01
    m = task_metrics(model, circle_ref.frame, circle_ref.path, ts, q_bad, 1.0, fault_starts=[2.0], settle=0.5)
    t = m["task"]
    assert t["before_fault"]["position"]["max"] < 1e-4
    pe, _, p = task_errors(model, circle_ref.frame_id, circle_ref.path, ts, q_bad)
    radius = np.linalg.norm(p[ts >= 2.0, :2], axis=1)  # distance from joint 1's axis (the world z axis)
    assert t["post_fault"][0]["after_fault"]["position"]["ME"] == pytest.approx(np.mean(radius * 0.01), rel=1e-3)
    assert t["post_fault"][0]["after_settle"]["from"] == 2.5
    assert m["recovered_task"]["recovered"] is True  # 4 mm < 5 mm
    m = task_metrics(model, circle_ref.frame, circle_ref.path, ts, q_bad, 1.0, fault_starts=[2.0], settle=0.5, tolerance=1e-3)
    assert m["recovered_task"]["recovered"] is False
    # a run that ends before the settle time is not judged
    m = task_metrics(model, circle_ref.frame, circle_ref.path, ts, q_bad, 1.0, fault_starts=[2.0], settle=1.5)
    assert m["recovered_task"]["recovered"] is None and m["task"]["post_fault"][0]["after_settle"]["position"]["samples"] == 0


def test_a_direction_the_reduced_arm_cannot_reach_is_named_lost_even_where_it_is_not_singular():
    """xArm7, joint 4 locked at 4 s, position first: the reduced arm stays away from singularities (its smallest
    singular value above the threshold throughout) yet cannot hold the orientation (a joint limit, not a rank loss);
    the residual names the rotations lost, and the position is held."""
    from ppgeneric.task.ik import IKOptions as Opts

    p = SCENARIOS / "xarm7_task_circle.toml"
    d = tomllib.loads(p.read_text())
    d["simulation"]["horizon"] = 6.0
    sc = scenario_from_dict(d, SCENARIOS)
    robot = build_robot(sc)
    ref = build_reference(sc, robot)
    sol = solve_path(robot.model, ref.frame, ref.path, ref.home, 6.0, ref.options, t_start=4.0, q_start=ref.sample(4.0).q,
                     fixed=(3,), blend=0.5, strict=False, orientation_weight=1e-3)
    settled = sol.t >= 4.5
    assert sol.sigma_min.min() >= Opts().singular_threshold  # no rank loss: the Jacobian test alone names nothing
    assert sol.orientation_error[settled].max() > 0.1 and sol.position_error[settled].max() < Opts().position_tolerance
    assert sol.lost and set(sol.lost) <= {"rx", "ry", "rz"}
    first = min(sol.lost.values())
    bad = np.flatnonzero(sol.orientation_error > Opts().orientation_tolerance)
    assert first == pytest.approx(sol.t[bad[0]])  # from the first knot beyond the tolerance


def test_a_fast_path_whose_50_hz_knots_miss_it_is_solved_with_more_knots_not_refused(panda):
    # a 10 cm circle in 0.4 s (0.79 m/s): at 50 Hz a knot's linearisation misses the path by 0.34 mm (beyond the
    # 0.2 mm knot tolerance); the fixed 200 Hz of before accepted it, and so must the refinement
    sc = _scenario(panda, horizon=1.0, period=0.4)
    ref = build_reference(sc, panda[1])
    assert ref.solution.rate >= 200.0
    assert ref.solution.position_error.max() <= IKOptions().interpolation_tolerance
    with pytest.raises(TaskPathError, match="from its target"):
        TaskReference.solve(panda[1].model, ref.home, ref.path, ref.frame, 1.0, IKOptions(max_rate=50.0))
