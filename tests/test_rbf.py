"""Gaussian RBF features (paper eq. 11), Halton centres, and the O(r n) Gram products."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from ppgeneric.controllers import rl_ppftc
from ppgeneric.controllers.controller import State
from ppgeneric.controllers.rl_ppftc import RLPPFTC, RLPPFTCGains
from ppgeneric.rbf import RBFFeatures, column_dot, gram_apply, halton_centres
from ppgeneric.reference import paper_reference


def naive_features(X: np.ndarray, centres: np.ndarray, b: float) -> np.ndarray:
    """``Omega[k, i] = exp(-||X_i - c_k||^2 / b^2)`` by plain loops."""
    r, n = len(centres), len(X)
    out = np.empty((r, n))
    for k in range(r):
        for i in range(n):
            d = X[i] - centres[k]
            out[k, i] = np.exp(-float(d @ d) / b**2)
    return out


@pytest.mark.parametrize("dim, n, b", [(4, 2, 2.0), (5, 7, 0.7), (1, 3, 5.0)])
def test_features_match_the_formula(rng, dim, n, b):
    centres = rng.uniform(-np.pi, np.pi, (23, dim))
    feat = RBFFeatures(centres, b)
    assert (feat.r, feat.dim) == (23, dim)
    X = rng.uniform(-4, 4, (n, dim))
    Om = feat(X)
    assert Om.shape == (23, n)
    np.testing.assert_allclose(Om, naive_features(X, centres, b), rtol=1e-10, atol=1e-300)
    # at a centre the feature is exactly 1 (up to the expansion's rounding), and always in (0, 1]
    Om_c = feat(centres[[3, 11]])
    np.testing.assert_allclose([Om_c[3, 0], Om_c[11, 1]], [1.0, 1.0], rtol=1e-12)
    assert np.all(Om > 0) and np.all(Om <= 1.0)


def test_features_far_away_underflow_to_zero_not_nan():
    feat = RBFFeatures(np.zeros((3, 2)), 1.0)
    Om = feat(np.array([[1e3, 0.0], [0.0, -1e8]]))
    assert np.all(np.isfinite(Om)) and np.all(Om == 0.0)


def test_features_reject_bad_arguments():
    with pytest.raises(ValueError, match="width"):
        RBFFeatures(np.zeros((3, 2)), 0.0)
    with pytest.raises(ValueError, match="width"):
        RBFFeatures(np.zeros((3, 2)), -1.0)
    with pytest.raises(ValueError, match=r"\(r, d\)"):
        RBFFeatures(np.zeros(3), 1.0)


@pytest.mark.parametrize("r, dim, low, high", [(21, 4, -np.pi, np.pi), (28, 5, -np.pi, np.pi), (200, 3, 0.5, 2.0)])
def test_halton_centres_inside_box_and_reproducible(r, dim, low, high):
    c = halton_centres(r, dim, low, high, seed=3)
    assert c.shape == (r, dim)
    assert np.all(c >= low) and np.all(c <= high)
    np.testing.assert_array_equal(c, halton_centres(r, dim, low, high, seed=3))
    assert not np.allclose(c, halton_centres(r, dim, low, high, seed=4))
    # low discrepancy: every coordinate visits both halves of the box
    mid = 0.5 * (low + high)
    assert np.all((c < mid).any(axis=0)) and np.all((c > mid).any(axis=0))
    # spread over the box, not clustered: the mean is near the centre of the box
    np.testing.assert_allclose(c.mean(axis=0), mid, atol=0.15 * (high - low))


def test_halton_centres_reject_bad_arguments():
    for kw in (dict(r=0, dim=4), dict(r=5, dim=0), dict(r=5, dim=2, low=1.0, high=1.0), dict(r=5, dim=2, low=2.0, high=1.0)):
        with pytest.raises(ValueError):
            halton_centres(**kw)


def test_column_dot_is_per_joint_inner_product(rng):
    W, Om = rng.normal(size=(17, 4)), rng.normal(size=(17, 4))
    np.testing.assert_allclose(column_dot(W, Om), [W[:, i] @ Om[:, i] for i in range(4)], rtol=1e-13)


@pytest.mark.parametrize("mu", [0.0, 2.7, 10.0])
def test_gram_apply_equals_explicit_matrix_product(rng, mu):
    r, n = 28, 5
    Om, W = rng.uniform(0, 1, (r, n)), rng.normal(size=(r, n))
    out = gram_apply(Om, W, mu)
    assert out.shape == (r, n)
    for i in range(n):
        A = np.outer(Om[:, i], Om[:, i]) + mu * np.eye(r)  # the r x r matrix: here only
        np.testing.assert_allclose(out[:, i], A @ W[:, i], rtol=1e-12, atol=1e-13)


def _peak_rss_reset() -> int | None:
    """Reset the process's peak resident set (Linux ``clear_refs``); its current size [B], or None.

    First glibc's free heap pages go back to the system (``malloc_trim``): with an mmap threshold raised
    (``mallopt``, by any library an earlier test loaded in this worker) a 72 MB temporary is served from
    freed heap memory that is still resident, and the peak does not move (the positive control then
    failed in a fresh-clone CI run, 0 B for 72 MB; reproduced with mallopt, and cured by the trim).
    """
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: nothing to trim
        pass
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return _status_bytes("VmRSS")
    except OSError:
        return None


def _status_bytes(key: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    raise KeyError(key)


BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(not rl_ppftc._HAVE_NUMBA, reason="numba missing"))]


@pytest.mark.parametrize("backend", BACKENDS)
def test_controller_step_never_forms_an_r_by_r_matrix(two_link, backend):
    """A step with r1 = r2 = 3000 allocates O(r n), far below one r x r matrix (72 MB).

    Two probes: tracemalloc (sees every numpy allocation, not numba's) and the
    process's peak resident set (sees everything, numba's kernels included).
    Each is first shown to detect an r x r temporary.
    """
    r = 3000  # r x r x 8 B = 72 MB: above glibc's largest mmap threshold, so a temporary always shows in the RSS
    ctrl = RLPPFTC(two_link, gains=RLPPFTCGains(r1=r, r2=r), torque_limit=np.inf, backend=backend)  # no anti-windup cut-off
    assert ctrl.backend == backend
    ref = paper_reference(two_link.model)
    state = State(ref.sample(0.0).q + np.array([0.2, -0.1]), np.array([0.1, 0.0]))
    ctrl.reset(0.0, state, 1e-3)
    ctrl.compute(0.0, state, ref.sample(0.0))  # warm-up (first-call caches, check_initial, JIT)
    r_by_r = r * r * 8

    def steps() -> None:
        for k in range(1, 4):
            t = k * 1e-3
            ctrl.compute(t, state, ref.sample(t))

    def outer() -> None:
        np.outer(ctrl.W_C1[:, 0], ctrl.W_C1[:, 0]).fill(1.0)  # touch the pages

    # probe 1: tracemalloc
    for fn, name in ((outer, "outer"), (steps, "steps")):
        tracemalloc.start()
        try:
            fn()
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        if name == "outer":
            assert peak >= r_by_r  # positive control
        else:
            print(f"[{backend}] traced peak of 3 steps with r = {r}: {peak / 1e3:.0f} kB (r x r: {r_by_r / 1e6:.0f} MB)")
            assert peak < r_by_r / 50

    # probe 2: peak resident set
    if _peak_rss_reset() is not None:
        for fn, name in ((outer, "outer"), (steps, "steps")):
            rss0 = _peak_rss_reset()
            fn()
            grown = _status_bytes("VmHWM") - rss0
            if name == "outer":
                assert grown >= 0.9 * r_by_r  # positive control
            else:
                print(f"[{backend}] peak RSS growth of 3 steps: {grown / 1e3:.0f} kB")
                assert grown < r_by_r / 8

    # and the weights did move (the step really ran the adaptation laws)
    assert np.linalg.norm(ctrl.W_U1) > 0 and np.linalg.norm(ctrl.W_U2) > 0
    assert np.all(ctrl.W_C1 < 0.5) and np.all(ctrl.W_A2 < 0.5)  # critics and actors decayed from 0.5


def test_cached_halton_points_are_scipys(tmp_path, monkeypatch):
    """The on-disk cache of the Halton points (cold start) returns exactly scipy's sequence, also when unwritable."""
    from scipy.stats import qmc

    from ppgeneric import rbf
    from ppgeneric.rbf import halton_unit

    monkeypatch.setattr(rbf, "_HALTON", {})  # no in-process memo: the file cache itself
    monkeypatch.setenv("PPGENERIC_CACHE_DIR", str(tmp_path / "cache"))
    want = qmc.Halton(d=5, scramble=True, seed=3).random(28)
    first = halton_unit(28, 5, 3)  # computed and written
    assert list((tmp_path / "cache").rglob("r28_d5_s3.npy"))
    rbf._HALTON.clear()
    second = halton_unit(28, 5, 3)  # read back
    np.testing.assert_array_equal(first, want)
    np.testing.assert_array_equal(second, want)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("PPGENERIC_CACHE_DIR", str(blocker))
    rbf._HALTON.clear()
    np.testing.assert_array_equal(halton_unit(28, 5, 3), want)
    halton_unit(28, 5, 3)[0, 0] = 7.0  # callers get a copy: the memo stays scipy's
    np.testing.assert_array_equal(halton_unit(28, 5, 3), want)
