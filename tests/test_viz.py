"""Meshcat visualisation: the static HTML export decoded command by command, and the live viewer.

A static page embeds meshcat's commands as base64 msgpack blobs; the tests
decode them and check them against Pinocchio directly: one object per
geometry (meshes embedded byte for byte), animation keys covering the run
at the requested frame rate with the placements Pinocchio computes, and the
red copies of faulty links switched on exactly at the fault's first sample.
"""

from __future__ import annotations

import base64
import os
import re
import socket
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import umsgpack

from ppgeneric.errors import JointNotFound, VisualizerError
from ppgeneric.model import load_robot
from ppgeneric.sim.faults import MODE_CODE
from ppgeneric.viz import FAULT_COLOR, GHOST_COLOR, ROOT, export_static_html, live_viewer, replay

TWO_LINK = Path(__file__).resolve().parents[1] / "urdf" / "two_link.urdf"


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------


def page_commands(html: str) -> list[dict]:
    """Decode the meshcat commands embedded in a static page, in page order."""
    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def objects_by_path(commands: list[dict]) -> dict[str, dict]:
    return {c["path"]: c["object"] for c in commands if c["type"] == "set_object"}


def clips_by_path(commands: list[dict]) -> dict[str, dict]:
    anims = [c for c in commands if c["type"] == "set_animation"]
    assert len(anims) == 1, "expected exactly one animation"
    return {a["path"]: a["clip"] for a in anims[0]["animations"]}


def track(clip: dict, name: str) -> list[dict]:
    (found,) = [tr for tr in clip["tracks"] if tr["name"] == name]
    return found["keys"]


def material_color(obj: dict) -> int:
    (mat,) = obj["materials"]
    return mat["color"]


def hex_color(rgb) -> int:
    r, g, b = (int(round(255 * c)) for c in rgb[:3])
    return (r << 16) | (g << 8) | b


def same_color(color: int, rgb) -> bool:
    """Compare a three.js colour (0xRRGGBB) with an rgb triple in [0, 1], to one step of 1/255."""
    got = np.array([(color >> 16) & 255, (color >> 8) & 255, color & 255]) / 255
    return bool(np.all(np.abs(got - np.asarray(rgb[:3])) <= 1 / 255 + 1e-9))


def node(robot_or_ghost: str, name: str, child: str = "") -> str:
    path = f"/meshcat/{ROOT}/{robot_or_ghost}/{name}"
    return f"{path}/{child}" if child else path


def sine_run(robot, horizon: float, dt: float, amplitude: float = 0.5):
    """Make t (K,), q and q_ref (K, nq): each joint swings about neutral; q lags q_ref."""
    t = np.arange(int(round(horizon / dt))) * dt
    q0 = pin.neutral(robot.model)
    phase = np.arange(robot.nq) * 0.7
    q = q0 + amplitude * np.sin(2 * np.pi * t[:, None] + phase)
    q_ref = q0 + amplitude * np.sin(2 * np.pi * (t[:, None] + 0.1) + phase)
    return t, q, q_ref


def placements(robot, q) -> list[np.ndarray]:
    data, gdata = robot.model.createData(), pin.GeometryData(robot.visual_model)
    pin.forwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, robot.visual_model, gdata)
    return [m.homogeneous for m in gdata.oMg]


def check_keys_cover_run(clip: dict, t: np.ndarray, fps: float) -> list[dict]:
    """Position keys: first at 0, last at the final sample, one per 1/fps in between."""
    assert clip["fps"] == fps
    keys = track(clip, ".position")
    times = np.array([k["time"] for k in keys])
    assert times[0] == 0.0
    assert times[-1] / fps == pytest.approx(t[-1] - t[0], abs=1e-12)
    assert len(times) == int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1 + (
        not float((t[-1] - t[0]) * fps).is_integer()
    )
    dt = t[1] - t[0]
    assert np.all(np.diff(times) > 0)
    assert (
        np.max(np.abs(np.diff(times)[:-1] - 1.0)) <= dt * fps + 1e-9
    )  # every frame within a sample of k/fps
    assert len(track(clip, ".quaternion")) == len(keys)
    return keys


