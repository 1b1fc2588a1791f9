"""Size of the static HTML animation (``animation.html``) per arm, and where the bytes go.

For each arm, a synthetic run of the scenario's horizon recorded at 1 kHz (as
``ppgeneric run`` records it: each joint swings about neutral, the reference a
little ahead, one joint faulty from a third of the run) is exported with
:func:`ppgeneric.viz.export_static_html` at the default 30 frames per second.
The page's embedded meshcat commands are decoded and summed by kind:

- viewer: meshcat's inlined JavaScript viewer (the page minus the commands);
- objects: ``set_object`` commands (meshes, textures, primitives);
- animation: the ``set_animation`` command (one key per frame and node);
- other: background, camera, properties.

    python scripts/viz_export_size.py [paper panda ur5 kinova z1]
"""

from __future__ import annotations

import base64
import re
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import umsgpack

from ppgeneric.model import load_robot
from ppgeneric.sim.faults import MODE_CODE
from ppgeneric.viz import export_static_html

REPO = Path(__file__).resolve().parents[1]
#: name -> (robot source, locked joints (None: default), horizon [s] of its scenario)
ARMS = {
    "paper": (str(REPO / "urdf" / "two_link.urdf"), [], 20.0),
    "panda": ("panda", ["panda_finger_joint1", "panda_finger_joint2"], 12.0),
    "ur5": ("ur5", [], 12.0),
    "kinova": ("kinova", [], 12.0),
    "z1": ("z1", ["jointGripper"], 12.0),
}


def run_of(robot, horizon: float, dt: float = 1e-3):
    t = np.arange(int(round(horizon / dt))) * dt
    q0 = pin.neutral(robot.model)
    phase = np.arange(robot.nq) * 0.7
    q = q0 + 0.5 * np.sin(0.5 * t[:, None] + phase)
    q_ref = q0 + 0.5 * np.sin(0.5 * (t[:, None] + 0.1) + phase)
    fault = np.zeros((len(t), robot.nv), dtype=np.int8)
    fault[len(t) // 3 :, robot.nv // 2] = MODE_CODE["bias"]
    return t, q, q_ref, fault


def breakdown(html: str) -> dict[str, int]:
    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    out = {"viewer": len(html.encode()) - sum(len(b) for b in blobs), "objects": 0, "animation": 0, "other": 0}
    for b in blobs:
        kind = umsgpack.unpackb(base64.b64decode(b))["type"]
        out[{"set_object": "objects", "set_animation": "animation"}.get(kind, "other")] += len(b)
    return out


def main(names: list[str]) -> int:
    print(f"{'arm':8s} {'horizon':>8s} {'size MB':>8s} {'viewer':>8s} {'objects':>8s} {'anim':>8s} {'other':>8s} {'export s':>8s}")
    for name in names or list(ARMS):
        source, locked, horizon = ARMS[name]
        robot = load_robot(source, locked_joints=locked)
        t, q, q_ref, fault = run_of(robot, horizon)
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                page = export_static_html(robot, t, q, Path(tmp) / "animation.html", q_ref=q_ref, fault_mode=fault)
            elapsed = time.perf_counter() - start
            html = page.read_text(encoding="utf-8")
        parts = {k: v / 1e6 for k, v in breakdown(html).items()}
        print(f"{name:8s} {horizon:7.1f}s {len(html.encode()) / 1e6:8.2f} {parts['viewer']:8.2f} {parts['objects']:8.2f} "
              f"{parts['animation']:8.2f} {parts['other']:8.2f} {elapsed:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
