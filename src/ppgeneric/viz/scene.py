"""Meshcat visualisation: a static HTML animation of a run, a live viewer, and replays.

Three entry points, all drawing the robot's *visual* geometry
(``robot.visual_model``) placed by Pinocchio (``pin.forwardKinematics`` and
``pin.updateGeometryPlacements``), one meshcat node per geometry object:

- :func:`export_static_html` writes one self-contained HTML file (meshcat's own
  ``Visualizer.set_animation`` and ``static_html()``) that opens offline: the
  meshes are embedded, the run is a meshcat animation (play / pause / time
  slider in the page's "Open Controls" panel), the reference ``q_ref`` is a
  transparent green ghost, and faults are shown in red.
- :class:`ViewerSession` (or :func:`live_viewer`) is a live viewer in the
  browser, with :meth:`ViewerSession.display` to call during a run.
- :func:`replay` plays a recorded run in a live viewer at ``speed`` x real time
  and loads the same run as a meshcat animation for the browser's slider.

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

import logging
import os
import subprocess
import sys
import tempfile
import time
import warnings
import weakref
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pinocchio as pin

from ..errors import VisualizerError
from ..storage import atomic_path

log = logging.getLogger(__name__)

#: Root of everything ppgeneric draws, under meshcat's ``/meshcat``.
ROOT = "ppgeneric"
#: Colour of a link whose joint is faulty (rgb in [0, 1]).
FAULT_COLOR = (0.9, 0.05, 0.05)
#: Colour and opacity of the reference ghost.
GHOST_COLOR = (0.25, 0.85, 0.35)
GHOST_OPACITY = 0.3
#: Background gradient (top, bottom): light grey, so link colours stand out.
BACKGROUND = ((0.98, 0.98, 0.98), (0.8, 0.8, 0.8))
#: Default seconds to wait for a meshcat server to start or answer.
DEFAULT_TIMEOUT = 10.0

_MESH_SUFFIXES = (".dae", ".stl", ".obj")
# three.js cylinders and cones have their axis along y; coal's along z.
_Y_TO_Z = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------
# Geometry: pinocchio / coal objects -> meshcat objects
# ---------------------------------------------------------------------------


def _meshcat():
    """meshcat, imported without the DeprecationWarning its server module triggers in pyzmq >= 17."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        import meshcat.animation
        import meshcat.geometry
        import meshcat.servers.zmqserver  # noqa: F401
    return meshcat


def _mg():
    return _meshcat().geometry


def _hex(rgb: Sequence[float]) -> int:
    r, g, b = (int(round(255 * float(np.clip(c, 0.0, 1.0)))) for c in rgb[:3])
    return (r << 16) | (g << 8) | b


def _material(rgba: Sequence[float], opacity: float | None = None, ghost: bool = False):
    mg = _mg()
    alpha = float(rgba[3]) if opacity is None and len(rgba) > 3 else (1.0 if opacity is None else opacity)
    extra = {"depthWrite": False} if ghost else {}
    return mg.MeshPhongMaterial(color=_hex(rgba), opacity=alpha, transparent=alpha < 1.0, **extra)


def _column_major(matrix: np.ndarray) -> list[float]:
    """Flatten a 4x4 matrix column-major, as three.js' ``Matrix4.fromArray`` reads it."""
    return [float(x) for x in np.asarray(matrix, dtype=float).T.flatten()]


def _with_matrix(geometry, matrix: np.ndarray):
    """Give a meshcat geometry an intrinsic transform (sent column-major to three.js)."""
    m = np.asarray(matrix, dtype=float).T.copy()  # meshcat flattens row-major; three.js reads columns
    geometry.intrinsic_transform = lambda: m
    return geometry


