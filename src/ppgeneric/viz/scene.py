"""The robot scene in one meshcat visualiser: the robot, a ghost at the reference, faulty links in red.

The robot's *visual* geometry (``robot.visual_model``) is drawn by
Pinocchio's meshcat converters (:mod:`ppgeneric.viz.geometry`), placed by
Pinocchio (``pin.forwardKinematics`` and ``pin.updateGeometryPlacements``),
one meshcat node per geometry object. Both the static page
(:mod:`ppgeneric.viz.static`) and the live viewer (:mod:`ppgeneric.viz.live`)
draw this scene.

Fault colouring. Meshcat animations can only drive node properties (a Collada
mesh keeps its own, possibly several, materials, so a colour track cannot be
bound reliably); what they *can* animate is ``visible``. So every link moved by
a faulty joint gets a red copy of its geometry beside the normal one, and a
``visible`` track swaps the two exactly at the samples where the joint's
``fault_mode`` becomes non-zero (and back if the fault ends). The link(s) of a
joint are the geometry objects whose ``parentJoint`` is that joint of
``robot.model`` (the reduced model, once joints are locked).

Scene layout (meshcat paths)::

    /meshcat/ppgeneric/robot/<geometry>          transform (animated)
    /meshcat/ppgeneric/robot/<geometry>/visual   the geometry, its own colour
    /meshcat/ppgeneric/robot/<geometry>/fault    red copy (links of faulty joints only)
    /meshcat/ppgeneric/ghost/<geometry>          transparent copy placed at q_ref
"""

from __future__ import annotations

import warnings
from typing import Iterable

import numpy as np
import pinocchio as pin

from .geometry import Shapes, pinocchio_meshcat

#: Root of everything ppgeneric draws, under meshcat's ``/meshcat``.
ROOT = "ppgeneric"
#: Colour of a link whose joint is faulty (rgb in [0, 1]).
FAULT_COLOR = (0.9, 0.05, 0.05)
#: Colour and opacity of the reference ghost.
GHOST_COLOR = (0.25, 0.85, 0.35)
GHOST_OPACITY = 0.3
#: Background gradient (top, bottom): light grey, so link colours stand out (Pinocchio's "gray" preset).
BACKGROUND = ((0.98, 0.98, 0.98), (0.8, 0.8, 0.8))


def _meshcat():
    """meshcat, imported without the DeprecationWarning its server module triggers in pyzmq >= 17."""
    pinocchio_meshcat()
    import meshcat
    import meshcat.animation  # noqa: F401

    return meshcat


# ---------------------------------------------------------------------------
# Nodes, links of joints, frames, camera
# ---------------------------------------------------------------------------


def _node_names(visual: pin.GeometryModel) -> list[str]:
    """One meshcat-safe, unique node name per geometry object."""
    names: list[str] = []
    for i, obj in enumerate(visual.geometryObjects):
        name = (obj.name or f"geometry_{i}").replace("/", "_").replace("<", "_").replace(">", "_")
        while name in names:
            name = f"{name}_{i}"
        names.append(name)
    return names


def _joint_links(robot) -> dict[int, list[int]]:
    """Geometry indices per joint id of ``robot.model`` (the links each joint moves directly)."""
    out: dict[int, list[int]] = {}
    for i, obj in enumerate(robot.visual_model.geometryObjects):
        out.setdefault(int(obj.parentJoint), []).append(i)
    return out


def _active_joints(robot, fault_mode: np.ndarray) -> np.ndarray:
    """(K, njoints) True where any tangent coordinate of the joint has a non-zero fault mode."""
    model = robot.model
    active = np.zeros((fault_mode.shape[0], model.njoints), dtype=bool)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        active[:, j] = np.any(fault_mode[:, jm.idx_v : jm.idx_v + jm.nv] != 0, axis=1)
    return active


def _frame_indices(t: np.ndarray, fps: float) -> np.ndarray:
    """Sample indices nearest to ``t0, t0 + 1/fps, ...``, always ending with the last sample."""
    n = int(np.floor((t[-1] - t[0]) * fps + 1e-9))
    targets = t[0] + np.arange(n + 1) / fps
    hi = np.clip(np.searchsorted(t, targets), 0, len(t) - 1)
    lo = np.clip(hi - 1, 0, len(t) - 1)
    idx = np.where(np.abs(t[lo] - targets) <= np.abs(t[hi] - targets), lo, hi)
    return np.unique(np.append(idx, len(t) - 1))


