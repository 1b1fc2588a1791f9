"""The viewer shows a task: the target path (green dots) and the frame's trace (blue, red after the fault),
in the real browser, with the camera framing the robot and its path.

The page is the static animation of a Panda following the IK of panda_task_circle.toml (no simulation:
the joint reference itself, with joint 4 pushed off it from the fault's time so that the trace leaves the
path). Screenshots of the page with and without the task drawing, and without the robot, are compared.
Needs Debian's chromium (skipped without it outside CI, like tests/test_browser.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ppgeneric.scenario.assembly import build_reference, build_robot
from ppgeneric.scenario.schema import load_scenario, with_horizon
from ppgeneric.task.metrics import frame_trace
from ppgeneric.viz import export_static_html
from ppgeneric.viz.scene import ROOT
from test_browser import chromium, count, screenshots, without_robot

pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("browser")]  # one browser test at a time (--dist loadgroup)

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "panda_task_circle.toml"
GREEN, RED = (0.0, 0.69, 0.31), (0.88, 0.125, 0.125)


def _pages(tmp_path):
    sc = with_horizon(load_scenario(SCENARIO), 5.0)
    robot = build_robot(sc)
    ref = build_reference(sc, robot)
    t = np.arange(0.0, 5.0, 0.02)
    q = np.array([ref.sample(x).q for x in t])
    q[t >= 2.5, 3] += 0.2 * np.minimum(1.0, t[t >= 2.5] - 2.5)  # off the path from the "fault" at 2.5 s
    trace, _ = frame_trace(robot.model, ref.frame_id, q)
    task = {"path": ref.path.positions(np.linspace(0, 5, 250))[0], "trace": trace, "trace_t": t, "fault_time": 2.5}
    q_still = np.tile(q[-1], (len(t), 1))  # the robot still (the screenshot's moment then does not matter)
    with_task = export_static_html(robot, t, q_still, tmp_path / "task.html", task=task)
    plain = export_static_html(robot, t, q_still, tmp_path / "plain.html")
    empty = tmp_path / "empty.html"
    html = with_task.read_text(encoding="utf-8")
    empty.write_text(without_robot(html), encoding="utf-8")  # the robot and the task drawing (under ROOT) taken out
    return {"task": with_task, "plain": plain, "empty": empty}


def test_the_page_draws_the_path_and_the_trace_red_after_the_fault(tmp_path):
    browser = chromium()
    shots = screenshots(browser, _pages(tmp_path), tmp_path)
    task, plain, empty = shots["task"], shots["plain"], shots["empty"]
    green = count(task, GREEN, 0.25) - count(plain, GREEN, 0.25)
    red = count(task, RED, 0.25) - count(plain, RED, 0.25)
    assert green > 40, f"the path's green dots: {green} more pixels than without the task"
    assert red > 10, f"the trace after the fault in red: {red} more pixels"
    # the robot fills a reasonable part of the page: where the page differs from the one without the robot
    diff = np.abs(plain - empty).max(axis=-1) > 0.1
    rows, cols = np.flatnonzero(diff.any(axis=1)), np.flatnonzero(diff.any(axis=0))
    height, width = (rows[-1] - rows[0]) / diff.shape[0], (cols[-1] - cols[0]) / diff.shape[1]
    assert height > 0.35 and width > 0.25, f"the robot spans {height:.0%} of the page's height and {width:.0%} of its width"
    assert ROOT  # the drawing hangs under ppgeneric's root (taken out with the robot above)
