"""Prescribed performance: the angle of eq. 6 and the transformations behind the envelopes.

Every derivative is checked against central finite differences and every value
against the spec's closed forms written out here (spec sections 3-4), not
against the module's own helpers.
"""

from __future__ import annotations

import numpy as np
import pytest

from ppgeneric.performance import ExponentialFunnel, Identity, PredefinedTimeAngle, PredefinedTimeTan

HALF_PI = np.pi / 2
FD = 1e-6  # finite-difference step [s] or [rad]

#: (T_d [s], aleph_inf [rad], kappa) spanning the paper's case and its sweep
ANGLES = [(2.0, 0.78, 2.0), (5.0, 0.3, 1.5), (0.5, 1.2, 3.0), (2.0, np.array([0.2, 0.78]), 2.0)]


def aleph_closed_form(t: float, T_d: float, a_inf, kappa: float):
    """Spec section 3, written out independently."""
    a_inf = np.asarray(a_inf, dtype=float)
    if t >= T_d:
        return a_inf + 0.0
    return (HALF_PI - a_inf) * ((T_d - t) / T_d) ** kappa + a_inf


def z1_closed_form(e, aleph):
    """Spec eq. 8: ``z1 = tan(pi/(2 aleph) arctan e)``."""
    return np.tan(np.pi / (2 * aleph) * np.arctan(e))


