"""The per-case assessors of every campaign (issue 11): is the task feasible, and did the run recover?

Both judge a case against the same *task envelope* whatever controller ran it, so
that controllers are compared on one bound: ``tan(aleph_inf)`` of the case's
controller table, else of its preset (RL-PPFTC's preset ``default``: 0.2 rad), else
of RL-PPFTC's default preset for controllers that have no envelope (CTC, PD+G, FTC).

* :func:`feasibility` runs :func:`ppgeneric.feasibility.assess_setup`: the torque the
  healthy joints need along the reference against what their actuators can still
  give, and the labelled ORACLE (partitioned computed torque on the true plant) in
  closed loop, told each fault a detection delay after its start (``feasible``, the
  causal verdict; :data:`ppgeneric.feasibility.DETECTION_DELAY`) and told it at once
  (``feasible_informed``).
* :func:`recovery` scores the run itself (:func:`ppgeneric.recovery.recovery`): every
  healthy joint inside the envelope on ``t >= T_d`` except one ``T_d`` after each
  fault start; dead joints (stuck, outage, jammed) are left out.

Assessors see the true plant and the fault schedule: they are evaluation, never
control.
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict

import numpy as np

from ..controllers.rl_ppftc import PRESET_ENVELOPE
from ..feasibility import assess_setup
from ..recovery import recovery as recovery_of


def task_envelope(setup) -> np.ndarray:
    """The envelope a case is judged by, per joint [rad or m]."""
    table = setup.scenario.controller.params()
    a = table.get("aleph_inf")
    if a is None:
        a = PRESET_ENVELOPE.get(table.get("preset", "default"), PRESET_ENVELOPE["default"])[0]
    return np.broadcast_to(np.tan(np.asarray(a, dtype=float)), (setup.robot.nv,)).copy()


#: verdicts already computed in this process, by task (the scenario without its controller, and the envelope):
#: a sweep with a controller axis asks the same question once per controller (issue 17)
_VERDICTS: "OrderedDict[str, dict]" = OrderedDict()
_MAX_VERDICTS = 256


def task_key(setup, envelope: np.ndarray) -> str:
    """SHA-256 of what the feasibility verdict depends on: the scenario minus controller, name and description, and the envelope.

    The verdict is the plant's and the task's (true plant, faults, reference, initial state, rates, T_d, envelope);
    no controller enters it, so every controller of a comparison gets the same verdict.
    """
    from ..scenario.schema import scenario_to_dict

    d = scenario_to_dict(setup.scenario)
    for k in ("controller", "name", "description"):
        d.pop(k, None)
    text = json.dumps({"scenario": d, "envelope": [float(x) for x in envelope], "urdf": str(setup.robot.urdf_path)},
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def feasibility(setup, result, metrics) -> dict:
    """``feasible`` (causal), ``feasible_informed`` and ``feasibility_margin`` of the case's task (see :mod:`ppgeneric.feasibility`).

    The same task is assessed once per process (:func:`task_key`): the controllers of a comparison share it.
    """
    env = task_envelope(setup)
    key = task_key(setup, env)
    if key in _VERDICTS:
        _VERDICTS.move_to_end(key)
        return dict(_VERDICTS[key])
    f = assess_setup(setup, envelope=env)
    out = {"feasible": bool(f.feasible), "feasible_informed": bool(f.feasible_informed), "feasibility_margin": float(f.margin)}
    _VERDICTS[key] = out
    while len(_VERDICTS) > _MAX_VERDICTS:
        _VERDICTS.popitem(last=False)
    return dict(out)


def recovery(setup, result, metrics) -> dict:
    """``recovered`` and ``excursion_ratio`` of the run (healthy joints, outside one T_d after each fault start)."""
    starts = sorted({float(f.start) for f in setup.plant.faults.faults})
    dead = [d.joint for d in metrics.loss_of_actuation]
    r = recovery_of(result, starts, float(setup.scenario.simulation.T_d), task_envelope(setup), dead)
    return {"recovered": bool(r.recovered), "excursion_ratio": float(r.excursion_ratio)}


__all__ = ["feasibility", "recovery", "task_envelope"]