def _corners(robot, placements: Iterable[list[np.ndarray]], drawn: Iterable[int]) -> np.ndarray:
    """World corners of the local bounding box of every drawn geometry, over the given placements."""
    objects = robot.visual_model.geometryObjects
    boxes = {}
    for i in drawn:
        g = objects[i].geometry
        try:
            g.computeLocalAABB()
            lo, hi = np.asarray(g.aabb_local.min_), np.asarray(g.aabb_local.max_)
        except Exception:  # geometry without a bounding box: use its origin
            lo = hi = np.zeros(3)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            lo = hi = np.zeros(3)
        boxes[i] = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    pts = [(frame[i] @ box.T).T[:, :3] for frame in placements for i, box in boxes.items()]
    return np.concatenate(pts) if pts else np.zeros((1, 3))


#: Colours of the task drawing: target path, the frame's trace before and after the fault (0xRRGGBB).
TASK_PATH_COLOUR, TRACE_COLOUR, TRACE_FAULT_COLOUR = 0x00B050, 0x1F5FD0, 0xE02020


def draw_task(vis, path_points: np.ndarray, trace: np.ndarray | None = None, trace_t: np.ndarray | None = None,
              fault_time: float | None = None) -> np.ndarray:
    """Draw a task: the target path (green line) and the frame's actual trace (blue, red from ``fault_time`` [s]).

    Points are world positions [m] (P, 3) and (K, 3); ``trace_t`` (K,) the trace's times [s]. The
    lines hang under ppgeneric's root node, so they move with the robot when the camera re-centres
    the scene. Returns the points drawn (for framing the camera).
    """
    _meshcat()
    import meshcat.geometry as mg

    path_points = np.asarray(path_points, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(path_points)):
        raise ValueError("the task path to draw has non-finite points")
    # drawn over the robot (no depth test): a tool frame's path often runs inside the tool's own mesh;
    # the path as dots 4 mm wide (WebGL draws every line 1 pixel wide), the trace as a line
    class Dots(mg.PointsMaterial):
        def lower(self, object_data):
            return {**super().lower(object_data), "vertexColors": 0, "depthTest": False}

    vis[ROOT + "/task/path"].set_object(mg.Points(mg.PointsGeometry(path_points.T.astype(np.float32)),
                                                  Dots(size=0.006, color=TASK_PATH_COLOUR)))
    drawn = [path_points]
    if trace is not None:
        trace = np.asarray(trace, dtype=float).reshape(-1, 3)
        keep = np.all(np.isfinite(trace), axis=1)
        trace = trace[keep]
        tt = None if trace_t is None else np.asarray(trace_t, dtype=float)[keep]
        after = np.zeros(len(trace), dtype=bool) if fault_time is None or tt is None else tt >= fault_time
        parts = {"trace": (~after, TRACE_COLOUR), "trace_after_fault": (after, TRACE_FAULT_COLOUR)}
        for name, (mask, colour) in parts.items():
            idx = np.flatnonzero(mask)
            if name == "trace_after_fault" and idx.size and idx[0] > 0:
                idx = np.concatenate([[idx[0] - 1], idx])  # joined to the trace before it
            if idx.size >= 2:
                vis[ROOT + "/task/" + name].set_object(mg.Line(mg.PointsGeometry(trace[idx].T.astype(np.float32)),
                                                                mg.LineBasicMaterial(color=colour, linewidth=3, depthTest=False)))
        drawn.append(trace)
    return np.vstack(drawn)


def _set_camera(vis, points: np.ndarray) -> None:
    """Frame the points' bounding box with meshcat's default camera, seen from the front-right.

    meshcat 0.3's orbit controls always look at the world origin (the camera
    target cannot be moved), so the scene is re-centred instead: ppgeneric's
    nodes, the grid and the axes are shifted together by minus the box's
    centre, which keeps the robot on its grid.
    """
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    radius = max(float(np.max(np.linalg.norm(points - centre, axis=1))), 0.2)
    direction = np.array([0.9, -2.0, 1.0])
    offset = direction / np.linalg.norm(direction) * 1.1 * radius / np.sin(np.radians(75.0) / 2)
    shift = np.eye(4)
    shift[:3, 3] = -centre
    for node in (ROOT, "/Grid", "/Axes"):
        vis[node].set_transform(shift)
    # the camera lives in a y-up frame: world (x, y, z) is (x, z, -y) there
    vis["/Cameras/default/rotated/<object>"].set_property(
        "position", [float(offset[0]), float(offset[2]), float(-offset[1])]
    )


