"""The README's screenshots: docs/img/panda_run.png and docs/img/two_link_run.png.

Runs (unless the results folders exist) ``ppgeneric run panda_elbow_bias`` and
``ppgeneric run paper_2dof --horizon 4``, exports each run's static HTML
animation from a moment after its fault started (so the faulty link is red),
screenshots it with headless Chromium (SwiftShader WebGL, as
tests/test_browser.py) and writes a palette PNG under 300 kB.

meshcat's grid and axes are hidden in the screenshots: SwiftShader drops the
grid lines that cross the camera's near plane, so the floor would show as a
band of far lines floating behind the robot (a browser with a GPU draws it).

    python scripts/readme_screenshots.py [--results results] [--chromium /usr/bin/chromium]
"""

from __future__ import annotations

import argparse
import base64
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import umsgpack
from PIL import Image

from ppgeneric.cli.main import main as ppgeneric
from ppgeneric.viz import export_static_html, load_run

REPO = Path(__file__).resolve().parents[1]
FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
    "--hide-scrollbars",
]
#: (image, scenario, run arguments, animation starts at [s], screenshot after [ms of page time])
SHOTS = [
    ("panda_run.png", "panda_elbow_bias", [], 4.0, 2500),
    ("two_link_run.png", "paper_2dof", ["--horizon", "4"], 1.5, 300),
]


def without_grid(html: str) -> str:
    """Add two commands to a static page: meshcat's grid and axes invisible."""
    extra = ""
    for path in ("/Grid", "/Axes"):
        blob = base64.b64encode(umsgpack.packb({"type": "set_property", "path": path, "property": "visible", "value": False}))
        extra += (f'fetch("data:application/octet-binary;base64,{blob.decode()}")\n'
                  "    .then(res => res.arrayBuffer())\n"
                  "    .then(buffer => viewer.handle_command_bytearray(new Uint8Array(buffer)));\n")
    head, sep, tail = html.rpartition("</script>\n                         <style>")
    if not sep:
        raise RuntimeError("unexpected meshcat static page layout")
    return head + extra + sep + tail


def screenshot(chromium: str, page: Path, png: Path, budget_ms: int, size=(960, 640), attempts: int = 3) -> None:
    """Headless Chromium's screenshot of ``page``; retried, as it sometimes stalls on a loaded machine."""
    for attempt in range(1, attempts + 1):
        with tempfile.TemporaryDirectory() as profile:
            try:
                subprocess.run(
                    [chromium, *FLAGS, f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={budget_ms}",
                     f"--user-data-dir={profile}", f"--screenshot={png}", page.resolve().as_uri()],
                    check=True, timeout=120, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                )
                return
            except subprocess.TimeoutExpired:
                if attempt == attempts:
                    raise
                print(f"chromium stalled on {page.name} (attempt {attempt}); again", file=sys.stderr)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", default="results", help="folder of the results folders (default: results)")
    p.add_argument("--chromium", default="/usr/bin/chromium")
    p.add_argument("--out", default=str(REPO / "docs" / "img"))
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for image, scenario, extra, start, budget in SHOTS:
        folder = Path(args.results) / scenario
        if not (folder / "metrics.json").is_file():
            code = ppgeneric(["run", scenario, "--out", str(folder), "--no-progress", "--no-plots", "--no-html", *extra])
            if code not in (0, 3):
                return code
        robot, a = load_run(folder)
        k = int(np.searchsorted(a["t"], start))
        with tempfile.TemporaryDirectory() as tmp:
            page = export_static_html(robot, a["t"][k:], a["q"][k:], Path(tmp) / "page.html",
                                      q_ref=a["q_ref"][k:], fault_mode=a["fault_mode"][k:], loop=False)
            page.write_text(without_grid(page.read_text(encoding="utf-8")), encoding="utf-8")
            raw = Path(tmp) / "raw.png"
            screenshot(args.chromium, page, raw, budget)
            img = Image.open(raw).convert("RGB").quantize(colors=128, method=Image.Quantize.MEDIANCUT)
            img.save(out / image, optimize=True)
        print(f"{out / image}: {(out / image).stat().st_size / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
