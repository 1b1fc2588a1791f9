"""The sensitivity test's hysteresis (issue 17): a dead-joint suspicion is cleared only by a move the implied
torque followed by ``clear_sensitivity`` (default twice the dead line), not by one just above the dead line.

The case is the full campaign's chain:10:1 stuck j4 (plant seed 1829338324). The stuck joint left half its
envelope at 3.63 s and was suspected. Its command saturated, and the last small moves of the command's
low-pass, over the model error of the swinging joint, read a sensitivity of 0.053. That cleared the suspicion
10 ms before the dwell ended, and the joint was declared only at 4.921 s, after it had hit its stop.
"""

from __future__ import annotations

import numpy as np
import pytest

from ppgeneric.diagnosis import DiagnoserGains


def _stuck_j4(clear_sensitivity=None, numpy_path=False):
    from ppgeneric.api import run_setup
    from ppgeneric.campaigns.robot_base import derive_base
    from ppgeneric.scenario.assembly import build
    from ppgeneric.scenario.schema import scenario_from_dict

    rb = derive_base("chain:10:1", ".", {"horizon": 4.3, "T_d": 2.0})
    data = dict(rb.data)
    data["faults"] = [{"joint": "j4", "mode": "stuck", "start": 3.0}]
    data["plant"] = {**data["plant"], "perturbation": {**data["plant"]["perturbation"], "seed": 1829338324}}
    if clear_sensitivity is not None:
        c = dict(data["controller"])
        c["diagnosis"] = {**c.get("diagnosis", {}), "clear_sensitivity": clear_sensitivity}
        data["controller"] = c
    setup = build(scenario_from_dict(data, rb.base_dir, "chain:10:1 j4 stuck"))
    if numpy_path:  # the general path and the numpy diagnoser: the reference the kernels follow to the bit
        setup.controller.fast = False
        setup.controller.diagnoser.disable_compiled()
    res = run_setup(setup)
    j = setup.robot.joint_names.index("j4")
    env = np.tan(setup.controller.inner.transformation.angle.aleph_inf[j])
    after = res.t >= 3.0
    left = res.t[after][np.abs(res.error[after, j]) > 0.5 * env][0]  # when it first left half its envelope
    decl = [d for d in res.controller_report["diagnosis"]["declarations"] if d["joint"] == "j4"]
    return left, decl


def test_a_stuck_joint_whose_suspicion_reads_just_above_the_dead_line_is_still_declared():
    left, decl = _stuck_j4()
    assert decl and decl[0]["t"] - left <= 0.5  # before: 1.29 s after it left half its envelope
    # without the hysteresis (cleared at the dead line itself) the same case is declared late, as before
    left0, decl0 = _stuck_j4(clear_sensitivity=DiagnoserGains.dead_sensitivity)
    assert left0 == left
    assert not decl0 or decl0[0]["t"] - left0 > 0.5


def test_the_numpy_diagnoser_declares_at_the_same_sample():
    assert _stuck_j4(numpy_path=True) == _stuck_j4()


@pytest.mark.parametrize("bad", [0.04, 1.0, -0.1])
def test_clear_sensitivity_must_lie_between_the_dead_line_and_one(bad):
    with pytest.raises(ValueError, match="clear_sensitivity"):
        DiagnoserGains(dead_sensitivity=0.05, clear_sensitivity=bad)
