"""The ``[reference.task]`` table of a scenario: a frame of the robot and its path in task space.

```toml
[reference]
kind = "task"
home = [0, -0.785, 0, -2.356, 0, 1.571, 0.785]   # IK seed and redundancy posture (tangent offsets)

[reference.task]
frame = "panda_hand"        # default: the last link
path = "circle"             # "waypoints", "circle" or "figure_eight"
centre = [0.45, 0.0, 0.45]  # [m], world frame
radius = 0.05               # [m]
plane = "yz"                # "xy", "yz", "xz", or normal = [nx, ny, nz]
period = 5.0                # [s]
orientation = "hold"        # "hold": the frame's orientation at its start; "free": position only; or [roll, pitch, yaw] [rad]
```

Waypoints: ``points = [[x, y, z], ...]`` [m], ``durations = [...]`` [s], ``law = "quintic" | "linear"``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from ..fields import FiniteFloat, StrictModel

#: Largest coordinate of a task-space point [m] and largest radius: no arm reaches 100 m.
MAX_TASK_COORDINATE = 100.0


class TaskSection(StrictModel):
    frame: str | None = Field(default=None, description="frame of the robot that follows the path; default: the last link")
    path: Literal["waypoints", "circle", "figure_eight"]
    points: list[tuple[FiniteFloat, FiniteFloat, FiniteFloat]] = Field(default_factory=list, description="waypoints [m]")
    durations: list[FiniteFloat] = Field(default_factory=list, description="time of each segment [s]")
    law: Literal["quintic", "linear"] = "quintic"
    centre: tuple[FiniteFloat, FiniteFloat, FiniteFloat] | None = None
    radius: FiniteFloat = 0.05
    plane: Literal["xy", "yz", "xz"] = "yz"
    normal: tuple[FiniteFloat, FiniteFloat, FiniteFloat] | None = None
    period: FiniteFloat = 5.0
    phase: FiniteFloat = 0.0
    ramp: FiniteFloat = 0.0
    orientation: Literal["hold", "free"] | tuple[FiniteFloat, FiniteFloat, FiniteFloat] = "hold"
    ik_rate: FiniteFloat = Field(default=50.0, description="first IK knots per second [Hz], doubled until the spline between knots follows the path")

    @field_validator("points")
    @classmethod
    def _pts(cls, v):
        if v and max(abs(x) for p in v for x in p) > MAX_TASK_COORDINATE:
            raise ValueError(f"task-space points must be within +-{MAX_TASK_COORDINATE:g} m, got {v}")
        return v

    @model_validator(mode="after")
    def _shape(self):
        if self.path == "waypoints":
            if len(self.points) < 2:
                raise ValueError("a waypoint path needs at least 2 points [m]")
            if len(self.durations) != len(self.points) - 1 or any(d < 1e-3 for d in self.durations):
                raise ValueError(f"{len(self.points)} points need {len(self.points) - 1} durations of at least 1 ms, got {self.durations}")
        else:
            if self.centre is None:
                raise ValueError(f"a {self.path} path needs 'centre' [m]")
            if max(abs(x) for x in self.centre) > MAX_TASK_COORDINATE:
                raise ValueError(f"centre must be within +-{MAX_TASK_COORDINATE:g} m, got {self.centre}")
            if not 0 < self.radius <= MAX_TASK_COORDINATE:
                raise ValueError(f"radius must be in (0, {MAX_TASK_COORDINATE:g}] m, got {self.radius}")
            if not self.period >= 1e-2:
                raise ValueError(f"period must be >= 0.01 s, got {self.period}")
            if self.ramp < 0:
                raise ValueError(f"ramp must be >= 0 s, got {self.ramp}")
            if self.normal is not None and not np.linalg.norm(self.normal) > 1e-9:
                raise ValueError(f"normal must be a non-zero vector, got {self.normal}")
        if not 10.0 <= self.ik_rate <= 5000.0:
            raise ValueError(f"ik_rate must be in [10, 5000] Hz, got {self.ik_rate}")
        return self


def build_task_path(section: TaskSection, model, home: np.ndarray, frame_id: int):
    """The :class:`~ppgeneric.task.path.TaskPath` of a section; ``"hold"`` takes the frame's orientation at ``home``."""
    import pinocchio as pin

    from ..task.path import PLANES, CirclePath, FigureEightPath, WaypointPath

    if section.orientation == "free":
        rotation = None
    elif section.orientation == "hold":
        data = model.createData()
        pin.forwardKinematics(model, data, home)
        rotation = pin.updateFramePlacement(model, data, frame_id).rotation.copy()
    else:
        rotation = pin.rpy.rpyToMatrix(*section.orientation)
    if section.path == "waypoints":
        return WaypointPath(points=np.array(section.points), durations=np.array(section.durations), law=section.law, rotation=rotation)
    normal = np.array(section.normal if section.normal is not None else PLANES[section.plane])
    cls = CirclePath if section.path == "circle" else FigureEightPath
    return cls(centre=np.array(section.centre), radius=section.radius, normal=normal, period=section.period, phase=section.phase,
               ramp=section.ramp, rotation=rotation)


__all__ = ["TaskSection", "build_task_path"]
