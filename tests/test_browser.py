"""The static HTML export in a real browser: headless Chromium must draw the robot.

Three pages of the same short two-link run are screenshotted side by side:
the robot (blue link1, orange link2), the same page with the robot's objects
taken out (same camera, grid and animation), and the robot with joint2 faulty
from the start (link2 red).
Needs Debian's ``chromium`` (``apt-get install chromium``); it is skipped
without it, except in CI (``CI=true``), where a missing browser fails.

WebGL in headless Chromium renders through SwiftShader (software):
``--use-angle=swiftshader --enable-unsafe-swiftshader``, with ``--disable-gpu``.
"""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
import umsgpack

from ppgeneric.model import load_robot
from ppgeneric.sim.faults import MODE_CODE
from ppgeneric.viz import ROOT, export_static_html

pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("browser")]  # one browser test at a time (--dist loadgroup)

TWO_LINK = Path(__file__).resolve().parents[1] / "urdf" / "two_link.urdf"

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--hide-scrollbars",
    "--window-size=800,600",
    "--virtual-time-budget=1500",
]


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


#: Seconds a headless chromium may take for one screenshot. WebGL runs on the CPU (SwiftShader) and several
#: browsers start at once: on 2 cores shared with the rest of the suite one page has taken over 60 s.
SCREENSHOT_TIMEOUT = 240


def chromium() -> str:
    """Find the browser; skip (fail in CI) if there is none."""
    for candidate in (os.environ.get("PPGENERIC_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium")):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    reason = "chromium not found at /usr/bin/chromium (apt-get install chromium)"
    if in_ci():
        pytest.fail(f"CI=true but {reason}")
    pytest.skip(reason)


