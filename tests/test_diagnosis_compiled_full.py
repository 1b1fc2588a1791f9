"""The compiled diagnoser of the recommended configuration (sensitivity test, lock test, tracking gate) against numpy.

``rl_ppftc_fdi``'s default diagnoser (``dead_test = "sensitivity"``, ``lock_test``, a tracking gate) runs in
:func:`ppgeneric.diagnosis._kernels.update_full`, meant to do the numpy path's operations in its order. Closed-loop
Panda runs that go through every branch (a jammed joint: the lock test; a stuck joint and an outage: the
sensitivity test, saturated commands; an outage resting on its hard stop: a dead joint locked; an intermittent
jam: a release that withdraws the declaration; a measurement delay; no fault) must give the same diagnosis,
telemetry and trajectory with either implementation.
"""

from __future__ import annotations

import numpy as np
import pytest

import ppgeneric.diagnosis.residual as diagnosis
from conftest import REPO
from ppgeneric.api import run_setup
from ppgeneric.scenario import build, load_scenario

TOL = 1e-12


def _panda(faults, horizon, hard_stops=True, delay=0, compiled=True, base="panda_nofault.toml", diagnosis_params=None,
           accommodation_params=None):
    sc = load_scenario(REPO / "scenarios" / base)
    spec = type(sc).model_fields["faults"].annotation.__args__[0]
    upd = {"simulation": sc.simulation.model_copy(update={"horizon": horizon}),
           "plant": sc.plant.model_copy(update={"hard_stops": hard_stops}),
           "faults": [spec(**f) for f in faults]}
    if delay:
        upd["sensors"] = type(sc).model_fields["sensors"].annotation.__args__[0](delay_steps=delay)
    if diagnosis_params or accommodation_params:  # fields of the controller's [controller.diagnosis] / [controller.accommodation]
        ctl = sc.controller
        extra = {k: v for k, v in (("diagnosis", diagnosis_params), ("accommodation", accommodation_params)) if v}
        upd["controller"] = type(ctl)(kind=ctl.kind, **{**ctl.params(), **extra})
    sc = sc.model_copy(update=upd)
    setup = build(sc)
    diag = setup.controller.diagnoser
    if not compiled:
        diag.disable_compiled()
    res = run_setup(setup)
    assert diag._compiled is compiled and diag._full is compiled
    return res, setup


def _same(a, b):
    assert a.completed and b.completed and len(a.t) == len(b.t)
    da, db = a.controller_report["diagnosis"], b.controller_report["diagnosis"]
    assert da["armed_at"] == db["armed_at"] is not None
    assert da["declarations"] == db["declarations"]
    assert da["releases"] == db["releases"]
    assert a.controller_report["accommodation"] == b.controller_report["accommodation"]
    assert list(a.signals) == list(b.signals)
    worst = 0.0
    pairs = [(key, a.signals[key], b.signals[key]) for key in a.signals]
    pairs += [(key, getattr(a, key), getattr(b, key)) for key in ("q", "v", "commanded_torque", "applied_torque")]
    for key, x, y in pairs:
        assert x.shape == y.shape, key
        fin = np.isfinite(x)
        np.testing.assert_array_equal(np.isfinite(y), fin, err_msg=key)
        np.testing.assert_array_equal(y[~fin], x[~fin], err_msg=key)  # the same inf, nan (a numpy run records nan before its start)
        if fin.any():
            err = np.max(np.abs(y[fin] - x[fin])) / (1.0 + np.max(np.abs(x[fin])))
            assert err <= TOL, (key, err)
            worst = max(worst, err)
    print(f"largest relative difference {worst:.3g}")
    return da["declarations"]


