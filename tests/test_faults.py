"""Actuator faults of Table I: each mode changes the applied torque exactly, at the right times."""

from __future__ import annotations

import numpy as np
import pytest

from ppgeneric.sim.faults import MODE_CODE, MODES, Fault, FaultSchedule, intermittent_faults
from ppgeneric.sim.plant import Plant

U = np.array([7.0, -4.0, 2.5])  # a command for a three-joint arm [N m]
TIMES = np.linspace(0.0, 10.0, 1001)


def _commands(t: float) -> np.ndarray:
    """A command that changes with time, so that 'unchanged' and 'latched' differ."""
    return np.array([5.0 + np.sin(3.0 * t), -2.0 + t, 1.0 - 0.5 * t])


def _expected(t: float, u: np.ndarray, joint: int, mode: str, windows, **p) -> float:
    """Table I, written independently of faults.py."""
    active = any(a <= t < (np.inf if b is None else b) for a, b in windows)
    if not active:
        return u[joint]
    if mode == "loe":
        return p["effectiveness"] * u[joint]
    if mode == "bias":
        return u[joint] + p.get("value", 0.0) + p.get("amplitude", 0.0) * np.sin(p.get("omega", 0.0) * t)
    if mode == "outage":
        return 0.0
    if mode == "stuck":
        return p["value"]
    raise AssertionError(mode)


CASES = [
    ("loe", dict(effectiveness=0.3)),
    ("bias", dict(value=2.0)),
    ("bias", dict(value=-1.0, amplitude=0.5, omega=4.0)),
    ("bias", dict(amplitude=1.5, omega=2.0)),
    ("stuck", dict(value=-20.0)),
    ("outage", dict()),
]


@pytest.mark.parametrize("mode, params", CASES)
def test_mode_changes_torque_as_table_one_with_repeats(mode, params):
    """Several occurrences on joint 1; joints 0 and 2 untouched; exact before, during, after."""
    windows = [(1.0, 2.5), (4.0, 4.5), (7.25, None)]
    faults = FaultSchedule(3, [Fault(1, mode, a, b, **params) for a, b in windows])
    for t in TIMES:
        u = _commands(t)
        tau = faults.apply(t, u)
        assert tau[1] == pytest.approx(_expected(t, u, 1, mode, windows, **params), abs=1e-12), t
        assert tau[0] == u[0] and tau[2] == u[2]
    # boundaries: start is inclusive, end exclusive
    u = _commands(2.5)
    assert faults.apply(2.5, u)[1] == u[1]
    assert faults.apply(np.nextafter(2.5, 0), u)[1] == pytest.approx(
        _expected(np.nextafter(2.5, 0), u, 1, mode, windows, **params), abs=1e-12
    )
    assert faults.active_fault(1, 0.999) is None and faults.active_fault(1, 1.0).mode == mode


def test_faults_on_several_joints_at_once():
    faults = FaultSchedule(
        3,
        [
            Fault(0, "loe", 1.0, effectiveness=0.7),
            Fault(1, "stuck", 1.5, value=2.0),
            Fault(2, "outage", 0.5, 3.0),
        ],
    )
    np.testing.assert_array_equal(faults.apply(0.4, U), U)
    np.testing.assert_allclose(faults.apply(0.5, U), [7.0, -4.0, 0.0])
    np.testing.assert_allclose(faults.apply(1.2, U), [4.9, -4.0, 0.0])
    np.testing.assert_allclose(faults.apply(2.0, U), [4.9, 2.0, 0.0])
    np.testing.assert_allclose(faults.apply(3.0, U), [4.9, 2.0, 2.5])
    codes = [MODE_CODE["loe"], MODE_CODE["stuck"], MODE_CODE["outage"]]
    np.testing.assert_array_equal(faults.mode_codes(2.0), codes)
    np.testing.assert_array_equal(faults.mode_codes(0.0), [0, 0, 0])
    np.testing.assert_allclose(faults.true_effectiveness(2.0), [0.7, 0.0, 0.0])
    np.testing.assert_allclose(faults.true_effectiveness(3.0), [0.7, 0.0, 1.0])
    losses = faults.actuation_losses()
    summary = [(f["joint"], f["mode"], f["start"], f["end"]) for f in losses]
    assert summary == [(2, "outage", 0.5, 3.0), (1, "stuck", 1.5, None)]


def test_apply_does_not_modify_the_command():
    faults = FaultSchedule(3, [Fault(0, "outage", 0.0)])
    u = U.copy()
    tau = faults.apply(1.0, u)
    np.testing.assert_array_equal(u, U)
    assert tau[0] == 0.0
    out = np.empty(3)
    assert faults.apply(1.0, u, out=out) is out
    np.testing.assert_array_equal(out, [0.0, -4.0, 2.5])


def test_stuck_without_value_latches_command_at_fault_start():
    """Each occurrence holds the command it saw at its own start; normal again after the end."""
    faults = FaultSchedule(1, [Fault(0, "stuck", 1.0, 2.0), Fault(0, "stuck", 3.0, None)])
    assert faults.apply(0.5, np.array([10.0]))[0] == 10.0  # before: unchanged
    assert faults.apply(1.0, np.array([11.0]))[0] == 11.0  # latched at start
    assert faults.apply(1.5, np.array([-50.0]))[0] == 11.0  # held
    assert faults.apply(1.999, np.array([3.0]))[0] == 11.0
    assert faults.apply(2.0, np.array([12.0]))[0] == 12.0  # after end: normal
    assert faults.apply(3.0, np.array([13.0]))[0] == 13.0  # second occurrence latches anew
    assert faults.apply(9.0, np.array([0.0]))[0] == 13.0
    faults.reset()  # a new run forgets the latched commands
    assert faults.apply(3.5, np.array([-7.0]))[0] == -7.0
    assert faults.apply(4.0, np.array([1.0]))[0] == -7.0