class _Scene:
    """ppgeneric's nodes in one meshcat visualiser: robot, ghost, red copies.

    ``live``: whether Python also sets visibility outside animations (the live
    viewer). A static export must not: three.js' animation mixer only writes a
    property when the track's value *changes*, so a static ``visible`` applied
    after the mixer's first write would win for good (and meshcat's static
    page runs its commands in no guaranteed order).
    """

    def __init__(self, vis, robot, live: bool) -> None:
        self.vis = vis
        self.robot = robot
        self.live = live
        self.names = _node_names(robot.visual_model)
        self.objects = list(robot.visual_model.geometryObjects)
        self.links = _joint_links(robot)
        # Pinocchio's viewer on the same meshcat visualiser: its converters, data and background
        self.pin = pinocchio_meshcat().MeshcatVisualizer(robot.model, None, robot.visual_model)
        self.pin.initViewer(viewer=vis)
        self.shapes = Shapes(robot, self.pin)
        self.drawn: list[int] = []
        self.ghost_drawn: list[int] = []
        self.fault_drawn: set[int] = set()
        self.red: set[int] = set()
        self.ghost_visible: bool | None = None

    def place(self, q: np.ndarray) -> list[np.ndarray]:
        """World placement (4x4) of every geometry object at configuration ``q``, by Pinocchio."""
        p = self.pin
        pin.forwardKinematics(p.model, p.data, np.asarray(q, dtype=float))
        pin.updateGeometryPlacements(p.model, p.data, p.visual_model, p.visual_data)
        return [m.homogeneous.copy() for m in p.visual_data.oMg]

    def set_background(self) -> None:
        self.pin.setBackgroundColor(col_top=list(BACKGROUND[0]), col_bot=list(BACKGROUND[1]))

    def robot_node(self, i: int, child: str = ""):
        path = f"{ROOT}/robot/{self.names[i]}"
        return self.vis[f"{path}/{child}" if child else path]

    def ghost_node(self, i: int):
        return self.vis[f"{ROOT}/ghost/{self.names[i]}"]

    def draw_robot(self) -> None:
        for i, obj in enumerate(self.objects):
            if self.shapes.refused(obj):
                continue  # warned, naming the file
            try:
                ok = self.shapes.set_normal(self.robot_node(i, "visual"), obj, i)
            except OSError as e:
                warnings.warn(f"geometry {obj.name!r}: mesh {obj.meshPath!r} not readable ({e}); skipped")
                ok = False
            if ok:
                self.drawn.append(i)
            else:
                warnings.warn(
                    f"geometry {obj.name!r} ({type(obj.geometry).__name__}) cannot be drawn; skipped"
                )
        if not self.objects:
            warnings.warn("the robot has no visual geometry; nothing to draw")

    def draw_ghost(self) -> None:
        """Transparent copies of the geometry that moves (fixed-base links would only overlap)."""
        for i in self.drawn:
            if self.objects[i].parentJoint == 0:
                continue
            if self.shapes.set_plain(self.ghost_node(i), self.objects[i], i, GHOST_COLOR, GHOST_OPACITY):
                self.ghost_drawn.append(i)

    def draw_fault_copy(self, i: int) -> None:
        if i in self.fault_drawn or i not in self.drawn:
            return
        node = self.robot_node(i, "fault")
        if self.shapes.set_plain(node, self.objects[i], i, FAULT_COLOR, 1.0):
            if self.live:
                node.set_property("visible", False)
            self.fault_drawn.add(i)

    def geometries_of(self, joint_ids: Iterable[int]) -> list[int]:
        return [i for j in joint_ids for i in self.links.get(int(j), []) if i in self.drawn]

    # --- live updates -------------------------------------------------------
    def set_pose(self, q: np.ndarray, ghost: bool = False) -> None:
        placements = self.place(q)
        for i in self.ghost_drawn if ghost else self.drawn:
            (self.ghost_node(i) if ghost else self.robot_node(i)).set_transform(placements[i])

    def set_ghost_visible(self, visible: bool) -> None:
        if self.ghost_drawn and visible != self.ghost_visible:
            self.vis[f"{ROOT}/ghost"].set_property("visible", bool(visible))
            self.ghost_visible = visible

    def set_red(self, geometries: Iterable[int]) -> None:
        red = set(geometries)
        for i in red - self.red:
            self.draw_fault_copy(i)
        for i in red ^ self.red:
            if i in self.fault_drawn:
                on = i in red
                self.robot_node(i, "fault").set_property("visible", on)
                self.robot_node(i, "visual").set_property("visible", not on)
        self.red = red

    # --- animation ------------------------------------------------------------
    def animation(
        self,
        t: np.ndarray,
        q: np.ndarray,
        q_ref: np.ndarray | None,
        fault_mode: np.ndarray | None,
        fps: float,
    ):
        """Build the meshcat Animation of a run: key times in frames of ``1/fps`` s from ``t[0]``."""
        from meshcat.animation import Animation

        anim = Animation(default_framerate=fps)
        for k in _frame_indices(t, fps):
            frame = float((t[k] - t[0]) * fps)
            with anim.at_frame(self.vis, frame) as f:
                placements = self.place(q[k])
                for i in self.drawn:
                    _key_transform(f[f"{ROOT}/robot/{self.names[i]}"], placements[i])
                if q_ref is not None and self.ghost_drawn:
                    ghost = self.place(q_ref[k])
                    for i in self.ghost_drawn:
                        _key_transform(f[f"{ROOT}/ghost/{self.names[i]}"], ghost[i])
        if fault_mode is not None:
            active = _active_joints(self.robot, fault_mode)
            for j in range(1, active.shape[1]):
                if not active[:, j].any():
                    continue
                changes = np.concatenate([[0], np.flatnonzero(active[1:, j] != active[:-1, j]) + 1])
                for i in self.geometries_of([j]):
                    self.draw_fault_copy(i)
                    if i not in self.fault_drawn:
                        continue
                    for k in changes:
                        on = bool(active[k, j])
                        with anim.at_frame(self.vis, float((t[k] - t[0]) * fps)) as f:
                            f[f"{ROOT}/robot/{self.names[i]}/fault"].set_property("visible", "boolean", on)
                            f[f"{ROOT}/robot/{self.names[i]}/visual"].set_property(
                                "visible", "boolean", not on
                            )
        return anim