class _MeshFileObject:
    """A ``set_object`` command for a mesh file that keeps the file's own materials.

    meshcat-python only has ``_meshfile_geometry`` (geometry without its
    materials); the viewer also understands ``_meshfile_object``, which is
    what Collada files need to keep their colours (as Pinocchio does).
    """

    def __init__(self, path: Path, data: str, fmt: str, scale: np.ndarray, resources: dict[str, str]):
        import uuid

        self.path = path
        self.data = data
        self.format = fmt
        self.scale = np.asarray(scale, dtype=float)
        self.resources = resources
        self.uuid = str(uuid.uuid1())

    def lower(self) -> dict:
        return {
            "type": "set_object",
            "path": self.path.lower(),
            "object": {
                "metadata": {"version": 4.5, "type": "Object"},
                "geometries": [],
                "materials": [],
                "object": {
                    "uuid": self.uuid,
                    "type": "_meshfile_object",
                    "format": self.format,
                    "data": self.data,
                    "resources": self.resources,
                    "matrix": _column_major(np.diag(np.append(self.scale, 1.0))),
                },
            },
        }


def _dae_textures(dae_path: Path, text: str) -> dict[str, str]:
    """Images a Collada file refers to, as data URLs keyed by the name the file uses."""
    import base64
    import re

    out: dict[str, str] = {}
    lib = re.search(r"<library_images>(.*?)</library_images>", text, re.S)
    if not lib:
        return out
    for name in re.findall(r"<init_from>\s*([^<\s]+)\s*</init_from>", lib.group(1)):
        image = Path(name) if Path(name).is_absolute() else dae_path.parent / name
        if image.is_file():
            mime = "image/jpeg" if image.suffix.lower() in (".jpg", ".jpeg") else "image/png"
            out[name] = f"data:{mime};base64,{base64.b64encode(image.read_bytes()).decode()}"
    return out


