"""Scenario files: what a file may say (``schema``), the objects built from it (``assembly``: ``build``), deriving one for any arm (``derive``), TOML.

``ppgeneric.scenario`` re-exports the public names of ``schema`` and ``assembly`` (the import
path the docs use), lazily: ``ppgeneric.scenario.locate`` (finding a file) does not pay for
importing every controller.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "RobotSection",
    "LinkPerturbationSection",
    "PerturbationSection",
    "PlantSection",
    "DisturbanceSection",
    "FaultSection",
    "IntermittentSection",
    "TermSection",
    "ReferenceSection",
    "InitialSection",
    "ControllerSection",
    "SimulationSection",
    "SensorsSection",
    "MetricsSection",
    "Scenario",
    "scenario_from_dict",
    "read_toml",
    "load_scenario",
    "Setup",
    "resolve_robot_source",
    "build_robot",
    "build_reference",
    "build_disturbance",
    "build_faults",
    "build_perturbation",
    "torque_limit_of",
    "build",
    "run_setup",
    "scenario_to_dict",
]

_BUILD = {"Setup", "resolve_robot_source", "build_robot", "build_reference", "build_disturbance", "build_faults",
          "build_perturbation", "torque_limit_of", "build", "run_setup"}


def __getattr__(name: str) -> Any:
    if name in _BUILD:
        from . import assembly

        return getattr(assembly, name)
    if name in __all__:
        from . import schema

        return getattr(schema, name)
    raise AttributeError(f"module 'ppgeneric.scenario' has no attribute {name!r}")
