"""The accommodation wrapper's compiled fast path against its general path, bit for bit (issue 18).

``Accommodated`` runs its per-sample arithmetic in :mod:`ppgeneric.controllers._accommodated_kernels` and
shares the diagnoser's ``crba`` and gravity with RL-PPFTC (``Accommodated.fast``, on by default); with
``fast = False`` it runs the general numpy path, the reference. Closed-loop runs through every branch (no
fault, a dead free joint declared by the sensitivity test, a dead joint locked on its hard stop, a jammed
joint locked and released, the tracking gate before and after ``T_d`` and without it, a measurement delay,
a robot with continuous joints, the other wrappers ``ctc_fdi`` and ``rl_ppftc_oracle``, other accommodation
switches, unbound telemetry) must give identical commands, states, telemetry, declarations and reports.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import REPO, count_pinocchio_calls
from ppgeneric.api import run_setup
from ppgeneric.controllers.accommodated import Accommodated
from ppgeneric.scenario import build, load_scenario


def _setup(faults, horizon, hard_stops=True, delay=0, base="panda_nofault.toml", kind=None, diagnosis_params=None,
           accommodation_params=None, fast=True):
    sc = load_scenario(REPO / "scenarios" / base)
    spec = type(sc).model_fields["faults"].annotation.__args__[0]
    upd = {"simulation": sc.simulation.model_copy(update={"horizon": horizon}),
           "plant": sc.plant.model_copy(update={"hard_stops": hard_stops}),
           "faults": [spec(**f) for f in faults]}
    if delay:
        upd["sensors"] = type(sc).model_fields["sensors"].annotation.__args__[0](delay_steps=delay)
    ctl = sc.controller
    if kind is not None or diagnosis_params or accommodation_params:
        extra = {k: v for k, v in (("diagnosis", diagnosis_params), ("accommodation", accommodation_params)) if v}
        params = ctl.params() if kind is None else {}
        if kind == "rl_ppftc_oracle":
            extra["faults"] = [dict(f) for f in faults]
        upd["controller"] = type(ctl)(kind=kind or ctl.kind, **{**params, **extra})
    setup = build(sc.model_copy(update=upd))
    assert isinstance(setup.controller, Accommodated)
    setup.controller.fast = fast
    return setup


def _bits(x, y) -> bool:
    """Compare two arrays to the bit (also the sign of a zero and a NaN's payload)."""
    x, y = np.asarray(x), np.asarray(y)
    return x.shape == y.shape and x.dtype == y.dtype and np.ascontiguousarray(x).tobytes() == np.ascontiguousarray(y).tobytes()


def _arrays_equal(a, b) -> list[str]:
    bad = []
    xa, xb = a.arrays(), b.arrays()
    if list(xa) != list(xb):
        return ["keys"]
    bad += [key for key in xa if not _bits(xa[key], xb[key])]
    if list(a.signals) != list(b.signals):
        bad.append("signal keys")
    bad += [f"signals[{key}]" for key in a.signals if key not in b.signals or not _bits(a.signals[key], b.signals[key])]
    return bad


def _run_both(unbound=False, **kw):
    out = []
    for fast in (False, True):
        setup = _setup(fast=fast, **kw)
        if unbound:  # the loop copies the telemetry dict at every step instead of handing buffers
            setup.controller.telemetry_layout = lambda: None
        res = run_setup(setup)
        out.append((res, setup))
    (a, sa), (b, sb) = out
    assert sa.controller._plan is False
    return a, b, sa, sb


def _check(a, b):
    assert a.completed == b.completed and len(a.t) == len(b.t)
    bad = _arrays_equal(a, b)
    assert not bad, f"the fast path differs from the general path in {bad}"
    assert a.controller_report == b.controller_report
    return a.controller_report


CASES = {
    "fault_free": (dict(faults=[], horizon=2.0), None),
    "stuck": (dict(faults=[dict(joint="panda_joint6", mode="stuck", start=1.5)], horizon=2.5), "sensitivity"),
    "outage_free": (dict(faults=[dict(joint="panda_joint4", mode="outage", start=2.0)], horizon=2.6, hard_stops=False),
                    "sensitivity"),
    "outage_on_stop": (dict(faults=[dict(joint="panda_joint4", mode="outage", start=2.0)], horizon=2.6), "already_dead"),
    "jammed": (dict(faults=[dict(joint="panda_joint2", mode="jammed", start=2.0)], horizon=2.4), "lock"),
    "jam_released": (dict(faults=[dict(joint="panda_joint4", mode="jammed", start=2.0, end=2.2)], horizon=2.5), "release"),
    "delayed_jam": (dict(faults=[dict(joint="panda_joint2", mode="jammed", start=2.0)], horizon=2.4, delay=2), "lock"),
    "delayed_outage": (dict(faults=[dict(joint="panda_joint4", mode="outage", start=2.0)], horizon=2.6, hard_stops=False, delay=3),
                       "sensitivity"),
    # no tracking gate (the lock test still told the reference)
    "ungated_stuck": (dict(faults=[dict(joint="panda_joint6", mode="stuck", start=1.5)], horizon=2.5,
                           accommodation_params=dict(track_gate="off")), "any"),
    # the other accommodation switches: no residual compensation, no effectiveness division
    "plain_division_stuck": (dict(faults=[dict(joint="panda_joint6", mode="stuck", start=1.5)], horizon=2.5,
                                  accommodation_params=dict(residual_compensation=False)), "any"),
    "no_division_outage": (dict(faults=[dict(joint="panda_joint4", mode="outage", start=2.0)], horizon=2.6, hard_stops=False,
                                accommodation_params=dict(effectiveness_division=False)), "any"),
    # continuous joints (nq != nv): the error, the tangent inputs and the gravity through the manifold operations
    "kinova_outage": (dict(faults=[dict(joint="j2s6s200_joint_3", mode="outage", start=1.2)], horizon=2.0, base="kinova_nofault.toml"),
                      "sensitivity"),
    "kinova_jammed": (dict(faults=[dict(joint="j2s6s200_joint_2", mode="jammed", start=1.2)], horizon=2.0, base="kinova_nofault.toml"),
                      "lock"),
    "kinova_outage_delayed": (dict(faults=[dict(joint="j2s6s200_joint_2", mode="outage", start=1.2)], horizon=2.2,
                                   base="kinova_nofault.toml", delay=1), "any"),
    # the other wrappers of the same class: computed torque (the xi_hat test's kernel, the wrapper divides) and the oracle
    "ctc_fdi_outage": (dict(faults=[dict(joint="panda_joint4", mode="outage", start=1.0)], horizon=2.0, kind="ctc_fdi"), "any"),
    "ctc_fdi_delayed_loe": (dict(faults=[dict(joint="panda_joint2", mode="loe", effectiveness=0.3, start=1.0)], horizon=2.0,
                                 kind="ctc_fdi", delay=2), "any"),
    "oracle_stuck": (dict(faults=[dict(joint="panda_joint6", mode="stuck", start=1.5)], horizon=2.2, kind="rl_ppftc_oracle"), "any"),
    # ctc_fdi as its --robot defaults declare (issue 17 item 5): the sensitivity test, gated on a constant envelope
    "ctc_fdi_gated_stuck": (dict(faults=[dict(joint="panda_joint6", mode="stuck", start=1.0)], horizon=2.2, kind="ctc_fdi",
                                 diagnosis_params=dict(dead_test="sensitivity"),
                                 accommodation_params=dict(track_gate=0.5, envelope=0.2027100355086725)), "any"),
    "ctc_fdi_gated_outage": (dict(faults=[dict(joint="panda_joint4", mode="outage", start=1.0)], horizon=2.0, kind="ctc_fdi",
                                  diagnosis_params=dict(dead_test="sensitivity"),
                                  accommodation_params=dict(track_gate=0.5, envelope=0.2027100355086725)), "any"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_fast_path_is_the_general_path_bit_for_bit(case):
    kw, branch = CASES[case]
    a, b, sa, sb = _run_both(**kw)
    rep = _check(a, b)
    plan = sb.controller._plan
    kind = kw.get("kind")
    if kind == "rl_ppftc_oracle":
        assert plan is False  # the oracle's diagnoser is told, not compiled: the general path
    else:
        assert plan, "the fast path did not run"
        assert plan.full == (kind != "ctc_fdi" or "diagnosis_params" in kw)  # the gated ctc_fdi: the full kernel
        assert plan.share == (kind is None)  # RL-PPFTC and the diagnoser share M0, G0
    diag = rep["diagnosis"]
    decl, rel = diag["declarations"], diag["releases"]
    if branch is None:
        assert decl == [] and rel == []
    elif branch == "sensitivity":
        assert decl and "test" not in decl[0]
    elif branch == "lock":
        assert decl and decl[0]["test"] == "lock" and "already_dead" not in decl[0]
    elif branch == "already_dead":
        assert any(d.get("already_dead") for d in decl)
    elif branch == "release":
        assert rel and rel[0]["dead_withdrawn"]
    if kw.get("delay"):
        assert sb.controller.diagnoser.gains.delay_steps == kw["delay"]


def test_the_branches_are_exercised():
    """The case list reaches a repartition with a free dead joint and one with a locked joint, on both robots."""
    for case, want_locked in (("outage_free", False), ("jammed", True), ("kinova_outage", False), ("kinova_jammed", True)):
        kw, _ = CASES[case]
        setup = _setup(**kw)
        run_setup(setup)
        swaps = setup.controller.report()["accommodation"]["repartitions"]
        assert swaps and swaps[-1]["dead"], case
        assert bool(swaps[-1]["locked"]) == want_locked, case
    assert not _setup(**CASES["kinova_outage"][0]).controller.inner.dyn.flat


def test_unbound_telemetry_fast_path_is_the_general_path():
    a, b, _, sb = _run_both(unbound=True, **CASES["outage_free"][0])
    assert sb.controller._plan
    _check(a, b)


def test_a_reused_fast_controller_gives_a_bit_identical_run():
    kw, _ = CASES["jam_released"]
    setup = _setup(**kw)
    first = run_setup(setup)
    again = run_setup(setup)
    assert not _arrays_equal(first, again)
    setup.controller.fast = False  # and the general path on the same objects (the diagnoser then keeps the shared data)
    general = run_setup(setup)
    assert setup.controller._plan is False
    assert not _arrays_equal(first, general)
    assert first.controller_report == general.controller_report


@pytest.mark.parametrize("kappa", [2.0, 2.5, 3.0])
def test_nominal_envelopes_are_the_per_sample_envelopes_bit_for_bit(kappa):
    """The fast path's tracking gate before T_d: a block of samples at once, the same numbers as one by one."""
    from ppgeneric.performance import PredefinedTimeTan

    rng = np.random.default_rng(7)
    for n, T_d, dt in ((7, 1.0, 1e-3), (6, 2.0, 1e-3), (3, 0.7, 2.5e-4), (10, 1.3, 5e-4)):
        tr = PredefinedTimeTan(n, T_d, rng.uniform(0.1, 1.2, n), kappa, 0.7)
        ts = np.arange(int(T_d / dt) + 3) * dt
        block = tr.nominal_envelopes(ts)
        one = np.array([tr.nominal_envelope(t) for t in ts])
        assert _bits(block, one)
        assert np.isinf(block[0]).all() and np.isfinite(block[-1]).all()


@pytest.mark.parametrize("robot_fixture", ["panda", "two_link"])
def test_fast_partitioned_dynamics_is_the_general_one_bit_for_bit(robot_fixture, request, rng):
    """Random passive and locked masks (both together too), random states; M0 fresh in the data or not."""
    import pinocchio as pin

    from conftest import random_configuration
    from ppgeneric.controllers.accommodated import PartitionedDynamics, _FastPartitionedDynamics

    robot = request.getfixturevalue(robot_fixture)
    n = robot.nv
    for trial in range(40):
        dead = rng.random(n) < 0.4
        if not dead.any():
            dead[rng.integers(n)] = True
        locked = dead & (rng.random(n) < 0.5) if trial % 3 else np.zeros(n, dtype=bool)
        tau_p = rng.uniform(-3, 3, n)
        ref, fast = PartitionedDynamics(robot, dead, tau_p, locked), _FastPartitionedDynamics(robot, dead, tau_p, locked)
        for _ in range(3):
            q = random_configuration(robot.model, rng)
            v, a = rng.uniform(-2, 2, n), rng.uniform(-5, 5, n)
            fresh = bool(rng.integers(2))
            if fresh:  # what the wrapper's fast path promises: crba at this q already in the data
                pin.crba(fast.model, fast.data, q)
            fast.mass_fresh = fresh
            want, got = ref.inverse_dynamics(q, v, a), fast.inverse_dynamics(q, v, a)
            assert _bits(want, got) and _bits(ref.passive_acceleration, fast.passive_acceleration)


def test_the_fast_path_evaluates_m0_and_g0_once_per_sample(monkeypatch):
    """RL-PPFTC and the diagnoser share crba and the gravity (the general path evaluates each twice a sample)."""
    counted = ("crba", "computeGeneralizedGravity", "computeCoriolisMatrix", "rnea", "nonLinearEffects")
    per = {}
    for fast in (True, False):
        setup = _setup(faults=[], horizon=0.3, fast=fast)
        counts, res = count_pinocchio_calls(monkeypatch, counted, lambda: run_setup(setup))
        steps = len(res.t)
        per[fast] = {k: counts[k] / steps for k in counted}  # (the diagnoser's reset evaluates M0, C0, G0 once more)
    fast, general = per[True], per[False]
    assert fast["crba"] < 1.01 and fast["computeGeneralizedGravity"] < 1.01 and fast["computeCoriolisMatrix"] < 1.01, per
    assert fast["rnea"] == 1.0 and fast["nonLinearEffects"] == 0, per
    assert general["crba"] > 1.9 and general["computeGeneralizedGravity"] > 1.9, per