def trajectory(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Return a smooth two-joint error and its exact derivative, inside the paper's envelope."""
    e = np.array([1.2 * np.exp(-t) * np.cos(3 * t), -0.8 * np.exp(-1.5 * t) * np.sin(2 * t + 0.4)])
    de = np.array(
        [
            1.2 * np.exp(-t) * (-np.cos(3 * t) - 3 * np.sin(3 * t)),
            -0.8 * np.exp(-1.5 * t) * (-1.5 * np.sin(2 * t + 0.4) + 2 * np.cos(2 * t + 0.4)),
        ]
    )
    return e, de


# ---------------------------------------------------------------------------
# The performance angle aleph(t), eq. 6
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("T_d, a_inf, kappa", ANGLES)
def test_angle_starts_at_half_pi_and_matches_eq6(T_d, a_inf, kappa):
    ang = PredefinedTimeAngle(T_d, a_inf, kappa)
    np.testing.assert_allclose(ang.value(0.0), np.full(np.shape(a_inf), HALF_PI), rtol=0, atol=1e-15)
    for t in np.linspace(0.0, 2 * T_d, 37):
        np.testing.assert_allclose(ang.value(t), aleph_closed_form(t, T_d, a_inf, kappa), rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("T_d, a_inf, kappa", ANGLES)
def test_angle_monotone_and_constant_after_T_d(T_d, a_inf, kappa):
    ang = PredefinedTimeAngle(T_d, a_inf, kappa)
    ts = np.linspace(0.0, 3 * T_d, 3001)
    values = np.array([np.atleast_1d(ang.value(t)) for t in ts])
    assert np.all(np.diff(values, axis=0) <= 0.0), "aleph must be monotone non-increasing"
    after = ts >= T_d
    np.testing.assert_array_equal(values[after], np.broadcast_to(np.atleast_1d(a_inf), values[after].shape))
    assert np.all(values[~after] > np.atleast_1d(a_inf)), "aleph reaches aleph_inf only at T_d"
    for t in ts[after][::100]:
        np.testing.assert_array_equal(ang.derivative(t), np.zeros(np.shape(a_inf)))


@pytest.mark.parametrize("T_d, a_inf, kappa", ANGLES)
def test_angle_derivative_matches_central_differences(T_d, a_inf, kappa):
    ang = PredefinedTimeAngle(T_d, a_inf, kappa)
    for t in np.linspace(0.01 * T_d, 0.99 * T_d, 41):
        fd = (ang.value(t + FD) - ang.value(t - FD)) / (2 * FD)
        np.testing.assert_allclose(ang.derivative(t), fd, rtol=1e-6, atol=1e-9)
        assert np.all(ang.derivative(t) < 0)


@pytest.mark.parametrize("kappa", [1.5, 2.0, 3.0])
def test_angle_is_C1_at_T_d(kappa):
    T_d, a_inf = 2.0, 0.78
    ang = PredefinedTimeAngle(T_d, a_inf, kappa)
    # value continuity from the left
    assert abs(ang.value(T_d - 1e-9) - a_inf) < 1e-12
    assert ang.value(T_d) == a_inf
    # one-sided difference quotients: right is exactly 0, left tends to 0 like eps^(kappa-1)
    right = (ang.value(T_d + FD) - ang.value(T_d)) / FD
    assert right == 0.0
    slopes = []
    for eps in (1e-2, 1e-3, 1e-4):
        left = (ang.value(T_d) - ang.value(T_d - eps)) / eps
        slopes.append(abs(float(left)))
        # the analytic derivative just before T_d agrees and is small too
        assert abs(float(ang.derivative(T_d - eps))) <= 2 * kappa * (HALF_PI - a_inf) * (eps / T_d) ** (kappa - 1) / T_d
    assert slopes[-1] < 1e-2
    # and it really shrinks (a kink, kappa = 1, would give a constant slope)
    assert slopes[1] / slopes[0] == pytest.approx(10.0 ** -(kappa - 1), rel=0.05)
    assert slopes[2] / slopes[1] == pytest.approx(10.0 ** -(kappa - 1), rel=0.05)


@pytest.mark.parametrize("kappa", [1.0, 0.5, 0.0, -2.0])
def test_angle_rejects_kappa_at_most_one(kappa):
    with pytest.raises(ValueError, match="kappa"):
        PredefinedTimeAngle(2.0, 0.78, kappa)
    with pytest.raises(ValueError, match="kappa"):
        PredefinedTimeTan(2, 2.0, 0.78, kappa)


@pytest.mark.parametrize("T_d", [0.0, -1.0, np.nan, np.inf])
def test_angle_rejects_bad_T_d(T_d):
    with pytest.raises(ValueError, match="T_d"):
        PredefinedTimeAngle(T_d, 0.78, 2.0)
    with pytest.raises(ValueError, match="T_d"):
        PredefinedTimeTan(2, T_d)


@pytest.mark.parametrize("a_inf", [0.0, -0.1, HALF_PI, 2.0, [0.5, HALF_PI], [0.5, 0.0]])
def test_angle_rejects_aleph_inf_outside_open_interval(a_inf):
    with pytest.raises(ValueError, match="aleph_inf"):
        PredefinedTimeAngle(2.0, np.asarray(a_inf, dtype=float), 2.0)
    with pytest.raises(ValueError, match="aleph_inf"):
        PredefinedTimeTan(2, 2.0, a_inf)


# ---------------------------------------------------------------------------
# The paper's tan transformation, eqs. 7-10
# ---------------------------------------------------------------------------


@pytest.fixture
def tan_tr() -> PredefinedTimeTan:
    """Two joints with different steady angles, T_d = 2 s, kappa = 2, the spec's 90 % clamp."""
    return PredefinedTimeTan(2, T_d=2.0, aleph_inf=np.array([0.78, 0.5]), kappa=2.0)


def test_tan_envelope_is_tan_of_angle(tan_tr):
    assert np.all(np.isinf(tan_tr.envelope(0.0)))
    for t in (0.3, 1.0, 1.99, 2.0, 7.0):
        al = aleph_closed_form(t, 2.0, [0.78, 0.5], 2.0)
        np.testing.assert_allclose(tan_tr.envelope(t), np.tan(al), rtol=1e-13)
    np.testing.assert_allclose(tan_tr.envelope(5.0), np.tan([0.78, 0.5]), rtol=1e-14)


def test_tan_values_match_eq8_and_inverse_round_trips(tan_tr, rng):
    for t in (0.0, 0.4, 1.5, 2.0, 6.0):
        bound = np.minimum(tan_tr.envelope(t), 50.0)
        for _ in range(20):
            e = rng.uniform(-0.89, 0.89, 2) * bound
            out = tan_tr(t, e)
            al = aleph_closed_form(t, 2.0, [0.78, 0.5], 2.0)
            np.testing.assert_allclose(out.z1, z1_closed_form(e, al), rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(out.angle, al, rtol=1e-14)
            assert not out.clamped.any() and not out.violated.any()
            np.testing.assert_allclose(tan_tr.inverse(t, out.z1), e, rtol=1e-10, atol=1e-13)
            z_max = z1_closed_form(0.89 * bound, al)  # z1 of the largest unclamped error
            z = rng.uniform(-1.0, 1.0, 2) * z_max
            np.testing.assert_allclose(tan_tr(t, tan_tr.inverse(t, z)).z1, z, rtol=1e-9, atol=1e-12)
    # sign and zero are preserved: z1(0) = 0, odd in e
    np.testing.assert_array_equal(tan_tr(1.0, np.zeros(2)).z1, np.zeros(2))
    e = np.array([0.3, -0.2])
    np.testing.assert_allclose(tan_tr(1.0, -e).z1, -tan_tr(1.0, e).z1, rtol=1e-15)


def test_tan_varpi_and_h_match_partial_derivatives_and_closed_forms(tan_tr, rng):
    a_inf = np.array([0.78, 0.5])
    for t in (0.1, 0.7, 1.3, 1.9, 3.0):
        bound = np.minimum(tan_tr.envelope(t), 20.0)
        e = rng.uniform(-0.8, 0.8, 2) * bound
        out = tan_tr(t, e)
        # varpi = dz1/de at fixed t, h = -dz1/dt at fixed e
        dz_de = (tan_tr(t, e + FD).z1 - tan_tr(t, e - FD).z1) / (2 * FD)
        dz_dt = (tan_tr(t + FD, e).z1 - tan_tr(t - FD, e).z1) / (2 * FD)
        np.testing.assert_allclose(out.varpi, dz_de, rtol=1e-6)
        np.testing.assert_allclose(out.h, -dz_dt, rtol=1e-5, atol=1e-8)
        # the spec's closed forms (eqs. 9-10)
        al = aleph_closed_form(t, 2.0, a_inf, 2.0)
        dal = -2.0 * (HALF_PI - a_inf) * ((2.0 - t) / 2.0) / 2.0 if t < 2.0 else np.zeros(2)
        sec2 = 1.0 / np.cos(np.pi * np.arctan(e) / (2 * al)) ** 2
        np.testing.assert_allclose(out.varpi, np.pi / (2 * al * (1 + e**2)) * sec2, rtol=1e-12)
        np.testing.assert_allclose(out.h, np.pi * dal * np.arctan(e) / (2 * al**2) * sec2, rtol=1e-12, atol=1e-15)
        if t >= 2.0:
            np.testing.assert_array_equal(out.h, np.zeros(2))


def test_tan_z1_dot_along_a_smooth_trajectory(tan_tr):
    """``z1' = varpi e' - h`` against a central difference of ``t -> z1(t, e(t))``."""
    checked = 0
    for t in np.linspace(0.05, 4.0, 80):
        e, de = trajectory(t)
        out = tan_tr(t, e)
        assert np.all(np.abs(e) < tan_tr.clamp_fraction * out.bound), "the test trajectory must stay unclamped"
        assert not out.clamped.any()
        fd = (tan_tr(t + FD, trajectory(t + FD)[0]).z1 - tan_tr(t - FD, trajectory(t - FD)[0]).z1) / (2 * FD)
        np.testing.assert_allclose(out.varpi * de - out.h, fd, rtol=1e-5, atol=1e-7)
        checked += 1
    assert checked == 80


@pytest.mark.parametrize("clamp_fraction", [0.9, 0.5, 0.98])
@pytest.mark.parametrize("t", [0.5, 2.0, 6.0])
def test_tan_error_at_or_over_envelope_is_clamped_never_nan(t, clamp_fraction):
    tr = PredefinedTimeTan(2, T_d=2.0, aleph_inf=np.array([0.78, 0.5]), clamp_fraction=clamp_fraction)
    bound = tr.envelope(t)
    al = aleph_closed_form(t, 2.0, [0.78, 0.5], 2.0)
    z_clamp = z1_closed_form(clamp_fraction * bound, al)
    for factor in (1.0, 1.0001, 1.5, 10.0, 1e6):
        for sign in (1.0, -1.0):
            e = sign * factor * bound
            out = tr(t, e)
            for name in ("z1", "varpi", "h"):
                assert np.all(np.isfinite(getattr(out, name))), f"{name} not finite at |e| = {factor} x envelope"
            assert out.clamped.all() and out.violated.all()
            np.testing.assert_allclose(out.z1, sign * z_clamp, rtol=1e-12)
            np.testing.assert_allclose(out.varpi, tr(t, sign * clamp_fraction * bound).varpi, rtol=1e-12)
    # between the clamp and the envelope: clamped, not (yet) a violation
    e = 0.5 * (1 + clamp_fraction) * bound
    out = tr(t, e)
    assert out.clamped.all() and not out.violated.any()
    np.testing.assert_allclose(out.z1, z_clamp, rtol=1e-12)
    # inside the clamp: untouched
    out = tr(t, 0.99 * clamp_fraction * bound)
    assert not out.clamped.any() and not out.violated.any()
    # the rest of the joints are not affected by one joint's violation
    out = tr(t, np.array([3.0 * bound[0], 0.1 * bound[1]]))
    np.testing.assert_array_equal(out.clamped, [True, False])
    np.testing.assert_allclose(out.z1[1], z1_closed_form(0.1 * bound[1], al[1]), rtol=1e-12)


def test_tan_unbounded_at_start_accepts_any_initial_error():
    tr = PredefinedTimeTan(2, T_d=2.0)
    tr.check_initial(np.array([1e3, -50.0]))
    out = tr(0.0, np.array([1e3, -50.0]))
    assert not out.clamped.any() and not out.violated.any()
    np.testing.assert_allclose(out.z1, [1e3, -50.0], rtol=1e-9)  # aleph(0) = pi/2: z1 = e


@pytest.mark.parametrize("f", [0.0, 1.0, 1.2, -0.5])
def test_clamp_fraction_outside_unit_interval_rejected(f):
    with pytest.raises(ValueError, match="clamp_fraction"):
        PredefinedTimeTan(2, 2.0, clamp_fraction=f)
    with pytest.raises(ValueError, match="clamp_fraction"):
        ExponentialFunnel(2, clamp_fraction=f)


# ---------------------------------------------------------------------------
# The classic exponential funnel (PPFTC baseline)
# ---------------------------------------------------------------------------


@pytest.fixture
def funnel() -> ExponentialFunnel:
    return ExponentialFunnel(2, rho0=np.array([2.1, 1.8]), rho_inf=np.array([np.tan(0.78), 0.5]), rate=3.9)


def rho_closed_form(t: float) -> np.ndarray:
    rho0, rho_inf = np.array([2.1, 1.8]), np.array([np.tan(0.78), 0.5])
    return (rho0 - rho_inf) * np.exp(-3.9 * t) + rho_inf


def test_funnel_envelope_and_values(funnel, rng):
    for t in (0.0, 0.2, 1.0, 5.0):
        np.testing.assert_allclose(funnel.envelope(t), rho_closed_form(t), rtol=1e-14)
        e = rng.uniform(-0.85, 0.85, 2) * rho_closed_form(t)
        out = funnel(t, e)
        np.testing.assert_allclose(out.z1, np.arctanh(e / rho_closed_form(t)), rtol=1e-12)
        np.testing.assert_allclose(out.bound, rho_closed_form(t), rtol=1e-14)
        assert not out.clamped.any() and not out.violated.any()
        # varpi = dz1/de, h = -dz1/dt at fixed e
        dz_de = (funnel(t, e + FD).z1 - funnel(t, e - FD).z1) / (2 * FD)
        np.testing.assert_allclose(out.varpi, dz_de, rtol=1e-6)
        if t > 0:
            dz_dt = (funnel(t + FD, e).z1 - funnel(t - FD, e).z1) / (2 * FD)
            np.testing.assert_allclose(out.h, -dz_dt, rtol=1e-5, atol=1e-8)
    ts = np.linspace(0, 5, 200)
    assert np.all(np.diff([funnel.envelope(t) for t in ts], axis=0) < 0)


def test_funnel_z1_dot_along_a_smooth_trajectory(funnel):
    for t in np.linspace(0.05, 4.0, 60):
        e, de = trajectory(t)
        out = funnel(t, e)
        assert not out.clamped.any(), "the test trajectory must stay inside 90 % of the funnel"
        fd = (funnel(t + FD, trajectory(t + FD)[0]).z1 - funnel(t - FD, trajectory(t - FD)[0]).z1) / (2 * FD)
        np.testing.assert_allclose(out.varpi * de - out.h, fd, rtol=1e-5, atol=1e-7)


def test_funnel_check_initial_refuses_errors_outside_rho0(funnel):
    funnel.check_initial(np.array([2.09, -1.79]))
    for e0 in (np.array([2.1, 0.0]), np.array([0.0, -1.8]), np.array([-1.4, 0.2]) * 2):
        with pytest.raises(ValueError, match="funnel"):
            funnel.check_initial(e0)
    with pytest.raises(ValueError, match=r"joint\(s\) \[1\]"):
        funnel.check_initial(np.array([0.0, 5.0]))


def test_funnel_error_over_envelope_is_clamped(funnel):
    for t in (0.0, 0.5, 3.0):
        rho = rho_closed_form(t)
        for factor in (1.0, 2.0, 1e6):
            out = funnel(t, -factor * rho)
            assert all(np.all(np.isfinite(x)) for x in (out.z1, out.varpi, out.h))
            assert out.clamped.all() and out.violated.all()
            np.testing.assert_allclose(out.z1, -np.arctanh(0.9), rtol=1e-12)


@pytest.mark.parametrize("kw", [dict(rho_inf=0.0), dict(rho0=0.5, rho_inf=1.0), dict(rate=0.0), dict(rate=-1.0)])
def test_funnel_rejects_bad_parameters(kw):
    with pytest.raises(ValueError):
        ExponentialFunnel(2, **kw)


# ---------------------------------------------------------------------------
# No transformation (RL-NN baseline)
# ---------------------------------------------------------------------------


def test_identity_is_the_error_itself():
    tr = Identity(2)
    tr.check_initial(np.array([1e6, -1e6]))
    for t in (0.0, 1.0, 10.0):
        e, de = trajectory(t)
        out = tr(t, e)
        np.testing.assert_array_equal(out.z1, e)
        np.testing.assert_array_equal(out.varpi, np.ones(2))
        np.testing.assert_array_equal(out.h, np.zeros(2))
        assert np.all(np.isinf(out.bound)) and np.all(np.isinf(tr.envelope(t)))
        fd = (tr(t + FD, trajectory(t + FD)[0]).z1 - tr(t - FD, trajectory(t - FD)[0]).z1) / (2 * FD)
        np.testing.assert_allclose(out.varpi * de - out.h, fd, rtol=1e-6, atol=1e-9)
    out = tr(1.0, np.array([1e6, -1e9]))
    assert not out.clamped.any() and not out.violated.any()
    np.testing.assert_array_equal(out.z1, [1e6, -1e9])
    # z1 is a copy: the caller's error array is not aliased
    e = np.array([0.1, 0.2])
    tr(0.0, e).z1[0] = 5.0
    assert e[0] == 0.1
