"""Gaussian radial-basis-function features ``Omega_k(x) = exp(-||x - c_k||^2 / b^2)`` (paper eq. 11).

Centre scheme (spec section 5): every joint has its own small networks whose
input is that joint's own signals (4-D for step 1, 5-D for step 2), and all
joints share one set of ``r`` centres drawn from a scrambled Halton sequence
over a box (the paper's ``[-pi, pi]``). Each network therefore holds an
``(r, n)`` weight matrix, one column per joint, and evaluating the features
of all joints costs ``O(r n d)``: the number of weights and the cost per step
grow linearly with the number of joints ``n`` (a full grid over the stacked
``d n``-dimensional input would grow exponentially).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def _halton_cache_dir() -> Path:
    base = os.environ.get("PPGENERIC_CACHE_DIR") or os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "ppgeneric")
    return Path(base) / "halton"


_HALTON: dict[tuple[int, int, int], np.ndarray] = {}  # per process: a campaign worker builds many controllers


def halton_unit(r: int, dim: int, seed: int) -> np.ndarray:
    """``r`` points (r, dim) of scipy's seeded scrambled Halton sequence in ``[0, 1)^dim``.

    ``scipy.stats`` takes most of a second to import; the points depend only on
    ``(r, dim, seed)`` and scipy's version, so they are kept in a small cache
    file per key (``$PPGENERIC_CACHE_DIR`` or ``~/.cache/ppgeneric/halton``),
    written atomically the first time; where the cache cannot be written, they
    are computed every time. ``tests/test_rbf.py`` checks the cached points are scipy's.
    """
    key = (r, dim, int(seed))
    if key not in _HALTON:
        _HALTON[key] = _halton_unit(r, dim, int(seed))
        _HALTON[key].setflags(write=False)
    return _HALTON[key].copy()


def _halton_unit(r: int, dim: int, seed: int) -> np.ndarray:
    import scipy

    path = _halton_cache_dir() / f"scipy-{scipy.__version__}" / f"r{r}_d{dim}_s{seed}.npy"
    try:
        pts = np.load(path)
        if pts.shape == (r, dim):
            return pts
    except (OSError, ValueError):
        pass
    from scipy.stats import qmc

    pts = qmc.Halton(d=dim, scramble=True, seed=seed).random(r)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            np.save(f, pts)
        os.replace(tmp, path)
    except OSError:
        pass  # read-only home: no cache, same points
    return pts


def halton_centres(r: int, dim: int, low: float = -np.pi, high: float = np.pi, seed: int = 0) -> np.ndarray:
    """``r`` centres (r, dim) from a scrambled Halton sequence spread over ``[low, high]^dim``."""
    if r < 1 or dim < 1:
        raise ValueError(f"need r >= 1 centres of dimension >= 1, got r={r}, dim={dim}")
    if not high > low:
        raise ValueError(f"centre box needs high > low, got [{low}, {high}]")
    sample = halton_unit(int(r), int(dim), seed)
    return low + (high - low) * sample


class RBFFeatures:
    """Features of per-joint inputs at shared centres.

    Args:
        centres: (r, d) centres.
        width: ``b`` (> 0).
    """

    def __init__(self, centres: np.ndarray, width: float = 2.0) -> None:
        self.centres = np.asarray(centres, dtype=float)
        if self.centres.ndim != 2:
            raise ValueError("centres must be an (r, d) array")
        if not width > 0:
            raise ValueError(f"RBF width must be > 0, got {width}")
        self.width = float(width)
        self._inv_b2 = 1.0 / self.width**2
        self._c2 = np.einsum("kd,kd->k", self.centres, self.centres)

    @property
    def r(self) -> int:
        return self.centres.shape[0]

    @property
    def dim(self) -> int:
        return self.centres.shape[1]

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Features ``Omega`` (r, n) of the inputs ``X`` (n, d): column ``i`` for joint ``i``."""
        X = np.asarray(X, dtype=float)
        # ||x - c||^2 = |x|^2 - 2 c.x + |c|^2, without an (r, n, d) temporary
        d2 = self._c2[:, None] - 2.0 * (self.centres @ X.T) + np.einsum("id,id->i", X, X)[None, :]
        np.maximum(d2, 0.0, out=d2)
        return np.exp(-d2 * self._inv_b2)


def column_dot(W: np.ndarray, Omega: np.ndarray) -> np.ndarray:
    """Per-joint network outputs ``W[:, i] . Omega[:, i]`` (n,)."""
    return np.einsum("ki,ki->i", W, Omega)


def gram_apply(Omega: np.ndarray, W: np.ndarray, mu: float) -> np.ndarray:
    """Per joint ``(Omega_i Omega_i^T + mu I) W_i`` computed as ``Omega_i (Omega_i^T W_i) + mu W_i``.

    Never forms an r x r matrix: O(r n) work.
    """
    return Omega * column_dot(W, Omega)[None, :] + mu * W