def check_pose(keys_pos, keys_quat, index: int, T: np.ndarray) -> None:
    assert np.allclose(keys_pos[index]["value"], T[:3, 3], atol=1e-9)
    quat = pin.Quaternion(T[:3, :3]).coeffs()  # x, y, z, w like three.js
    value = np.array(keys_quat[index]["value"])
    assert min(np.linalg.norm(value - quat), np.linalg.norm(value + quat)) < 1e-9
    x, y, z, w = value  # the rotation three.js builds from the key (its Matrix4.makeRotationFromQuaternion)
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    assert np.allclose(R, T[:3, :3], atol=1e-9)


# ---------------------------------------------------------------------------
# Fixtures
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def arm():
    return load_robot(TWO_LINK)


@pytest.fixture(scope="module")
def panda_arm():
    return load_robot("panda", locked_joints=None)


@pytest.fixture(scope="module")
def session(arm):
    viewer = live_viewer(arm)
    yield viewer
    viewer.close()


# ---------------------------------------------------------------------------
# Static HTML
# ---------------------------------------------------------------------------


def test_two_link_export_has_geometry_animation_ghost_and_fault(arm, tmp_path):
    t, q, q_ref = sine_run(arm, horizon=1.0, dt=1e-3)
    fault = np.zeros((len(t), arm.nv), dtype=np.int8)
    k_fault = int(np.searchsorted(t, 0.5))
    fault[k_fault:, 1] = MODE_CODE["stuck"]  # joint2 stuck from t = 0.5 s
    path = export_static_html(arm, t, q, tmp_path / "run.html", q_ref=q_ref, fault_mode=fault, fps=30)
    html = path.read_text(encoding="utf-8")

    # self-contained: meshcat's viewer inlined, nothing loaded from elsewhere
    assert "MeshCat.Viewer" in html and "<script src" not in html
    commands = page_commands(html)
    objects, clips = objects_by_path(commands), clips_by_path(commands)

    names = [g.name for g in arm.visual_model.geometryObjects]
    assert names == ["base_link_0", "link1_0", "link2_0"]
    colors = {"base_link_0": (0.6, 0.6, 0.65), "link1_0": (0.2, 0.4, 0.8), "link2_0": (0.9, 0.5, 0.1)}
    kinds = {"base_link_0": "BoxGeometry", "link1_0": "CylinderGeometry", "link2_0": "CylinderGeometry"}
    for name in names:
        obj = objects[node("robot", name, "visual")]
        assert obj["geometries"][0]["type"] == kinds[name]
        assert same_color(material_color(obj), colors[name])
    assert objects[node("robot", "link1_0", "visual")]["geometries"][0]["height"] == pytest.approx(1.7)
    assert objects[node("robot", "link2_0", "visual")]["geometries"][0]["radiusTop"] == pytest.approx(0.04)

    # ghost of the moving links only, transparent
    for name in ("link1_0", "link2_0"):
        ghost = objects[node("ghost", name)]
        assert material_color(ghost) == hex_color(GHOST_COLOR)
        assert ghost["materials"][0]["transparent"] and ghost["materials"][0]["opacity"] < 1
    assert node("ghost", "base_link_0") not in objects

    # animation: every frame of the run, placed as Pinocchio places it
    for i, name in enumerate(names):
        clip = clips[node("robot", name)]
        keys = check_keys_cover_run(clip, t, 30)
        frames = [int(round(k["time"] / 30 / 1e-3)) for k in keys]
        for j in (0, len(keys) // 2, len(keys) - 1):
            check_pose(keys, track(clip, ".quaternion"), j, placements(arm, q[frames[j]])[i])
        if name != "base_link_0":
            ghost_clip = clips[node("ghost", name)]
            ghost_keys = check_keys_cover_run(ghost_clip, t, 30)
            check_pose(ghost_keys, track(ghost_clip, ".quaternion"), -1, placements(arm, q_ref[-1])[i])

    # fault: link2 (moved by joint2) has a red copy, swapped in at the fault's first sample
    red = objects[node("robot", "link2_0", "fault")]
    assert material_color(red) == hex_color(FAULT_COLOR)
    start = (t[k_fault] - t[0]) * 30
    on = [(k["time"], k["value"]) for k in track(clips[node("robot", "link2_0", "fault")], ".visible")]
    off = [(k["time"], k["value"]) for k in track(clips[node("robot", "link2_0", "visual")], ".visible")]
    assert on == [(0.0, False), (pytest.approx(start), True)]
    assert off == [(0.0, True), (pytest.approx(start), False)]
    assert (
        node("robot", "link1_0", "fault") not in objects and node("robot", "link1_0", "visual") not in clips
    )


def test_fault_that_ends_turns_back(arm, tmp_path):
    t, q, _ = sine_run(arm, horizon=1.0, dt=1e-2)
    fault = np.zeros((len(t), arm.nv), dtype=np.int8)
    fault[20:60, 0] = MODE_CODE["bias"]
    clips = clips_by_path(
        page_commands(export_static_html(arm, t, q, tmp_path / "r.html", fault_mode=fault).read_text())
    )
    keys = track(clips[node("robot", "link1_0", "fault")], ".visible")
    assert [(k["time"], k["value"]) for k in keys] == [
        (0.0, False),
        (pytest.approx(t[20] * 30), True),
        (pytest.approx(t[60] * 30), False),
    ]
    assert node("robot", "link2_0", "fault") not in clips


def test_panda_export_embeds_every_mesh(panda_arm, tmp_path):
    robot = panda_arm
    t, q, _ = sine_run(robot, horizon=0.5, dt=1e-2, amplitude=0.3)
    fault = np.zeros((len(t), robot.nv), dtype=np.int8)
    fault[25:, 3] = MODE_CODE["outage"]  # panda_joint4 from t = 0.25 s
    path = export_static_html(robot, t, q, tmp_path / "panda.html", fault_mode=fault, fps=20)
    commands = page_commands(path.read_text(encoding="utf-8"))
    objects, clips = objects_by_path(commands), clips_by_path(commands)

    assert robot.visual_model.ngeoms == 11
    for i, g in enumerate(robot.visual_model.geometryObjects):
        obj = objects[node("robot", g.name, "visual")]["object"]
        assert obj["type"] == "_meshfile_object" and obj["format"] == "dae"
        assert obj["data"] == Path(g.meshPath).read_text()  # the Collada file, embedded whole
        keys = check_keys_cover_run(clips[node("robot", g.name)], t, 20)
        check_pose(keys, track(clips[node("robot", g.name)], ".quaternion"), -1, placements(robot, q[-1])[i])

    joint4 = robot.model.getJointId("panda_joint4")
    link4 = [g.name for g in robot.visual_model.geometryObjects if g.parentJoint == joint4]
    assert link4 == ["panda_link4_0"]
    faulty = {p for p in objects if p.endswith("/fault")}
    assert faulty == {node("robot", "panda_link4_0", "fault")}
    red = objects[node("robot", "panda_link4_0", "fault")]
    assert red["geometries"][0]["type"] == "BufferGeometry" and material_color(red) == hex_color(FAULT_COLOR)
    keys = track(clips[node("robot", "panda_link4_0", "fault")], ".visible")
    assert [(k["time"], k["value"]) for k in keys] == [(0.0, False), (pytest.approx(t[25] * 20), True)]


def test_export_is_atomic_and_validates(arm, tmp_path):
    t, q, q_ref = sine_run(arm, horizon=0.2, dt=1e-2)
    target = tmp_path / "out" / "run.html"
    export_static_html(arm, t, q, target)
    assert oct(target.stat().st_mode & 0o777) == oct(0o644)
    before = target.read_bytes()
    with pytest.raises(ValueError, match=r"q must have shape"):
        export_static_html(arm, t, q[:, :1], target)
    with pytest.raises(ValueError, match=r"fault_mode must have shape"):
        export_static_html(arm, t, q, target, fault_mode=np.zeros((len(t), 3)))
    with pytest.raises(ValueError, match=r"fps must be > 0"):
        export_static_html(arm, t, q, target, fps=0)
    assert target.read_bytes() == before  # a failed export leaves the old file alone
    export_static_html(arm, t, q, target, q_ref=q_ref)
    assert target.read_bytes() != before
    assert sorted(p.name for p in target.parent.iterdir()) == ["run.html"]  # no temporary left


def test_diverged_run_is_shown_up_to_the_divergence(arm, tmp_path):
    t, q, _ = sine_run(arm, horizon=1.0, dt=1e-2)
    q[70:] = np.nan
    with pytest.warns(UserWarning, match="not finite"):
        path = export_static_html(arm, t, q, tmp_path / "d.html")
    keys = track(clips_by_path(page_commands(path.read_text()))[node("robot", "link1_0")], ".position")
    assert keys[-1]["time"] == pytest.approx(t[69] * 30)


def test_robot_without_visual_geometry_warns(arm, tmp_path):
    bare = arm.copy()
    bare.visual_model = pin.GeometryModel()
    t, q, _ = sine_run(arm, horizon=0.1, dt=1e-2)
    with pytest.warns(UserWarning, match="no visual geometry"):
        export_static_html(bare, t, q, tmp_path / "bare.html")


# ---------------------------------------------------------------------------
# Live viewer
# ---------------------------------------------------------------------------


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_live_viewer_starts_and_stops_its_server(arm):
    with live_viewer(arm) as viewer:
        proc = viewer.server_proc
        port = int(re.search(r":(\d+)/", viewer.url).group(1))
        assert proc.poll() is None and _port_open(port)
        viewer.display([0.3, -0.4], q_ref=[0.2, -0.1], faulty_joints=["joint2"])
    assert viewer.closed and proc.poll() is not None
    assert not _port_open(port)
    with pytest.raises(VisualizerError, match="closed"):
        viewer.display([0.0, 0.0])
    viewer.close()  # closing twice is harmless


def test_display_draws_what_it_is_told(session):
    session.display([0.3, -0.4], q_ref=[0.2, -0.1], faulty_joints=[1])
    commands = page_commands(session.static_html())
    objects = objects_by_path(commands)
    assert node("robot", "link2_0", "fault") in objects and node("robot", "link1_0", "fault") not in objects
    props = [(c["path"], c["property"], c["value"]) for c in commands if c["type"] == "set_property"]
    assert (node("robot", "link2_0", "fault"), "visible", True) in props
    transforms = {
        c["path"]: np.array(c["matrix"]).reshape(4, 4).T for c in commands if c["type"] == "set_transform"
    }
    T = placements(session.robot, np.array([0.3, -0.4]))[2]
    assert np.allclose(transforms[node("robot", "link2_0")], T)
    session.display([0.0, 0.0])  # no fault, no reference: red copy and ghost hidden again
    with pytest.raises(JointNotFound, match="joint1"):
        session.display([0.0, 0.0], faulty_joints=["elbow"])
    with pytest.raises(ValueError, match="out of range"):
        session.display([0.0, 0.0], faulty_joints=[5])
    with pytest.raises(ValueError, match="nq = 2"):
        session.display([0.0, 0.0, 0.0])


def test_port_in_use_is_a_clear_error(arm):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        start = time.monotonic()
        with pytest.raises(VisualizerError, match=rf"port {port}.*in use"):
            live_viewer(arm, port=port)
        assert time.monotonic() - start < 10


def test_unreachable_server_times_out(arm):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens there
    start = time.monotonic()
    with pytest.raises(VisualizerError, match="did not answer within 1 s"):
        live_viewer(arm, zmq_url=f"tcp://127.0.0.1:{port}", timeout=1.0)
    assert time.monotonic() - start < 5


def test_connect_to_running_server(session, arm):
    other = live_viewer(arm, zmq_url=session.zmq_url, timeout=5)
    try:
        assert other.server_proc is None and other.url == session.url
        other.display([0.1, 0.1])
    finally:
        other.close()
    assert session.server_proc.poll() is None  # a session never stops a server it did not start


def test_replay_keeps_real_time_and_loads_the_animation(session, arm):
    t, q, q_ref = sine_run(arm, horizon=0.5, dt=1e-3)
    fault = np.zeros((len(t), arm.nv), dtype=np.int8)
    fault[250:, 0] = MODE_CODE["loe"]
    start = time.monotonic()
    assert replay(arm, t, q, q_ref=q_ref, fault_mode=fault, session=session) is session
    elapsed = time.monotonic() - start
    assert 0.45 <= elapsed < 1.5
    commands = page_commands(session.static_html())
    clips = clips_by_path(commands)
    check_keys_cover_run(clips[node("robot", "link1_0")], t, 30)
    keys = track(clips[node("robot", "link1_0", "fault")], ".visible")
    assert [(k["time"], k["value"]) for k in keys] == [(0.0, False), (pytest.approx(t[250] * 30), True)]
    start = time.monotonic()
    replay(arm, t, q, speed=5.0, session=session)
    assert 0.08 <= time.monotonic() - start < 0.6
    with pytest.raises(ValueError, match="speed"):
        replay(arm, t, q, speed=0.0, session=session)


def test_relative_path_and_no_stray_temporary_files(tmp_path, arm, monkeypatch):
    monkeypatch.chdir(tmp_path)
    t, q, _ = sine_run(arm, horizon=0.1, dt=1e-2)
    export_static_html(arm, t, q, "here.html")
    assert sorted(os.listdir(tmp_path)) == ["here.html"]


def test_primitives_drawn_by_pinocchio_match_coal(arm, tmp_path):
    """Capsule, cone, sphere and ellipsoid (Pinocchio's converters) have coal's sizes and axes (z)."""
    import coal

    robot = arm.copy()
    robot.visual_model = pin.GeometryModel()
    joint = robot.model.getJointId("joint2")
    shapes = {"capsule": coal.Capsule(0.1, 0.6), "cone": coal.Cone(0.2, 0.5), "sphere": coal.Sphere(0.15),
              "ellipsoid": coal.Ellipsoid(0.1, 0.2, 0.3)}
    for name, shape in shapes.items():
        robot.visual_model.addGeometryObject(pin.GeometryObject(name, joint, pin.SE3.Identity(), shape))
    t, q, _ = sine_run(robot, horizon=0.1, dt=1e-2)
    objects = objects_by_path(page_commands(export_static_html(robot, t, q, tmp_path / "p.html").read_text()))

    def geometry(name):
        obj = objects[node("robot", name, "visual")]
        return obj["geometries"][0], np.array(obj["object"]["matrix"]).reshape(4, 4).T  # three.js reads columns

    capsule, _ = geometry("capsule")
    packed = capsule["data"]["attributes"]["position"]["array"]  # a msgpack extension of float32 bytes
    xyz = np.frombuffer(packed.data, dtype=np.float32).reshape(-1, 3)
    assert np.allclose([xyz[:, 2].min(), xyz[:, 2].max()], [-0.4, 0.4], atol=1e-6)  # halfLength + radius
    assert np.allclose(np.hypot(xyz[:, 0], xyz[:, 1]).max(), 0.1, atol=1e-6)
    cone, m = geometry("cone")
    assert cone["type"] == "CylinderGeometry" and cone["height"] == pytest.approx(0.5)
    apex = (0.0, 0.5, 0.0) if cone["radiusTop"] == 0 else (0.0, -0.5, 0.0)  # three.js: along y
    assert np.allclose(m[:3, :3] @ apex, [0, 0, 0.5])  # coal's tip is at +z
    assert max(cone["radiusTop"], cone["radiusBottom"]) == pytest.approx(0.2)
    sphere, _ = geometry("sphere")
    assert sphere["type"] == "SphereGeometry" and sphere["radius"] == pytest.approx(0.15)
    ellipsoid, m = geometry("ellipsoid")
    assert ellipsoid["type"] == "SphereGeometry" and np.allclose(np.diag(m)[:3] * ellipsoid["radius"], [0.1, 0.2, 0.3])


def test_one_colour_meshes_are_pinocchios_triangles_not_the_file(tmp_path):
    """A mesh drawn in its URDF colour (z1's Collada files with a URDF material) is Pinocchio's triangles.

    They are the vertices coal read from the file, already scaled; the file's text is not sent.
    """
    robot = load_robot("z1", locked_joints=["jointGripper"])
    t, q, _ = sine_run(robot, horizon=0.1, dt=1e-2)
    objects = objects_by_path(page_commands(export_static_html(robot, t, q, tmp_path / "z1.html").read_text()))
    for g in robot.visual_model.geometryObjects:
        assert g.overrideMaterial and g.meshPath.endswith(".dae")
        obj = objects[node("robot", g.name, "visual")]
        geom = obj["geometries"][0]
        assert geom["type"] == "BufferGeometry" and obj["object"]["type"] == "Mesh"
        xyz = np.frombuffer(geom["data"]["attributes"]["position"]["array"].data, dtype=np.float32).reshape(-1, 3)
        assert np.allclose(xyz, np.asarray(g.geometry.vertices(), dtype=np.float32))
        assert same_color(material_color(obj), g.meshColor)
