"""The simulated world: everything on the plant's side of the line a controller never crosses.

- :mod:`~ppgeneric.sim.plant`: the true plant (perturbed model, drives, friction, hard stops, locks, integration);
- :mod:`~ppgeneric.sim.faults`: actuator faults (Table I) and their schedule;
- :mod:`~ppgeneric.sim.disturbances`: external disturbance torques ``d(t)``;
- :mod:`~ppgeneric.sim.sensors`: what the controller measures (quantisation, noise, delay);
- :mod:`~ppgeneric.sim.loop`: the closed loop (:func:`simulate`) and its recording (``_loop_kernels``: its compiled kernels).

Controllers and diagnosers never import this package (``lint-imports`` checks it). What a controller
may use lives outside it: :mod:`ppgeneric.model`, :mod:`ppgeneric.dynamics`, :mod:`ppgeneric.reference`,
:mod:`ppgeneric.performance`, :mod:`ppgeneric.rbf`, :mod:`ppgeneric.fault_modes` (the vocabulary of modes,
not a schedule).

The common names are importable from here (``from ppgeneric.sim import Plant, simulate``); they load
their module on first use, so importing one part of the world does not import the rest.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Plant": "plant",
    "Perturbation": "plant",
    "LinkPerturbation": "plant",
    "Fault": "faults",
    "FaultSchedule": "faults",
    "Disturbance": "disturbances",
    "ZeroDisturbance": "disturbances",
    "Sensor": "sensors",
    "simulate": "loop",
    "SimulationResult": "loop",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'ppgeneric.sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
