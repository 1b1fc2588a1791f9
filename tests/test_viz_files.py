"""Files a robot may read (issue 14): nothing outside the robot's package reaches ``animation.html``.

A throwaway ROS package ``myrobot`` is built beside a folder of "secrets"
(each file holding its own unique marker). Its URDF names, besides legitimate
geometry, meshes outside the package (an absolute path, ``file://``,
``package://myrobot/../..``, ``package://..``, a symlink pointing out), and
its Collada mesh names textures that must not be read (an absolute path, a
``file://`` URI, a ``../`` escape, a symlink pointing out, a file without an
image suffix, an image name whose real file is not an image). The page is
decoded (every msgpack command, every data URL inside) and searched for the
markers; each refused file must be named in a :class:`RefusedFileWarning`,
while the legitimate mesh and texture are embedded.
"""

from __future__ import annotations

import base64
import io
import os
import re
import uuid
import warnings
from pathlib import Path

import numpy as np
import pytest
import umsgpack
from PIL import Image

from ppgeneric.cli.main import main
from ppgeneric.model import load_robot
from ppgeneric.viz import RefusedFileWarning, RobotFiles, export_static_html
from ppgeneric.viz.files import _package_names
from test_viz import node, objects_by_path, page_commands

MARK = {k: f"SECRET-{k}-{uuid.uuid4().hex}" for k in ("png", "obj", "txt", "dae")}
# an 8x8 magenta PNG; its bytes must be embedded, as a data URL, for the legitimate texture
_png = io.BytesIO()
Image.new("RGB", (8, 8), (255, 0, 255)).save(_png, format="PNG")
GOOD_PNG = _png.getvalue()


def collada(images: list[str]) -> str:
    """Return a textured square (Collada 1.4.1) whose ``<library_images>`` lists ``images``; the first is its texture."""
    lib = "\n".join(f'    <image id="img{i}" name="img{i}"><init_from>{n}</init_from></image>' for i, n in enumerate(images))
    return f"""<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="meter" meter="1"/><up_axis>Z_UP</up_axis></asset>
  <library_images>
{lib}
  </library_images>
  <library_effects>
    <effect id="fx"><profile_COMMON>
      <newparam sid="surf"><surface type="2D"><init_from>img0</init_from></surface></newparam>
      <newparam sid="samp"><sampler2D><source>surf</source></sampler2D></newparam>
      <technique sid="common"><lambert><diffuse><texture texture="samp" texcoord="UVMap"/></diffuse></lambert></technique>
    </profile_COMMON></effect>
  </library_effects>
  <library_materials><material id="mat" name="mat"><instance_effect url="#fx"/></material></library_materials>
  <library_geometries>
    <geometry id="sq" name="sq"><mesh>
      <source id="pos"><float_array id="pos-a" count="12">-0.1 -0.1 0 0.1 -0.1 0 0.1 0.1 0 -0.1 0.1 0</float_array>
        <technique_common><accessor source="#pos-a" count="4" stride="3">
          <param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/></accessor></technique_common></source>
      <source id="uv"><float_array id="uv-a" count="8">0 0 1 0 1 1 0 1</float_array>
        <technique_common><accessor source="#uv-a" count="4" stride="2">
          <param name="S" type="float"/><param name="T" type="float"/></accessor></technique_common></source>
      <source id="nrm"><float_array id="nrm-a" count="12">0 0 1 0 0 1 0 0 1 0 0 1</float_array>
        <technique_common><accessor source="#nrm-a" count="4" stride="3">
          <param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/></accessor></technique_common></source>
      <vertices id="verts"><input semantic="POSITION" source="#pos"/><input semantic="NORMAL" source="#nrm"/></vertices>
      <triangles material="mat" count="2">
        <input semantic="VERTEX" source="#verts" offset="0"/>
        <input semantic="TEXCOORD" source="#uv" offset="0" set="0"/>
        <p>0 1 2 0 2 3</p>
      </triangles>
    </mesh></geometry>
  </library_geometries>
  <library_visual_scenes><visual_scene id="scene"><node id="n"><instance_geometry url="#sq"><bind_material><technique_common>
    <instance_material symbol="mat" target="#mat"><bind_vertex_input semantic="UVMap" input_semantic="TEXCOORD" input_set="0"/></instance_material>
  </technique_common></bind_material></instance_geometry></node></visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#scene"/></scene>
</COLLADA>
"""


def obj_mesh(marker: str) -> str:
    return f"# {marker}\nv 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n"


