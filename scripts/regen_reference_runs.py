"""Regenerate the stored reference runs of ``tests/test_reference_runs.py``.

Each case is a short closed-loop run (0.3 s at 1 kHz) of one registered
controller on one scenario: the paper's two-link arm (faults moved into the
window: joint 1 LOE from 0.1 s, joint 2 stuck at 2 N m from 0.2 s), the Panda
(drives, torque limits, friction, disturbances, joint 6 stuck from 0.15 s), plus a few
extra cases: the semi-implicit Euler plant, measured state through the sensor
model, runs without faults, and the Kinova (continuous joints, ``nq != nv``). Every recorded array
(state, reference, torques, fault modes, the controller's telemetry) is kept
at every ``STRIDE``-th sample and at the last one, in ``tests/data/reference_runs/<case>.npz``.

The test recomputes every case and compares to the stored arrays. A change
that alters a trajectory on purpose (a new controller default, a fixed bug)
regenerates them::

    PYTHONPATH=src python scripts/regen_reference_runs.py            # all cases
    PYTHONPATH=src python scripts/regen_reference_runs.py panda       # cases whose name contains "panda"

and says so in its commit message. A speed-up must leave them unchanged.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data" / "reference_runs"
HORIZON = 0.3
STRIDE = 20

#: scenario key -> (file, overrides applied to the TOML dict)
BASES = {
    "2dof": ("paper_2dof.toml", {"faults": [
        {"joint": "joint1", "mode": "loe", "start": 0.1, "effectiveness": 0.7},
        {"joint": "joint2", "mode": "stuck", "start": 0.2, "value": 2.0},
    ]}),
    "panda": ("panda_wrist_stuck.toml", {"faults": [{"joint": "panda_joint6", "mode": "stuck", "start": 0.15}]}),
    "kinova": ("kinova_nofault.toml", {}),
}

#: extra cases beyond every registered controller on "2dof" and "panda": (name, base, controller, overrides)
EXTRA = [
    ("2dof_euler__ctc", "2dof", "ctc", {"simulation": {"integrator": "euler"}}),
    ("2dof_euler__rl_ppftc", "2dof", "rl_ppftc", {"simulation": {"integrator": "euler"}}),
    ("2dof_substeps__rl_ppftc", "2dof", "rl_ppftc", {"simulation": {"substeps": 2}}),
    ("panda_sensors__rl_ppftc_fdi", "panda", "rl_ppftc_fdi",
     {"sensors": {"encoder_counts": 65536, "velocity_noise": 0.001, "delay_steps": 1, "seed": 4}}),
    ("2dof_nofault__ctc", "2dof", "ctc", {"faults": []}),
    ("panda_nofault__rl_ppftc", "panda", "rl_ppftc", {"faults": []}),
    ("panda_nofault_euler__ctc", "panda", "ctc", {"faults": [], "simulation": {"integrator": "euler"}}),
    ("kinova__ctc", "kinova", "ctc", {}),
    ("kinova__rl_ppftc", "kinova", "rl_ppftc", {}),
]

#: "<controller>+diagnosis": the scenario's [diagnosis] table, a monitoring-only diagnoser around the controller
DIAGNOSIS = "+diagnosis"


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _family(kind: str) -> bool:
    return kind.startswith(("rl_ppftc", "ppc", "ppftc", "rl_nn"))


def cases() -> list[tuple[str, str, str, dict]]:
    """(case name, base key, controller kind, overrides) of every stored run."""
    import ppgeneric.scenario  # noqa: F401  (registers the accommodated controllers)
    from ppgeneric.controllers.registry import controller_names

    names = controller_names() + ["rl_ppftc" + DIAGNOSIS, "ctc" + DIAGNOSIS]
    out = [(f"{base}__{c}", base, c, {}) for base in ("2dof", "panda") for c in names]
    return out + EXTRA


def scenario_of(base: str, controller: str, overrides: dict):
    """The validated scenario of a case."""
    from ppgeneric.scenario import read_toml, scenario_from_dict

    fname, base_over = BASES[base]
    path = REPO / "scenarios" / fname
    data = _merge(read_toml(path), base_over)
    kind = controller.removesuffix(DIAGNOSIS)
    ctrl = data["controller"]
    if _family(kind) and _family(ctrl["kind"]):
        # keep the scenario's envelope; gains of the scenario only for RL-PPFTC itself (baselines keep their own)
        keep = {k: v for k, v in ctrl.items() if k in ("aleph_inf", "kappa", "clamp_fraction")}
        if kind == "rl_ppftc" and "gains" in ctrl:
            keep["gains"] = ctrl["gains"]
        data["controller"] = {"kind": kind, **keep}
    else:
        data["controller"] = {"kind": kind}
    if controller.endswith(DIAGNOSIS):
        data["diagnosis"] = {}
    data = _merge(data, overrides)
    data["simulation"]["horizon"] = HORIZON
    return scenario_from_dict(data, path.parent.resolve(), f"{fname} ({controller})")


def run_case(base: str, controller: str, overrides: dict) -> dict[str, np.ndarray]:
    """The recorded arrays of a case, subsampled (every ``STRIDE``-th sample and the last)."""
    from ppgeneric.api import run_setup
    from ppgeneric.scenario import build

    setup = build(scenario_of(base, controller, overrides))
    res = run_setup(setup)
    if res.divergence is not None:
        raise RuntimeError(f"reference run {base}/{controller} diverged: {res.divergence}")
    K = len(res.t)
    idx = np.unique(np.r_[np.arange(0, K, STRIDE), K - 1])
    return {k: np.asarray(v)[idx] for k, v in res.arrays().items()}


def main(argv: list[str]) -> int:
    DATA.mkdir(parents=True, exist_ok=True)
    sel = argv[1:]
    for name, base, ctrl, over in cases():
        if sel and not any(s in name for s in sel):
            continue
        arrays = run_case(base, ctrl, over)
        path = DATA / f"{name.replace('+', '_plus_')}.npz"
        np.savez_compressed(path, **arrays)
        print(f"{path.relative_to(REPO)}: {len(arrays)} arrays, {path.stat().st_size / 1024:.1f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