def _key_transform(frame, placement: np.ndarray) -> None:
    """``frame.set_transform(placement)``, with the quaternion by Pinocchio (meshcat's own solves an eigenproblem per key).

    The quaternion may be meshcat's negated: the same rotation, and three.js interpolates keys along the shorter arc.
    """
    clip = frame.get_clip()
    x, y, z, w = pin.Quaternion(placement[:3, :3]).coeffs()
    clip.set_property(frame.current_frame, "position", "vector3", [float(c) for c in placement[:3, 3]])
    clip.set_property(frame.current_frame, "quaternion", "quaternion", [float(x), float(y), float(z), float(w)])


def _check_run(robot, t, q, q_ref, fault_mode, fps):
    """Validate a run's arrays; truncate them before the first non-finite configuration."""
    t = np.asarray(t, dtype=float).reshape(-1)
    q = np.asarray(q, dtype=float)
    K, nq, nv = len(t), robot.model.nq, robot.model.nv
    if K == 0:
        raise ValueError("t is empty: nothing to show")
    if q.shape != (K, nq):
        raise ValueError(f"q must have shape (K, nq) = ({K}, {nq}) to match t and the robot, got {q.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ValueError("t must be finite and non-decreasing [s]")
    if q_ref is not None:
        q_ref = np.asarray(q_ref, dtype=float)
        if q_ref.shape != (K, nq):
            raise ValueError(f"q_ref must have shape ({K}, {nq}) like q, got {q_ref.shape}")
    if fault_mode is not None:
        fault_mode = np.asarray(fault_mode)
        if fault_mode.shape != (K, nv):
            raise ValueError(f"fault_mode must have shape (K, nv) = ({K}, {nv}), got {fault_mode.shape}")
    if not fps > 0:
        raise ValueError(f"fps must be > 0 [1/s], got {fps}")
    bad = ~np.all(np.isfinite(q), axis=1)
    if q_ref is not None:
        bad |= ~np.all(np.isfinite(q_ref), axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        if k == 0:
            raise ValueError("q (or q_ref) is not finite at the first sample: nothing to show")
        warnings.warn(f"q is not finite from t = {t[k]:.4f} s (sample {k}); showing the run up to there")
        t, q = t[:k], q[:k]
        q_ref = None if q_ref is None else q_ref[:k]
        fault_mode = None if fault_mode is None else fault_mode[:k]
    return t, q, q_ref, fault_mode


__all__ = ["BACKGROUND", "FAULT_COLOR", "GHOST_COLOR", "GHOST_OPACITY", "ROOT"]