CASES = {
    "jammed": (dict(faults=[dict(joint="panda_joint2", mode="jammed", start=2.0)], horizon=2.4), "lock"),
    "stuck": (dict(faults=[dict(joint="panda_joint6", mode="stuck", start=1.5)], horizon=2.5), "sensitivity"),
    "outage_free": (dict(faults=[dict(joint="panda_joint4", mode="outage", start=2.0)], horizon=2.6, hard_stops=False),
                    "sensitivity"),
    "outage_on_stop": (dict(faults=[dict(joint="panda_joint4", mode="outage", start=2.0)], horizon=2.6), "already_dead"),
    "jam_released": (dict(faults=[dict(joint="panda_joint4", mode="jammed", start=2.0, end=2.2)], horizon=2.5), "release"),
    "delayed_jam": (dict(faults=[dict(joint="panda_joint2", mode="jammed", start=2.0)], horizon=2.4, delay=2), "lock"),
    "fault_free": (dict(faults=[], horizon=2.0), None),
    # the sensitivity test on the inner controller's demand (sensitivity_command = "demand", issue 17), no tracking gate
    # (the stuck wrist's demand test stays undecided here: its command saturates 0.3 s after the fault, and a
    # saturated command's demand moves only with its cancellation; the branches are exercised, the verdict is not asserted)
    "demand_stuck": (dict(faults=[dict(joint="panda_joint6", mode="stuck", start=1.5)], horizon=2.5,
                          diagnosis_params=dict(sensitivity_command="demand"), accommodation_params=dict(track_gate="off")), "any"),
    # the tests' excitation as a fraction of each joint's torque limit (test_excitation_fraction, issue 17)
    "scaled_excitation_outage": (dict(faults=[dict(joint="panda_joint4", mode="outage", start=2.0)], horizon=2.6, hard_stops=False,
                                      diagnosis_params=dict(test_excitation_fraction=0.01)), "sensitivity"),
    "demand_delayed_outage": (dict(faults=[dict(joint="panda_joint4", mode="outage", start=2.0)], horizon=2.6, hard_stops=False,
                                   delay=2, diagnosis_params=dict(sensitivity_command="demand"), accommodation_params=dict(track_gate="off")),
                              "sensitivity"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_full_kernel_matches_numpy(case):
    kw, branch = CASES[case]
    a, sa = _panda(compiled=False, **kw)
    b, sb = _panda(compiled=True, **kw)
    decl = _same(a, b)
    rel = a.controller_report["diagnosis"]["releases"]
    if branch is None:
        assert decl == [] and rel == []
    elif branch == "lock":
        assert decl and decl[0]["test"] == "lock" and "already_dead" not in decl[0]
    elif branch == "sensitivity":
        assert decl and "test" not in decl[0]
    elif branch == "already_dead":
        assert any(d.get("already_dead") for d in decl)
    elif branch == "release":
        assert rel and rel[0]["dead_withdrawn"]
    if case in ("stuck", "demand_stuck"):  # the stuck wrist's command sits on its limit (the suspicion persists while saturated)
        lim = sb.controller.diagnoser.torque_limit
        assert np.any(np.abs(a.commanded_torque) >= lim)
    if kw.get("delay"):
        assert sb.controller.diagnoser.gains.delay_steps == kw["delay"]
    if (kw.get("diagnosis_params") or {}).get("test_excitation_fraction"):
        diag = sb.controller.diagnoser  # per joint, 1 % of the limit: not the absolute 1 N m
        np.testing.assert_array_equal(diag.test_excitation, 0.01 * diag.torque_limit)
        assert np.any(diag.test_excitation != diag.gains.excitation)
    if (kw.get("diagnosis_params") or {}).get("sensitivity_command"):
        diag = sb.controller.diagnoser
        assert diag.gains.sensitivity_command == "demand"
        # the demand differs from the applied command (the cancellation and xi_hat are taken out), so the option is exercised
        assert np.max(np.abs(diag.u_test_filtered - diag.u_filtered)) > 1e-3
    # the recorded diagnosis keeps the numpy path's keys (sensitivity, noise, locks)
    assert {"fdi_sensitivity", "fdi_noise", "fdi_locked"} <= set(b.signals)


def test_demand_is_the_implied_torque_plus_the_command_lag():
    """The identity behind docs/campaigns/arms/controllers.md ("demand" section): with the residual cancelled,
    the demand the wrapper reports, divisor (u + cancelled), equals u_f + r + divisor (u - u_f) at the sample it
    is made (a property of the cancellation c = (r - (xi - 1) u_f) / xi, checked on a closed-loop Panda run)."""
    import ppgeneric.diagnosis.residual as R

    seen = []
    orig = R.Diagnoser.command_issued

    def spy(self, t, u, cancelled=None, divisor=None):
        seen.append((np.array(u), np.array(cancelled), np.array(divisor), self.u_filtered.copy(), self.residual.copy()))
        return orig(self, t, u, cancelled, divisor)

    R.Diagnoser.command_issued = spy
    try:
        res, setup = _panda([], 1.5, diagnosis_params=dict(sensitivity_command="demand"))
    finally:
        R.Diagnoser.command_issued = orig
    assert res.completed and len(seen) > 1000
    worst, moved = 0.0, 0.0
    for u, c, xi, uf, r in seen[1:]:
        lhs = xi * (u + c)
        rhs = uf + r + xi * (u - uf)
        worst = max(worst, float(np.max(np.abs(lhs - rhs)) / (1.0 + np.max(np.abs(lhs)))))
        moved = max(moved, float(np.max(np.abs(c))))
    assert worst < 1e-12
    assert moved > 0.1  # the cancellation is not zero (the identity is not trivially 0 = 0)


def test_full_kernel_matches_numpy_on_a_light_joints_jam():
    """The lock test's per-joint floor (issue 17: min(excitation, F0 + 2 K v_s M0_ii / (1 + K dt)), under 1 N m on a
    light joint) decides the declaration of chain:3's last joint (5 N m, F0 = 0.17 N m) jammed: the same in both."""
    from ppgeneric.campaigns.robot_base import derive_base
    from ppgeneric.scenario.schema import scenario_from_dict

    rb = derive_base("chain:3:1", ".", {"horizon": 3.2, "T_d": 2.0})
    data = dict(rb.data)
    data["faults"] = [{"joint": "j3", "mode": "jammed", "start": 3.0}]
    runs = []
    for compiled in (False, True):
        setup = build(scenario_from_dict(data, rb.base_dir, "chain:3 j3 jammed"))
        diag = setup.controller.diagnoser
        if not compiled:
            diag.disable_compiled()
        runs.append(run_setup(setup))
        assert diag._compiled is compiled and diag._full is compiled
    floor = diag._lock_floor()
    assert floor[2] < 0.2 and floor[0] == diag.test_excitation[0]  # the light joint's floor, the heavy one's 1 N m
    decl = _same(*runs)
    assert decl and decl[0]["joint"] == "j3" and decl[0]["test"] == "lock" and 3.0 < decl[0]["t"] <= 3.1
