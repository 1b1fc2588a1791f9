"""The package's layout as the README promises it: the ten-line loop runs as printed, the moved modules keep their old path for one release."""

from __future__ import annotations

import importlib
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: old path -> new module
MOVED = {"plant": "plant", "sensors": "sensors", "faults": "faults", "disturbances": "disturbances", "simulate": "loop"}


def _readme_loop() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## The loop in ten lines", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_ten_line_loop_runs_as_printed():
    code = _readme_loop()
    assert len([ln for ln in code.splitlines() if ln.strip()]) <= 12
    out = subprocess.run([sys.executable, "-W", "error::DeprecationWarning", "-c", code], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    numbers = [float(x) for x in re.findall(r"[-+]?\d*\.\d+(?:e[-+]?\d+)?", out.stdout)]
    assert len(numbers) == 2, out.stdout
    assert all(0.0 < x < 0.2 for x in numbers), out.stdout  # RMS [rad] per joint, finite and tracking


@pytest.mark.parametrize("name", sorted(MOVED))
def test_old_module_path_is_a_deprecated_alias(name):
    new = importlib.import_module(f"ppgeneric.sim.{MOVED[name]}")
    sys.modules.pop(f"ppgeneric.{name}", None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        old = importlib.import_module(f"ppgeneric.{name}")
    assert old is new
    assert any(issubclass(w.category, DeprecationWarning) and f"ppgeneric.sim.{MOVED[name]}" in str(w.message) for w in caught)


def test_sim_package_exports_load_lazily_and_refuse_unknown_names():
    import ppgeneric.sim as sim
    import ppgeneric.sim.loop  # noqa: F401  (a loaded submodule must not shadow the function of the same package)

    assert sim.Plant is importlib.import_module("ppgeneric.sim.plant").Plant
    assert sim.simulate is importlib.import_module("ppgeneric.sim.loop").simulate
    assert callable(sim.simulate)
    with pytest.raises(AttributeError, match="no_such_thing"):
        sim.no_such_thing  # noqa: B018


def test_no_library_module_uses_a_deprecated_path():
    bad = []
    pattern = re.compile(r"^\s*(from|import)\s+(ppgeneric|\.+)\.?(plant|sensors|faults|disturbances|simulate)\b", re.M)
    for path in (ROOT / "src" / "ppgeneric").rglob("*.py"):
        if path.parent.name == "sim" or path.stem in MOVED:
            continue
        if pattern.search(path.read_text()):
            bad.append(str(path.relative_to(ROOT)))
    assert not bad, bad