def link(name: str, visuals: list[str]) -> str:
    vis = "\n".join(f'    <visual><geometry><mesh filename="{f}"/></geometry></visual>' for f in visuals)
    return f"""  <link name="{name}">
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><geometry><cylinder radius="0.02" length="0.3"/></geometry></visual>
{vis}
  </link>"""


def joint(name: str, parent: str, child: str) -> str:
    return f"""  <joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="50" velocity="5"/></joint>"""


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    """``root/secret/`` (outside) and the ROS package ``root/pkgs/myrobot``; returns (urdf, secret folder, refused names)."""
    root = tmp_path_factory.mktemp("files")
    secret = root / "secret"
    secret.mkdir()
    (secret / "secret.png").write_bytes(b"\x89PNG\r\n\x1a\n" + MARK["png"].encode())
    (secret / "secret.obj").write_text(obj_mesh(MARK["obj"]))
    (secret / "secret.dae").write_text(collada(["x.png"]).replace("<asset>", f"<!-- {MARK['dae']} --><asset>"))
    pkg = root / "pkgs" / "myrobot"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "urdf").mkdir()
    (pkg / "package.xml").write_text("<package><name>myrobot</name></package>")
    meshes = pkg / "meshes"
    (meshes / "good.png").write_bytes(GOOD_PNG)
    (meshes / "notes.txt").write_text(MARK["txt"])
    os.symlink(secret / "secret.png", meshes / "out.png")  # a symlink pointing out of the package
    os.symlink(meshes / "notes.txt", meshes / "fake.png")  # an image name whose real file is not an image
    os.symlink(secret / "secret.obj", meshes / "out.obj")
    textures = {
        "good.png": None,
        str(secret / "secret.png"): "an absolute path",
        f"file://{secret / 'secret.png'}": "a URI",
        "../../../secret/secret.png": "outside the robot's folder tree",
        "out.png": "outside the robot's folder tree",
        "notes.txt": "not an image",
        "fake.png": "not an image",
        "../textures/missing.png": "not found",
    }
    (meshes / "link.dae").write_text(collada(list(textures)))
    meshes_out = {
        str(secret / "secret.obj"): "absolute",
        f"file://{secret / 'secret.dae'}": "file URI",
        "package://myrobot/../../secret/secret.obj": "package://.. escape",
        "package://../../../secret/secret.dae": "package name ..",
        "package://myrobot/meshes/out.obj": "symlink out",
    }
    urdf = pkg / "urdf" / "robot.urdf"
    urdf.write_text(
        '<?xml version="1.0"?>\n<robot name="myrobot">\n  <link name="base_link"/>\n'
        + joint("joint1", "base_link", "link1") + "\n"
        + link("link1", ["package://myrobot/meshes/link.dae"]) + "\n"
        + joint("joint2", "link1", "link2") + "\n"
        + link("link2", list(meshes_out)) + "\n</robot>\n"
    )
    return urdf, secret, textures, meshes_out


def decoded(html: str) -> list[bytes]:
    """Every string of the page: the raw page, each command's strings, and each data URL's bytes."""
    out = [html.encode()]

    def walk(x):
        if isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, (list, tuple)):
            for v in x:
                walk(v)
        elif isinstance(x, str):
            out.append(x.encode())
            for b in re.findall(r"data:[^;,]*;base64,([A-Za-z0-9+/=]+)", x):
                out.append(base64.b64decode(b))
        elif isinstance(x, bytes):
            out.append(x)

    for blob in re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html):
        walk(umsgpack.unpackb(base64.b64decode(blob)))
    return out


def assert_no_secret(html: str) -> None:
    for chunk in decoded(html):
        for marker in MARK.values():
            assert marker.encode() not in chunk, f"{marker} leaked into the page"