def _triangles(geometry) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices (already scaled by Pinocchio) and faces of a coal BVH model or convex."""
    import coal

    if isinstance(geometry, coal.BVHModelBase):
        if geometry.num_tris == 0:
            return None
        faces = [geometry.tri_indices(k) for k in range(geometry.num_tris)]
        vertices = geometry.vertices()
    elif isinstance(geometry, coal.ConvexBase):
        faces = [geometry.polygons(k) for k in range(geometry.num_polygons)]
        vertices = geometry.points()
    else:
        return None
    f = np.array([[tri[0], tri[1], tri[2]] for tri in faces], dtype=np.uint32)
    return np.asarray(vertices, dtype=np.float32), f


def _capsule(length: float, radius: float, n_lon: int = 24, n_cap: int = 6):
    """Triangle mesh of a capsule along z (total height ``length + 2 radius``)."""
    mg = _mg()
    lat = np.concatenate([np.linspace(-np.pi / 2, 0.0, n_cap + 1), np.linspace(0.0, np.pi / 2, n_cap + 1)])
    offset = np.concatenate([np.full(n_cap + 1, -length / 2), np.full(n_cap + 1, length / 2)])
    lon = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    th, ph = np.meshgrid(lat, lon, indexing="ij")
    v = np.stack(
        [
            radius * np.cos(th) * np.cos(ph),
            radius * np.cos(th) * np.sin(ph),
            radius * np.sin(th) + offset[:, None],
        ],
        axis=-1,
    ).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(len(lat) - 1), np.arange(n_lon), indexing="ij")
    a, b = i * n_lon + j, i * n_lon + (j + 1) % n_lon
    c, d = a + n_lon, b + n_lon
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return mg.TriangularMeshGeometry(v, faces)


def _primitive(geometry):
    """Return the meshcat geometry of a coal primitive, or ``None`` if it is not one we draw."""
    import coal

    mg = _mg()
    if isinstance(geometry, coal.Box):
        return mg.Box([float(x) for x in 2.0 * np.asarray(geometry.halfSide)])
    if isinstance(geometry, coal.Sphere):
        return mg.Sphere(float(geometry.radius))
    if isinstance(geometry, coal.Capsule):
        return _capsule(2.0 * float(geometry.halfLength), float(geometry.radius))
    if isinstance(geometry, coal.Cylinder):
        return _with_matrix(mg.Cylinder(2.0 * float(geometry.halfLength), float(geometry.radius)), _Y_TO_Z)
    if isinstance(geometry, coal.Cone):
        cone = mg.Cylinder(
            2.0 * float(geometry.halfLength), radiusTop=0.0, radiusBottom=float(geometry.radius)
        )
        return _with_matrix(cone, _Y_TO_Z)
    if isinstance(geometry, coal.Ellipsoid):
        return mg.Ellipsoid([float(x) for x in geometry.radii])
    return None


def _mesh_file(obj: pin.GeometryObject) -> Path | None:
    path = Path(obj.meshPath) if obj.meshPath else None
    if path is not None and path.suffix.lower() in _MESH_SUFFIXES and path.is_file():
        return path
    return None


class _GeometryCache:
    """Meshcat objects for the geometry objects of one robot, built once each."""

    def __init__(self) -> None:
        self._tri: dict[int, object] = {}

    def plain(self, obj: pin.GeometryObject, index: int):
        """Geometry without its own materials (for the ghost and the red copy)."""
        shape = _primitive(obj.geometry)
        if shape is not None:
            return shape
        if index not in self._tri:
            tri = _triangles(obj.geometry)
            if tri is not None:
                self._tri[index] = _mg().TriangularMeshGeometry(*tri)
            else:
                mesh = _mesh_file(obj)
                self._tri[index] = self._file_geometry(mesh, obj.meshScale) if mesh else None
        return self._tri[index]

    @staticmethod
    def _file_geometry(mesh: Path, scale: np.ndarray):
        mg = _mg()
        suffix = mesh.suffix.lower()
        if suffix == ".stl":
            geom = mg.StlMeshGeometry.from_file(str(mesh))
        elif suffix == ".obj":
            geom = mg.ObjMeshGeometry.from_file(str(mesh))
        else:
            geom = mg.DaeMeshGeometry.from_file(str(mesh))
        return _with_matrix(geom, np.diag(np.append(np.asarray(scale, dtype=float), 1.0)))

    def set_normal(self, node, obj: pin.GeometryObject, index: int) -> bool:
        """Draw the geometry with its URDF colour (or a Collada file's own materials) at ``node``."""
        mg = _mg()
        mesh = _mesh_file(obj)
        color = np.asarray(obj.meshColor, dtype=float)
        if mesh is not None and mesh.suffix.lower() == ".dae" and not obj.overrideMaterial:
            text = mesh.read_text(errors="replace")
            node.window.send(
                _MeshFileObject(node.path, text, "dae", obj.meshScale, _dae_textures(mesh, text))
            )
            return True
        if mesh is not None and _primitive(obj.geometry) is None:
            node.set_object(mg.Mesh(self._file_geometry(mesh, obj.meshScale), _material(color)))
            return True
        geom = self.plain(obj, index)
        if geom is None:
            return False
        node.set_object(mg.Mesh(geom, _material(color)))
        return True

    def set_plain(
        self, node, obj: pin.GeometryObject, index: int, rgb: Sequence[float], opacity: float
    ) -> bool:
        geom = self.plain(obj, index)
        if geom is None:
            return False
        node.set_object(_mg().Mesh(geom, _material(rgb, opacity, ghost=opacity < 1.0)))
        return True


# ---------------------------------------------------------------------------
# Placements, frames, camera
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


class _Placer:
    """World placements of every geometry object, via Pinocchio."""

    def __init__(self, robot) -> None:
        self.model = robot.model
        self.visual = robot.visual_model
        self.data = self.model.createData()
        self.gdata = pin.GeometryData(self.visual)

    def __call__(self, q: np.ndarray) -> list[np.ndarray]:
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        pin.updateGeometryPlacements(self.model, self.data, self.visual, self.gdata)
        return [m.homogeneous.copy() for m in self.gdata.oMg]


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


def _corners(robot, placements: Iterable[list[np.ndarray]]) -> np.ndarray:
    """World corners of every geometry's local bounding box, over the given placements."""
    boxes = []
    for obj in robot.visual_model.geometryObjects:
        g = obj.geometry
        try:
            g.computeLocalAABB()
            lo, hi = np.asarray(g.aabb_local.min_), np.asarray(g.aabb_local.max_)
        except Exception:  # geometry without a bounding box: use its origin
            lo = hi = np.zeros(3)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            lo = hi = np.zeros(3)
        boxes.append(
            np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        )
    pts = [(T @ box.T).T[:, :3] for frame in placements for T, box in zip(frame, boxes)]
    return np.concatenate(pts) if pts else np.zeros((1, 3))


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


def _set_background(vis) -> None:
    vis["/Background"].set_property("top_color", list(BACKGROUND[0]))
    vis["/Background"].set_property("bottom_color", list(BACKGROUND[1]))


# ---------------------------------------------------------------------------
# The scene
# ---------------------------------------------------------------------------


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
        self.place = _Placer(robot)
        self.links = _joint_links(robot)
        self.cache = _GeometryCache()
        self.drawn: list[int] = []
        self.ghost_drawn: list[int] = []
        self.fault_drawn: set[int] = set()
        self.red: set[int] = set()
        self.ghost_visible: bool | None = None

    def robot_node(self, i: int, child: str = ""):
        path = f"{ROOT}/robot/{self.names[i]}"
        return self.vis[f"{path}/{child}" if child else path]

    def ghost_node(self, i: int):
        return self.vis[f"{ROOT}/ghost/{self.names[i]}"]

    def draw_robot(self) -> None:
        for i, obj in enumerate(self.objects):
            try:
                ok = self.cache.set_normal(self.robot_node(i, "visual"), obj, i)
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
            if self.cache.set_plain(self.ghost_node(i), self.objects[i], i, GHOST_COLOR, GHOST_OPACITY):
                self.ghost_drawn.append(i)

    def draw_fault_copy(self, i: int) -> None:
        if i in self.fault_drawn or i not in self.drawn:
            return
        node = self.robot_node(i, "fault")
        if self.cache.set_plain(node, self.objects[i], i, FAULT_COLOR, 1.0):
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
                    f[f"{ROOT}/robot/{self.names[i]}"].set_transform(placements[i])
                if q_ref is not None and self.ghost_drawn:
                    ghost = self.place(q_ref[k])
                    for i in self.ghost_drawn:
                        f[f"{ROOT}/ghost/{self.names[i]}"].set_transform(ghost[i])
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


# ---------------------------------------------------------------------------
# Static HTML export
# ---------------------------------------------------------------------------


class _RecordingWindow:
    """A meshcat window without a server: meshcat's own server logic, run in-process.

    Commands go through ``ZMQWebSocketBridge.handle_zmq`` into a scene tree
    exactly as the meshcat server would store them, and ``get_scene`` is the
    server's ``static_html`` answer: no process, no port, no network.
    """

    class _Reply:
        def __init__(self) -> None:
            self.data = b""

        def send(self, data: bytes) -> None:
            self.data = data

    def __init__(self) -> None:
        _meshcat()
        from meshcat.servers.tree import SceneTree
        from meshcat.servers.zmqserver import ZMQWebSocketBridge

        self._handle = ZMQWebSocketBridge.handle_zmq
        self.tree = SceneTree()
        self.websocket_pool: set = set()
        self.zmq_socket = self._Reply()
        self.server_proc = None
        self.zmq_url = None
        self.web_url = None

    def forward_to_websockets(self, frames) -> None:  # no browser is connected
        pass

    def send(self, command) -> None:
        import umsgpack

        data = command.lower()
        self._handle(self, [data["type"].encode("utf-8"), data["path"].encode("utf-8"), umsgpack.packb(data)])
        if self.zmq_socket.data != b"ok":
            raise VisualizerError(f"meshcat rejected a {data['type']} command: {self.zmq_socket.data!r}")

    def get_scene(self) -> str:
        self._handle(self, [b"get_scene"])
        return self.zmq_socket.data.decode("utf-8")


def export_static_html(
    robot,
    t: np.ndarray,
    q: np.ndarray,
    path: str | os.PathLike,
    q_ref: np.ndarray | None = None,
    fault_mode: np.ndarray | None = None,
    fps: float = 30,
    loop: bool = True,
) -> Path:
    """Write a self-contained HTML animation of a run that opens offline in a browser.

    Args:
        robot: the :class:`~ppgeneric.model.Robot` that ran.
        t: (K,) sample times [s], non-decreasing.
        q: (K, nq) configurations [rad or m].
        path: the HTML file to write (written atomically; parent folders created).
        q_ref: (K, nq) reference configurations, drawn as a transparent green ghost.
        fault_mode: (K, nv) fault mode codes (:data:`ppgeneric.faults.MODES`);
            the links of a joint are red while any of its codes is non-zero.
        fps: animation frames per second of run time [1/s]; the run is
            subsampled to the samples nearest to ``t0 + k / fps`` plus the last.
        loop: repeat the animation forever (else it plays once). Large meshes
            take seconds to load in the browser while the animation already
            runs, so a single play may be over before the robot appears.

    Returns:
        The path written. The animation plays on opening, at real time (key
        ``time`` values are frames: seconds from ``t[0]`` times ``fps``);
        "Open Controls" > Animations has play / pause / reset and a time slider.

    """
    meshcat = _meshcat()
    t, q, q_ref, fault_mode = _check_run(robot, t, q, q_ref, fault_mode, fps)
    vis = meshcat.Visualizer(window=_RecordingWindow())
    scene = _Scene(vis, robot, live=False)
    _set_background(vis)
    scene.draw_robot()
    if q_ref is not None:
        scene.draw_ghost()
    # the animation alone places and colours the nodes (see _Scene)
    anim = scene.animation(t, q, q_ref, fault_mode, fps)
    idx = _frame_indices(t, fps)
    _set_camera(vis, _corners(robot, (scene.place(q[k]) for k in idx[:: max(1, len(idx) // 50)])))
    vis.set_animation(anim, play=True, repetitions=float("inf") if loop else 1)
    html = vis.static_html()
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(html.encode("utf-8"))
        os.chmod(tmp, 0o644)
    return path


# ---------------------------------------------------------------------------
# Live viewer
# ---------------------------------------------------------------------------

_SERVER_SCRIPT = """
import sys
from meshcat.servers.zmqserver import ZMQWebSocketBridge
port = None if sys.argv[1] == "-" else int(sys.argv[1])
bridge = ZMQWebSocketBridge(port=port)
print("zmq_url=" + bridge.zmq_url, flush=True)
print("web_url=" + bridge.web_url, flush=True)
try:
    bridge.run()
except KeyboardInterrupt:
    pass
"""


def _stop_process(proc: subprocess.Popen | None, logs: Sequence[str] = ()) -> None:
    if proc is not None and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    for f in logs:
        try:
            os.unlink(f)
        except OSError:
            pass


def _start_server(port: int | None, timeout: float) -> tuple[subprocess.Popen, str, str, list[str]]:
    """Start a meshcat server; (process, zmq_url, web_url, log files) or VisualizerError."""
    meshcat = _meshcat()
    out_fd, out_path = tempfile.mkstemp(prefix="ppgeneric-meshcat-", suffix=".out")
    err_fd, err_path = tempfile.mkstemp(prefix="ppgeneric-meshcat-", suffix=".err")
    env = dict(os.environ)
    meshcat_root = str(Path(meshcat.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (meshcat_root, env.get("PYTHONPATH", "")) if p)
    try:
        proc = subprocess.Popen(
            [sys.executable, "-u", "-c", _SERVER_SCRIPT, "-" if port is None else str(int(port))],
            stdin=subprocess.DEVNULL,
            stdout=out_fd,
            stderr=err_fd,
            env=env,
        )
    finally:
        os.close(out_fd)
        os.close(err_fd)
    logs = [out_path, err_path]
    deadline = time.monotonic() + timeout
    while True:
        lines = Path(out_path).read_text(errors="replace").splitlines()
        urls = dict(line.split("=", 1) for line in lines if line.startswith(("zmq_url=", "web_url=")))
        if "zmq_url" in urls and "web_url" in urls:
            return proc, urls["zmq_url"], urls["web_url"], logs
        if proc.poll() is not None:
            err = Path(err_path).read_text(errors="replace").strip().splitlines()
            _stop_process(proc, logs)
            reason = err[-1] if err else f"exit code {proc.returncode}"
            where = f"on port {port}" if port is not None else "on a free port"
            raise VisualizerError(f"the meshcat server could not start {where}: {reason}")
        if time.monotonic() > deadline:
            _stop_process(proc, logs)
            raise VisualizerError(f"the meshcat server did not start within {timeout:g} s")
        time.sleep(0.02)


def _window_class():
    _meshcat()
    from meshcat.visualizer import ViewerWindow

    class _LiveWindow(ViewerWindow):
        """meshcat's window, with timeouts on every request (a dead server raises, never hangs)."""

        def __init__(self, zmq_url: str, timeout: float) -> None:
            self.server_proc = None
            self.zmq_url = zmq_url
            self.web_url = None
            self.zmq_socket = None
            self.timeout_ms = max(1, int(timeout * 1000))
            self.connect_zmq()

        def connect_zmq(self) -> None:
            import zmq

            if self.zmq_socket is not None:
                self.zmq_socket.close(linger=0)
            self.zmq_socket = self.context.socket(zmq.REQ)
            self.zmq_socket.setsockopt(zmq.LINGER, 0)
            self.zmq_socket.setsockopt(zmq.RCVTIMEO, self.timeout_ms)
            self.zmq_socket.setsockopt(zmq.SNDTIMEO, self.timeout_ms)
            self.zmq_socket.connect(self.zmq_url)

        def close(self) -> None:
            if self.zmq_socket is not None:
                self.zmq_socket.close(linger=0)
                self.zmq_socket = None

    return _LiveWindow


class ViewerSession:
    """A live meshcat viewer showing a robot and a transparent ghost of its reference.

    Starts its own meshcat server (a subprocess) unless ``zmq_url`` points to a
    running one (``meshcat-server``). Open :attr:`url` in a browser; call
    :meth:`display` during a run; :meth:`close` (or a ``with`` block) stops the
    server this session started.

    Args:
        robot: the :class:`~ppgeneric.model.Robot` to show.
        zmq_url: a running meshcat server's ZeroMQ address (``tcp://127.0.0.1:6000``);
            ``None`` starts a new server.
        port: web port for the new server (``None``: the first free one from 7000).
        timeout: seconds to wait for the server to start or answer any request.
        open: open the viewer in the default web browser.

    Raises:
        VisualizerError: the server could not start (e.g. ``port`` in use) or
            did not answer within ``timeout``.

    """

    def __init__(
        self,
        robot,
        zmq_url: str | None = None,
        port: int | None = None,
        timeout: float = DEFAULT_TIMEOUT,
        open: bool = False,
    ) -> None:
        import zmq

        meshcat = _meshcat()
        if zmq_url is not None and port is not None:
            raise ValueError("give zmq_url (an existing server) or port (for a new server), not both")
        if not timeout > 0:
            raise ValueError(f"timeout must be > 0 [s], got {timeout}")
        self.robot = robot
        self.timeout = float(timeout)
        self.server_proc: subprocess.Popen | None = None
        self._logs: list[str] = []
        self._closed = False
        if zmq_url is None:
            self.server_proc, zmq_url, web_url, self._logs = _start_server(port, self.timeout)
        self._finalizer = weakref.finalize(self, _stop_process, self.server_proc, list(self._logs))
        self.window = _window_class()(zmq_url, self.timeout)
        self.window.server_proc = self.server_proc
        try:
            if self.server_proc is None:
                web_url = self.window.request_web_url()
                self.window.connect_zmq()  # as meshcat does: reconnect after asking for the URL
            self.window.web_url = web_url
            self.vis = meshcat.Visualizer(window=self.window)
            self.scene = _Scene(self.vis, robot, live=True)
            self.vis[ROOT].delete()
            _set_background(self.vis)
            self.scene.draw_robot()
            self.scene.draw_ghost()
            self.scene.set_ghost_visible(False)
            self.scene.set_pose(pin.neutral(robot.model))
            _set_camera(
                self.vis, _corners(robot, [self.scene.place(q) for q in _sample_configurations(robot)])
            )
        except zmq.Again as e:
            self.close()
            raise VisualizerError(
                f"the meshcat server at {zmq_url} did not answer within {self.timeout:g} s"
            ) from e
        except zmq.ZMQError as e:
            self.close()
            raise VisualizerError(f"cannot talk to the meshcat server at {zmq_url}: {e}") from e
        log.info("meshcat viewer: %s", self.url)
        if open:
            self.window.open()

    # ------------------------------------------------------------------ info
    @property
    def url(self) -> str:
        """The viewer's web address (open it in a browser)."""
        return self.window.web_url

    @property
    def zmq_url(self) -> str:
        return self.window.zmq_url

    @property
    def closed(self) -> bool:
        return self._closed

    # --------------------------------------------------------------- drawing
    def _send(self, fn, *args):
        import zmq

        if self._closed:
            raise VisualizerError("this viewer session is closed")
        try:
            return fn(*args)
        except zmq.Again as e:
            raise VisualizerError(
                f"the meshcat server at {self.zmq_url} did not answer within {self.timeout:g} s"
            ) from e
        except zmq.ZMQError as e:
            raise VisualizerError(f"lost the meshcat server at {self.zmq_url}: {e}") from e

    def _joint_ids(self, faulty_joints: Iterable[int | str]) -> list[int]:
        model = self.robot.model
        ids = []
        for j in faulty_joints:
            if isinstance(j, str):
                self.robot.joint_index(j)  # JointNotFound with the valid names
                ids.append(model.getJointId(j))
            else:
                j = int(j)
                if not 0 <= j < model.nv:
                    raise ValueError(
                        f"faulty joint index {j} out of range 0..{model.nv - 1} (tangent indices)"
                    )
                ids.append(
                    next(
                        k
                        for k in range(1, model.njoints)
                        if model.joints[k].idx_v <= j < model.joints[k].idx_v + model.joints[k].nv
                    )
                )
        return ids

    def display(
        self, q: np.ndarray, q_ref: np.ndarray | None = None, faulty_joints: Iterable[int | str] = ()
    ) -> None:
        """Show configuration ``q`` [rad or m], its reference ghost and faulty links.

        Args:
            q: (nq,) configuration [rad or m].
            q_ref: (nq,) reference, drawn as the ghost; ``None`` hides the ghost.
            faulty_joints: joints whose links are drawn red: names, or tangent
                indices as in ``fault_mode`` columns. Links of other joints
                get their own colour back.

        """
        nq = self.robot.model.nq
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (nq,):
            raise ValueError(f"q must have nq = {nq} entries, got {q.shape[0]}")
        red = self.scene.geometries_of(self._joint_ids(faulty_joints))

        def draw():
            self.scene.set_pose(q)
            if q_ref is not None:
                qr = np.asarray(q_ref, dtype=float).reshape(-1)
                if qr.shape != (nq,):
                    raise ValueError(f"q_ref must have nq = {nq} entries, got {qr.shape[0]}")
                self.scene.set_pose(qr, ghost=True)
            self.scene.set_ghost_visible(q_ref is not None)
            self.scene.set_red(red)

        self._send(draw)

    def animate(self, t, q, q_ref=None, fault_mode=None, fps: float = 30, play: bool = True) -> None:
        """Load a run as a meshcat animation in the viewer (the browser's play button and time slider)."""
        t, q, q_ref, fault_mode = _check_run(self.robot, t, q, q_ref, fault_mode, fps)

        def send():
            self.scene.set_ghost_visible(q_ref is not None)
            anim = self.scene.animation(t, q, q_ref, fault_mode, fps)
            self.vis.set_animation(anim, play=play, repetitions=1)

        self._send(send)

    def static_html(self) -> str:
        """Return the current scene as a self-contained HTML page (meshcat's ``static_html``)."""
        return self._send(self.vis.static_html)

    # --------------------------------------------------------------- closing
    def close(self) -> None:
        """Disconnect and stop the meshcat server this session started (if any)."""
        if self._closed:
            return
        self._closed = True
        window = getattr(self, "window", None)
        if window is not None:
            window.close()
        self._finalizer()

    def __enter__(self) -> "ViewerSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else self.url
        return f"<ViewerSession {self.robot.source or 'robot'} at {state}>"


def _sample_configurations(robot, n: int = 12) -> list[np.ndarray]:
    """Neutral plus seeded random configurations (for framing the camera on the workspace)."""
    model = robot.model
    rng = np.random.default_rng(0)
    qs = [pin.neutral(model)]
    lo, hi, bounded = robot.position_bounds()
    for _ in range(n):
        delta = np.where(
            bounded,
            rng.uniform(np.where(bounded, lo, -np.pi), np.where(bounded, hi, np.pi)),
            rng.uniform(-np.pi, np.pi, model.nv),
        )
        qs.append(pin.integrate(model, pin.neutral(model), delta))
    return qs


def live_viewer(robot, zmq_url: str | None = None, port: int | None = None, **kwargs) -> ViewerSession:
    """Open a :class:`ViewerSession` for ``robot`` (starts a meshcat server unless ``zmq_url`` is given)."""
    return ViewerSession(robot, zmq_url=zmq_url, port=port, **kwargs)


def replay(
    robot,
    t: np.ndarray,
    q: np.ndarray,
    q_ref: np.ndarray | None = None,
    fault_mode: np.ndarray | None = None,
    speed: float = 1.0,
    session: ViewerSession | None = None,
    fps: float = 30,
) -> ViewerSession:
    """Play a recorded run in a live viewer at ``speed`` x real time, then leave it on the last frame.

    The run is also loaded as a (paused) meshcat animation, so the browser's
    time slider scrubs through it afterwards. Frames that cannot be shown in
    time are dropped, so the replay keeps to the clock.

    Args:
        robot: the :class:`~ppgeneric.model.Robot` that ran.
        t: (K,) sample times [s], non-decreasing.
        q: (K, nq) configurations [rad or m].
        q_ref: (K, nq) reference configurations (the ghost), optional.
        fault_mode: (K, nv) fault mode codes; links of faulty joints are red.
        speed: playback rate (2: twice real time), > 0.
        session: the viewer to use; ``None`` starts one (with :func:`live_viewer`).
        fps: display and animation frames per second [1/s].

    Returns:
        The session used, left open: close it when done.

    """
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    t, q, q_ref, fault_mode = _check_run(robot, t, q, q_ref, fault_mode, fps)
    if session is not None and (session.robot.model.nq, session.robot.model.nv) != (robot.nq, robot.nv):
        raise ValueError(
            f"the session shows a robot with (nq, nv) = ({session.robot.model.nq}, {session.robot.model.nv}); "
            f"this run has ({robot.nq}, {robot.nv})"
        )
    own = session is None
    session = session or live_viewer(robot)
    try:
        session.animate(t, q, q_ref, fault_mode, fps=fps, play=False)
        active = None if fault_mode is None else _active_joints(robot, fault_mode)
        span = float(t[-1] - t[0])
        n = int(np.floor(span / speed * fps + 1e-9))
        wall = np.append(np.arange(n + 1) / fps, span / speed)
        start = time.monotonic()
        for i, tau in enumerate(wall):
            now = time.monotonic() - start
            if i + 1 < len(wall) and now > wall[i + 1]:
                continue  # behind the clock: drop this frame
            if tau > now:
                time.sleep(tau - now)
            k = int(np.clip(np.searchsorted(t, t[0] + tau * speed), 0, len(t) - 1))
            if i == len(wall) - 1:
                k = len(t) - 1
            faulty = [] if active is None else [j for j in range(1, active.shape[1]) if active[k, j]]
            session.display(q[k], None if q_ref is None else q_ref[k], _tangent_indices(robot, faulty))
    except BaseException:
        if own:
            session.close()
        raise
    return session


def _tangent_indices(robot, joint_ids: Iterable[int]) -> list[int]:
    return [robot.model.joints[j].idx_v for j in joint_ids]


__all__ = [
    "FAULT_COLOR",
    "GHOST_COLOR",
    "ViewerSession",
    "export_static_html",
    "live_viewer",
    "replay",
]