def screenshots(browser: str, pages: dict[str, Path], folder: Path) -> dict[str, np.ndarray]:
    """Screenshot every page with its own headless browser, all at once; RGB arrays in [0, 1]."""
    procs = {}
    for name, page in pages.items():
        png = folder / f"{name}.png"
        cmd = [
            browser,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={folder / ('profile-' + name)}",
            f"--screenshot={png}",
            page.resolve().as_uri(),
        ]
        procs[name] = (subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE), png)
    images = {}
    for name, (proc, png) in procs.items():
        try:
            _, err = proc.communicate(timeout=SCREENSHOT_TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
            pytest.fail(f"chromium did not finish the {name} screenshot within {SCREENSHOT_TIMEOUT} s")
        assert proc.returncode == 0 and png.is_file(), f"chromium failed on {name}: {err.decode()[-2000:]}"
        images[name] = plt.imread(png)[..., :3]
    return images


def without_robot(html: str) -> str:
    """Replace every ``set_object`` of ppgeneric's nodes in a page by a no-op command."""
    noop = base64.b64encode(
        umsgpack.packb({"type": "set_property", "path": "/nothing", "property": "visible", "value": True})
    ).decode()

    def replace(match: re.Match) -> str:
        cmd = umsgpack.unpackb(base64.b64decode(match.group(2)))
        drop = cmd["type"] == "set_object" and cmd["path"].startswith(f"/meshcat/{ROOT}/")
        return match.group(1) + (noop if drop else match.group(2))

    out, n = re.subn(r"(data:application/octet-binary;base64,)([A-Za-z0-9+/=]+)", replace, html)
    assert n > 0
    return out


def count(image: np.ndarray, rgb, tol: float = 0.2) -> int:
    """Pixels with the hue of ``rgb``: near it once both are scaled to unit brightness (lit or shaded)."""
    target = np.asarray(rgb, dtype=float)
    target = target / target.max()
    bright = image.max(axis=-1, keepdims=True)
    scaled = image / np.maximum(bright, 1e-6)
    near = np.all(np.abs(scaled - target) < tol, axis=-1) & (bright[..., 0] > 0.25)
    return int(near.sum())


BLUE, ORANGE, RED = (0.2, 0.4, 0.8), (0.9, 0.5, 0.1), (0.9, 0.05, 0.05)


def test_chromium_draws_the_two_link_arm(tmp_path):
    browser = chromium()
    robot = load_robot(TWO_LINK)
    t = np.arange(50) * 0.01  # 0.5 s, still: the screenshot's moment in the animation does not matter
    q = np.tile([0.5, -1.0], (len(t), 1))
    faulty = np.zeros((len(t), robot.nv), dtype=np.int8)
    faulty[:, 1] = MODE_CODE["stuck"]
    page = export_static_html(robot, t, q, tmp_path / "robot.html")
    empty = tmp_path / "empty.html"
    empty.write_text(without_robot(page.read_text(encoding="utf-8")), encoding="utf-8")
    pages = {
        "robot": page,
        "empty": empty,
        "fault": export_static_html(robot, t, q, tmp_path / "fault.html", fault_mode=faulty),
    }
    shots = screenshots(browser, pages, tmp_path)
    robot_img, empty_img = shots["robot"], shots["empty"]

    # a real scene, not a blank, single-colour or error page
    for name, img in shots.items():
        assert img.shape == (600, 800, 3), name
        assert len(np.unique((img * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 50, (
            f"{name} page is flat"
        )
    # the robot's colours are on screen, and only where the robot is
    counts = {
        name: {c: count(img, rgb) for c, rgb in (("blue", BLUE), ("orange", ORANGE), ("red", RED))}
        for name, img in shots.items()
    }
    assert counts["robot"]["blue"] > 1000 and counts["robot"]["orange"] > 1000, counts
    assert counts["empty"]["blue"] < 100 and counts["empty"]["orange"] < 100, counts  # the axes' thin lines
    changed = np.any(np.abs(robot_img - empty_img) > 0.1, axis=-1).mean()
    assert changed > 0.003, f"robot and empty pages differ in only {changed:.2%} of pixels"
    # joint2 faulty from the start: link2 drawn red instead of orange, link1 still blue
    assert counts["fault"]["red"] > counts["empty"]["red"] + 1000, counts
    assert counts["fault"]["orange"] < counts["empty"]["orange"] + 100, counts
    assert counts["fault"]["blue"] > 1000, counts


def test_chromium_draws_a_collada_texture_from_the_package_only(tmp_path):
    """A Collada square textured magenta from its own package is drawn magenta; refused, the texture is not there."""
    from test_viz_files import GOOD_PNG, collada

    browser = chromium()
    pages = {}
    for name, texture in (("textured", "magenta.png"), ("refused", str(tmp_path / "elsewhere" / "magenta.png"))):
        pkg = tmp_path / name
        (pkg / "meshes").mkdir(parents=True)
        (pkg / "meshes" / "magenta.png").write_bytes(GOOD_PNG)
        (tmp_path / "elsewhere").mkdir(exist_ok=True)
        (tmp_path / "elsewhere" / "magenta.png").write_bytes(GOOD_PNG)
        (pkg / "meshes" / "square.dae").write_text(collada([texture]))
        (pkg / "robot.urdf").write_text(
            '<?xml version="1.0"?><robot name="sq"><link name="base"/>'
            '<joint name="j" type="revolute"><parent link="base"/><child link="l"/><axis xyz="0 0 1"/>'
            '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
            '<link name="l"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>'
            '</inertial><visual><geometry><mesh filename="meshes/square.dae" scale="5 5 5"/></geometry></visual></link></robot>'
        )
        robot = load_robot(pkg / "robot.urdf")
        t = np.arange(10) * 0.01
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            pages[name] = export_static_html(robot, t, np.zeros((len(t), 1)), tmp_path / f"{name}.html")
        refusals = [str(w.message) for w in caught if "refused" in str(w.message)]
        assert bool(refusals) == (name == "refused"), refusals
    shots = screenshots(browser, pages, tmp_path)
    magenta = {name: count(img, (1.0, 0.0, 1.0)) for name, img in shots.items()}
    assert magenta["textured"] > 5000, magenta
    assert magenta["refused"] < 100, magenta


def test_chromium_draws_ur5_from_its_collada_files(tmp_path):
    """example-robot-data's UR5 (Collada with its own materials, read by Pinocchio's DaeMeshGeometry) is on screen."""
    browser = chromium()
    robot = load_robot("ur5")
    t = np.arange(10) * 0.01
    q = np.tile([0.0, -1.2, 1.5, 0.0, 1.0, 0.0], (len(t), 1))
    page = export_static_html(robot, t, q, tmp_path / "ur5.html")
    empty = tmp_path / "empty.html"
    empty.write_text(without_robot(page.read_text(encoding="utf-8")), encoding="utf-8")
    shots = screenshots(browser, {"ur5": page, "empty": empty}, tmp_path)
    changed = np.any(np.abs(shots["ur5"] - shots["empty"]) > 0.1, axis=-1).mean()
    assert changed > 0.02, f"the UR5 page differs from the empty one in only {changed:.2%} of pixels"
