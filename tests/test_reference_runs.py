"""Every controller against a stored reference run (regression guard of the hot path).

Each case (``scripts/regen_reference_runs.py``) is a 0.3 s closed-loop run of
one registered controller, with faults, friction, disturbances, torque limits,
diagnosis, sensors and ``nq != nv`` among the cases. Every recorded array is
compared with the stored one to ``1e-12`` relative (``|a - b| <= 1e-12 (1 + |b|)``):
a speed-up must not change a trajectory. A deliberate change of behaviour
regenerates the files with the script and says so.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("regen_reference_runs", REPO / "scripts" / "regen_reference_runs.py")
regen = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(regen)

TOL = 1e-12
CASES = regen.cases()


def test_every_registered_controller_has_a_stored_run():
    from ppgeneric.controllers.registry import controller_names

    names = {c for _, _, c, _ in CASES}
    assert set(controller_names()) <= names
    for name, *_ in CASES:
        assert (regen.DATA / f"{name.replace('+', '_plus_')}.npz").is_file(), f"no stored run {name}: run scripts/regen_reference_runs.py"


@pytest.mark.parametrize("name, base, controller, overrides", CASES, ids=[c[0] for c in CASES])
def test_trajectory_matches_stored_run(name, base, controller, overrides):
    stored = np.load(regen.DATA / f"{name.replace('+', '_plus_')}.npz")
    got = regen.run_case(base, controller, overrides)
    assert sorted(got) == sorted(stored.files), "recorded arrays differ from the stored run's"
    for key in stored.files:
        ref, new = stored[key], got[key]
        assert new.shape == ref.shape, key
        if ref.dtype.kind in "iub":
            np.testing.assert_array_equal(new, ref, err_msg=key)
            continue
        same = (new == ref) | (np.isnan(ref) & np.isnan(new))  # also equal infinities (an open envelope at t = 0)
        with np.errstate(invalid="ignore"):
            err = np.where(same, 0.0, np.abs(new - ref) / (1.0 + np.abs(ref)))
        assert np.all(err <= TOL), f"{key}: max relative deviation {np.nanmax(err):.3g} (tolerance {TOL:g})"
