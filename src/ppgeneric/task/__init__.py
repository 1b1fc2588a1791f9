"""Task-space references: a frame's path (:mod:`.path`), pink's IK along it (:mod:`.ik`), the joint reference
it gives (:mod:`.reference`) and the task-space metrics of a run (:mod:`.metrics`). See docs/task_space.md."""

from .ik import IKOptions, PathSolution, TaskPathError, solve_path
from .path import CirclePath, FigureEightPath, TaskPath, WaypointPath
from .reference import TaskReference

__all__ = ["CirclePath", "FigureEightPath", "IKOptions", "PathSolution", "TaskPath", "TaskPathError", "TaskReference", "WaypointPath",
           "solve_path"]
