"""PNG plots of a run (matplotlib, headless): tracking, errors in their envelopes, torques, weights."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..fault_modes import FAULT_MODES  # noqa: E402
from ..metrics import joint_positions  # noqa: E402
from ..sim.faults import MODES  # noqa: E402
from ..sim.loop import SimulationResult  # noqa: E402
from ..storage import atomic_path  # noqa: E402

FAULT_COLOURS = {m: f.colour for m, f in FAULT_MODES.items() if m != "normal"}


#: most points drawn per line: a longer series is drawn as the minimum and maximum of each of ``MAX_POINTS / 2``
#: equal runs of samples, in time order (at 110 dpi, several per pixel column: the same picture, peaks kept)
MAX_POINTS = 4000


def decimated(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` thinned for drawing: per run of samples its minimum and maximum, in order; gaps (NaN) kept.

    A series of at most ``max_points`` samples is returned as it is.
    """
    t, y = np.asarray(t), np.asarray(y, dtype=float)
    K = len(y)
    if K <= max_points:
        return t, y
    m = -(-K // (max_points // 2))  # samples per run
    nb = -(-K // m)
    pad = nb * m - K
    Y = np.concatenate([y, np.full(pad, np.nan)]).reshape(nb, m) if pad else y.reshape(nb, m)
    finite = np.isfinite(Y)
    lo = np.argmin(np.where(finite, Y, np.inf), axis=1)
    hi = np.argmax(np.where(finite, Y, -np.inf), axis=1)
    base = np.arange(nb) * m
    keep = [base + lo, base + hi]
    gap = ~finite
    gap[-1, m - pad:] = False  # the padding is no gap
    has_gap = gap.any(axis=1)
    if has_gap.any():
        keep.append(base[has_gap] + np.argmax(gap[has_gap], axis=1))  # one NaN per run that has one: the line breaks there
    idx = np.unique(np.concatenate(keep))
    idx = idx[idx < K]
    return t[idx], y[idx]


def _line(ax, t, y, *args, **kwargs):
    """``ax.plot`` of one series, :func:`decimated`."""
    return ax.plot(*decimated(t, y), *args, **kwargs)


#: resolution of the PNG plots [dots per inch], and the white border left around what is drawn [in]
DPI, PAD = 110, 0.1


def _outside(fig, renderer) -> bool:
    """Whether a title, label, text or legend of ``fig`` lies (partly) beyond its canvas (lines are clipped to their axes)."""
    W, H = fig.canvas.get_width_height()
    artists = list(fig.texts) + list(fig.legends)
    for ax in fig.axes:
        artists += [ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label, *ax.texts]
        if ax.get_legend() is not None:
            artists.append(ax.get_legend())
    for a in artists:
        if not a.get_visible() or (hasattr(a, "get_text") and not a.get_text()):
            continue
        bb = a.get_window_extent(renderer)
        if bb.x0 < 0 or bb.y0 < 0 or bb.x1 > W or bb.y1 > H:
            return True
    return False


def _cropped(fig, dpi: float = DPI, pad: float = PAD) -> np.ndarray | None:
    """The figure drawn once, as RGBA pixels cropped to what is drawn plus ``pad`` (None: it reaches beyond the canvas).

    What ``savefig(bbox_inches="tight")`` gives when every artist lies inside the figure, for one draw instead of
    three (a draw for the layout, the tight box, then the picture). A drawing that touches the canvas's edge, or a
    text or legend beyond it, may extend further: the caller then lets matplotlib work out the box.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import to_rgba

    fig.set_dpi(dpi)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    background = np.round(np.array(to_rgba(fig.get_facecolor())) * 255).astype(np.uint8)
    ink = np.any(rgba != background, axis=2)
    rows, cols = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    if not rows.size:
        return rgba.copy()
    H, W = ink.shape
    if rows[0] == 0 or cols[0] == 0 or rows[-1] == H - 1 or cols[-1] == W - 1 or _outside(fig, canvas.get_renderer()):
        return None
    p = int(round(pad * dpi))
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    out = np.empty((r1 - r0 + 2 * p, c1 - c0 + 2 * p, 4), dtype=np.uint8)
    out[:] = background  # the border is ``pad`` wide on every side, as matplotlib's tight box leaves it
    out[p:p + r1 - r0, p:p + c1 - c0] = rgba[r0:r1, c0:c1]
    return out


def _save(fig, path: Path) -> None:
    """``path``: the figure as a PNG, cropped to what is drawn (written atomically); the figure is closed."""
    import matplotlib.image

    pixels = _cropped(fig)
    with atomic_path(path) as tmp:
        if pixels is None:  # something reaches the canvas's edge: matplotlib's tight box (three draws)
            fig.savefig(tmp, format="png", dpi=DPI, bbox_inches="tight", pad_inches=PAD)
        else:
            matplotlib.image.imsave(tmp, pixels, format="png", dpi=DPI)
    plt.close(fig)


def _shade_faults(ax, result: SimulationResult, i: int) -> None:
    fm = result.fault_mode[:, i]
    if not np.any(fm):
        return
    t = result.t
    change = np.flatnonzero(np.diff(fm.astype(int))) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(fm)]])
    for s, e in zip(starts, ends):
        if fm[s]:
            mode = MODES[fm[s]]
            ax.axvspan(t[s], t[min(e, len(t) - 1)], color=FAULT_COLOURS.get(mode, "#cccccc"), alpha=0.15, lw=0, label=f"fault: {mode}")


def _grid(n: int, height: float = 2.0):
    fig, axes = plt.subplots(n, 1, figsize=(8, max(2.5, height * n)), sharex=True, squeeze=False)
    return fig, axes[:, 0]


def plot_tracking(path: Path, result: SimulationResult, model=None) -> None:
    fig, axes = _grid(result.n)
    q_t, q_ref_t = joint_positions(result, model)
    for i, ax in enumerate(axes):
        _line(ax, result.t, q_ref_t[:, i], "k--", lw=1, label="reference")
        _line(ax, result.t, q_t[:, i], lw=1.2, label="joint")
        _shade_faults(ax, result, i)
        ax.set_ylabel(f"{result.joint_names[i]}\n[rad]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{result.controller_name}: joint tracking")
    axes[-1].set_xlabel("t [s]")
    _save(fig, path)


def plot_errors(path: Path, result: SimulationResult, steady_from: float) -> None:
    """Errors inside their envelopes: the whole run (left) and the steady window zoomed (right)."""
    n = result.n
    fig, axes = plt.subplots(n, 2, figsize=(11, max(2.5, 2.0 * n)), sharex="col", squeeze=False, gridspec_kw={"width_ratios": [3, 2]})
    env = result.signals.get("envelope")
    t = result.t
    late = t >= steady_from - 1e-12
    for i in range(n):
        e = result.error[:, i]
        b = None if env is None else np.where(np.isfinite(env[:, i]), env[:, i], np.nan)
        for col, ax in enumerate(axes[i]):
            mask = slice(None) if col == 0 else late
            if col == 1 and not np.any(late):
                ax.set_visible(False)
                continue
            _line(ax, t[mask], e[mask], lw=1.2, label="error e")
            if b is not None:
                _line(ax, t[mask], b[mask], "r--", lw=1, label="envelope ±tan(ℵ)")
                _line(ax, t[mask], -b[mask], "r--", lw=1)
            if col == 0:
                lim = np.max(np.abs(e)) * 1.1 if len(e) else 1.0
                if b is not None and np.any(late) and np.any(np.isfinite(b[late])):
                    lim = max(lim, float(np.nanmax(b[late])) * 1.2)
                ax.set_ylim(-lim, lim)
                ax.axvline(steady_from, color="grey", lw=0.8, ls=":")
                ax.set_ylabel(f"{result.joint_names[i]}\n[rad]")
            else:
                span = float(np.max(np.abs(e[late]))) * 1.5 or 1e-6
                ax.set_ylim(-span, span)
                if b is not None and np.nanmin(b[late]) > span:
                    ax.text(0.02, 0.9, f"envelope ±{np.nanmin(b[late]):.3g} rad (off scale)", transform=ax.transAxes, fontsize=8, color="r")
            _shade_faults(ax, result, i)
            if col == 1:
                ax.set_xlim(t[late][0], t[-1])
            ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 0].set_title(f"{result.controller_name}: tracking error inside its envelope (dotted: T_d)")
    axes[0, 1].set_title(f"steady window t ≥ {steady_from:g} s (zoomed)")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    _save(fig, path)


def plot_torques(path: Path, result: SimulationResult) -> None:
    fig, axes = _grid(result.n)
    for i, ax in enumerate(axes):
        u, tau = result.commanded_torque[:, i], result.applied_torque[:, i]
        _line(ax, result.t, u, lw=1, label="commanded u")
        _line(ax, result.t, tau, lw=1, ls="--", label="applied τ")
        body = np.concatenate([u[len(u) // 20 :], tau]) if len(u) > 40 else np.concatenate([u, tau])
        lo, hi = np.percentile(body, [0.5, 99.5]) if body.size else (-1, 1)
        pad = 0.2 * max(hi - lo, 1e-3)
        ax.set_ylim(lo - pad, hi + pad)
        _shade_faults(ax, result, i)
        ax.set_ylabel(f"{result.joint_names[i]}\n[N m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{result.controller_name}: commanded vs applied torque (axis clipped to 99 % of samples)")
    axes[-1].set_xlabel("t [s]")
    _save(fig, path)


def plot_weights(path: Path, result: SimulationResult) -> None:
    W = result.signals["weight_norms"]  # (K, 6, n)
    names = ("U1", "C1", "A1", "U2", "C2", "A2")
    fig, axes = _grid(result.n)
    for i, ax in enumerate(axes):
        for k, nm in enumerate(names):
            _line(ax, result.t, W[:, k, i], lw=1, label=f"‖Θ_{nm}‖")
        ax.set_ylabel(result.joint_names[i])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    axes[0].set_title("weight norms (paper Fig. 9): identifiers U, critics C, actors A")
    axes[-1].set_xlabel("t [s]")
    _save(fig, path)


def plot_indices(path: Path, result: SimulationResult) -> None:
    fig, axes = _grid(result.n)
    for i, ax in enumerate(axes):
        _line(ax, result.t, result.signals["index1"][:, i], lw=1, label="Ξ1 = ∫ z1² + α²")
        _line(ax, result.t, result.signals["index2"][:, i], lw=1, label="Ξ2 = ∫ z2² + u²")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylabel(result.joint_names[i])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower right", fontsize=8)
    axes[0].set_title("performance indices (paper Fig. 10): integrals of non-negative terms, so never decreasing")
    axes[-1].set_xlabel("t [s]")
    _save(fig, path)


def plot_all(out: Path, result: SimulationResult, steady_from: float, model=None) -> list[Path]:
    out = Path(out)
    if len(result.t) < 2:
        return []
    written = [out / "tracking.png", out / "errors.png", out / "torques.png"]
    plot_tracking(written[0], result, model)
    plot_errors(written[1], result, steady_from)
    plot_torques(written[2], result)
    if "weight_norms" in result.signals:
        plot_weights(out / "weights.png", result)
        written.append(out / "weights.png")
    if "index1" in result.signals:
        plot_indices(out / "performance_index.png", result)
        written.append(out / "performance_index.png")
    return written