@pytest.fixture(scope="module")
def robot(package):
    urdf = package[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_robot(urdf)


def test_pinocchio_loaded_every_outside_mesh(robot, package):
    """The attack is real: Pinocchio resolves each outside mesh (so the viz must refuse them)."""
    secret = package[1].resolve()
    outside = [g for g in robot.visual_model.geometryObjects if g.meshPath and Path(os.path.realpath(g.meshPath)).parent == secret]
    assert len(outside) == len(package[3]), [g.meshPath for g in robot.visual_model.geometryObjects]


def test_refused_files_are_named_and_not_embedded(robot, package, tmp_path):
    urdf, secret, textures, meshes_out = package
    t = np.arange(20) * 0.01
    q = np.zeros((len(t), 2))
    fault = np.zeros((len(t), 2), dtype=np.int8)
    fault[5:, :] = 1  # red copies of every link, too
    with pytest.warns(RefusedFileWarning) as caught:
        page = export_static_html(robot, t, q, tmp_path / "animation.html", q_ref=q, fault_mode=fault)
    html = page.read_text(encoding="utf-8")
    assert_no_secret(html)
    messages = [str(w.message) for w in caught if issubclass(w.category, RefusedFileWarning)]

    # every refused texture named, with its reason
    for name, reason in textures.items():
        hits = [m for m in messages if f"{name!r} refused" in m]
        if reason is None:
            assert not hits, hits
        else:
            assert hits and reason in hits[0], (name, hits)
    # every outside mesh named (by the path Pinocchio resolved), and not drawn
    refused_meshes = [m for m in messages if m.startswith("mesh ")]
    assert len(refused_meshes) == len(meshes_out), refused_meshes
    assert all("outside the robot's folder tree" in m for m in refused_meshes)
    for g in robot.visual_model.geometryObjects:
        if g.meshPath and Path(os.path.realpath(g.meshPath)).parent == secret.resolve():
            assert any(repr(g.meshPath) in m for m in refused_meshes), g.meshPath

    # what may be read is drawn: the Collada file whole, with its texture; primitives
    objects = objects_by_path(page_commands(html))
    dae = objects[node("robot", "link1_1", "visual")]["object"]
    assert dae["type"] == "_meshfile_object" and dae["data"] == (urdf.parents[1] / "meshes" / "link.dae").read_text()
    assert dae["resources"]["good.png"] == "data:image/png;base64," + base64.b64encode(GOOD_PNG).decode()
    assert {k for k, v in dae["resources"].items() if v} == {"good.png"}  # every other name: an empty resource
    drawn = {p.split("/")[-2] for p in objects if p.endswith("/visual")}
    assert drawn == {"link1_0", "link1_1", "link2_0"}  # the refused meshes of link2 are not drawn at all
    assert not [p for p in objects if "/ghost/link2_" in p and not p.endswith("link2_0")]


def test_run_writes_an_animation_without_the_secrets(package, tmp_path, capsys):
    """``ppgeneric run --robot URDF``: the results folder's animation.html carries no file from outside."""
    urdf = package[0]
    out = tmp_path / "r"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(["run", "--robot", str(urdf), "--horizon", "0.05", "--out", str(out), "--no-progress", "--no-plots"])
    assert code in (0, 3), capsys.readouterr()
    html = (out / "animation.html").read_text(encoding="utf-8")
    assert "MeshCat.Viewer" in html
    assert_no_secret(html)
    assert any(issubclass(w.category, RefusedFileWarning) and "secret.obj" in str(w.message) for w in caught)


def test_the_robot_tree():
    assert _package_names("package://../x/a package://./y/b package://ok/c package://ok/d") == ["ok"]


def test_example_robot_data_tree_and_symlinked_roots(tmp_path):
    robot = load_robot("ur5")
    files = RobotFiles.of(robot)
    assert all(files.inside(g.meshPath) for g in robot.visual_model.geometryObjects)
    assert not files.inside("/etc/passwd") and not files.inside(files.roots[0].parent)
    # a package reached through a symlinked folder is still its real self
    real = tmp_path / "real"
    (real / "meshes").mkdir(parents=True)
    (real / "meshes" / "a.png").write_bytes(GOOD_PNG)
    os.symlink(real, tmp_path / "alias")
    f = RobotFiles((real.resolve(),))
    assert f.inside(tmp_path / "alias" / "meshes" / "a.png")
    assert f.texture(tmp_path / "alias" / "meshes" / "x.dae", "a.png") == (real / "meshes" / "a.png").resolve()
    with pytest.warns(RefusedFileWarning, match="outside"):
        assert f.texture(tmp_path / "alias" / "meshes" / "x.dae", "../../../etc/hosts.png") is None


def test_primitives_read_no_file_even_beside_files_named_like_them(tmp_path, monkeypatch):
    """Pinocchio names a primitive's meshPath "BOX" or "CYLINDER": never a file, even if the current folder has one."""
    monkeypatch.chdir(tmp_path)
    for name in ("BOX", "CYLINDER"):
        (tmp_path / name).write_text(MARK["txt"])
    robot = load_robot(Path(__file__).resolve().parents[1] / "urdf" / "two_link.urdf")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RefusedFileWarning)
        page = export_static_html(robot, np.arange(3) * 0.1, np.zeros((3, 2)), tmp_path / "a.html")
    html = page.read_text(encoding="utf-8")
    assert_no_secret(html)
    assert {p.split("/")[-2] for p in objects_by_path(page_commands(html)) if p.endswith("/visual")} == {
        "base_link_0", "link1_0", "link2_0"}