def test_stuck_latch_through_plant_sees_saturated_command(two_link):
    faults = FaultSchedule(2, [Fault(0, "stuck", 1.0)])
    plant = Plant(two_link, faults=faults, torque_limit=5.0)
    assert plant.actuate(1.0, np.array([100.0, 1.0]))[0] == 5.0
    assert plant.actuate(1.1, np.array([-1.0, 1.0]))[0] == 5.0
    plant.reset()
    assert plant.actuate(1.2, np.array([-3.0, 1.0]))[0] == -3.0


def test_later_starting_overlapping_fault_wins():
    faults = FaultSchedule(1, [Fault(0, "outage", 2.0, 3.0), Fault(0, "loe", 0.0, 5.0, effectiveness=0.5)])
    u = np.array([8.0])
    assert faults.apply(1.0, u)[0] == 4.0
    assert faults.apply(2.5, u)[0] == 0.0
    assert faults.apply(3.5, u)[0] == 4.0
    assert faults.apply(5.0, u)[0] == 8.0


def test_paper_main_fault_scenario(two_link):
    """Table IV 'main': tau1 = 0.7 u1 for t >= 1 s, tau2 = 2 N m for t >= 1.5 s."""
    faults = FaultSchedule(2, [Fault(0, "loe", 1.0, effectiveness=0.7), Fault(1, "stuck", 1.5, value=2.0)])
    plant = Plant(two_link, faults=faults)
    u = np.array([10.0, 30.0])
    np.testing.assert_allclose(plant.actuate(0.99, u), [10.0, 30.0])
    np.testing.assert_allclose(plant.actuate(1.0, u), [7.0, 30.0])
    np.testing.assert_allclose(plant.actuate(1.5, u), [7.0, 2.0])
    np.testing.assert_allclose(plant.actuate(100.0, -u), [-7.0, 2.0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(joint=0, mode="broken", start=0.0), "unknown fault mode"),
        (dict(joint=0, mode="loe", start=0.0, effectiveness=1.0), "effectiveness"),
        (dict(joint=0, mode="loe", start=0.0, effectiveness=0.0), "effectiveness"),
        (dict(joint=0, mode="loe", start=-1.0, effectiveness=0.5), "start"),
        (dict(joint=0, mode="outage", start=2.0, end=2.0), "end"),
        (dict(joint=0, mode="bias", start=0.0), "bias"),
    ],
)
def test_invalid_faults_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Fault(**kwargs)


def test_fault_on_missing_joint_raises():
    with pytest.raises(ValueError, match="joint index 2"):
        FaultSchedule(2, [Fault(2, "outage", 0.0)])


def test_no_faults_is_identity():
    faults = FaultSchedule(3)
    assert not faults
    np.testing.assert_array_equal(faults.apply(1.0, U), U)
    assert set(MODES) == {"normal", "bias", "stuck", "outage", "loe", "jammed"}


# ---------------------------------------------------------------------------
# Seeded intermittent faults
# ---------------------------------------------------------------------------


def test_intermittent_faults_reproducible_and_seed_dependent():
    a = intermittent_faults(1, "loe", horizon=20.0, seed=3, rate=0.5, mean_duration=0.5, effectiveness=0.4)
    b = intermittent_faults(1, "loe", horizon=20.0, seed=3, rate=0.5, mean_duration=0.5, effectiveness=0.4)
    c = intermittent_faults(1, "loe", horizon=20.0, seed=4, rate=0.5, mean_duration=0.5, effectiveness=0.4)
    assert len(a) >= 3  # several occurrences
    assert a == b
    assert [(f.start, f.end) for f in a] != [(f.start, f.end) for f in c]
    # applied torques follow: same seed, same torques; other seed differs somewhere
    sa, sb, sc = (FaultSchedule(2, x) for x in (a, b, c))
    u = np.array([1.0, 10.0])
    ta = np.array([sa.apply(t, u)[1] for t in np.arange(0, 20, 0.01)])
    tb = np.array([sb.apply(t, u)[1] for t in np.arange(0, 20, 0.01)])
    tc = np.array([sc.apply(t, u)[1] for t in np.arange(0, 20, 0.01)])
    np.testing.assert_array_equal(ta, tb)
    assert np.any(ta != tc)
    assert set(np.unique(ta)) == {4.0, 10.0}


def test_intermittent_faults_are_well_formed():
    faults = intermittent_faults(
        0, "outage", horizon=30.0, seed=9, rate=1.0, mean_duration=0.3, start_after=2.0
    )
    assert len(faults) > 5
    for f in faults:
        assert f.joint == 0 and f.mode == "outage"
        assert 2.0 < f.start < 30.0 and f.end > f.start
    for prev, nxt in zip(faults, faults[1:]):
        assert nxt.start >= prev.end  # occurrences do not overlap
    with pytest.raises(ValueError, match="rate"):
        intermittent_faults(0, "outage", horizon=1.0, seed=0, rate=0.0)
