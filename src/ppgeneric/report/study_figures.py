"""The study report's figures: |e(t)| and signed errors per joint, tracking, torques, Table V as a chart.

Each figure formats the records of a study it is given (through the report's lookups,
:class:`ppgeneric.report.study._View`); nothing here runs a simulation.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import LogLocator, NullLocator  # noqa: E402

from ..campaigns.study import Entry as Case  # noqa: E402
from ..controllers.registry import display_name as name_of  # noqa: E402
from ..storage import atomic_path  # noqa: E402
from .paper_claims import METRICS, PAPER_TABLE_V  # noqa: E402

if TYPE_CHECKING:
    from .study import _View

DPI = 80
_COLOURS = plt.get_cmap("tab10").colors


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)


def _mark_faults(ax, starts: list[tuple[float, str]]) -> None:
    for t, label in starts:
        ax.axvline(t, color="#c03030" if "stuck" in label or "outage" in label else "#e08a20", lw=0.8, ls=":")


def fig_abs_errors(path: Path, v: _View, rows: list[tuple[str, list[Case]]], title: str) -> None:
    """Rows of cases x columns of joints: |e_i(t)| of every controller on a log axis."""
    joints = v.joint_names()
    fig, axes = plt.subplots(len(rows), len(joints), figsize=(5.2 * len(joints), 2.3 * len(rows) + 0.6), sharex=True, squeeze=False)
    handles = {}
    for r, (label, cases) in enumerate(rows):
        for j, jn in enumerate(joints):
            ax = axes[r, j]
            for c in cases:
                o = v.o(c)
                if o is None or not o.ran:
                    continue
                s = o.analysis.series
                (h,) = ax.semilogy(s["t"], np.maximum(np.abs(s["error"][:, j]), 1e-6), lw=0.9, color=v.colour[c.controller], label=name_of(c.controller))
                handles[c.controller] = h
            if cases:
                _mark_faults(ax, v.fault_starts(cases[0].fault_case))
                ax.axvline(cases[0].steady_from, color="grey", lw=0.8, ls="--")
                if any(jn == d.joint for c in cases for d in v.lost(c)):
                    ax.text(0.99, 0.04, "actuation lost", transform=ax.transAxes, ha="right", fontsize=7, color="#c03030")
            ax.set_ylim(1e-6, None)
            ax.yaxis.set_major_locator(LogLocator(base=100.0, numticks=6))
            ax.yaxis.set_minor_locator(NullLocator())
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(f"|e| of {jn} [rad]", fontsize=9)
            if j == 0:
                ax.set_ylabel(label, fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.tight_layout()
    fig.legend(list(handles.values()), [name_of(k) for k in handles], loc="upper center", ncol=max(1, min(7, len(handles))), fontsize=8,
               bbox_to_anchor=(0.5, 0.0))
    fig.suptitle(title + "\n(dotted: fault starts; dashed: start of the steady window)", fontsize=9, y=1.0, va="bottom")
    _save(fig, path)


def fig_signed_errors(path: Path, v: _View, columns: list[tuple[str, list[tuple[str, Case]]]], title: str, zoom: float | None = 3.0) -> None:
    """Columns (e.g. controllers) x rows of joints: signed e_i(t) of several cases, with the controller's envelope.

    With ``zoom`` [s], each column is followed by the same curves over ``0 <= t <= zoom`` (the paper's insets).
    """
    joints = v.joint_names()
    panels = [(k, False) for k in range(len(columns))] if not zoom else [(k, z) for k in range(len(columns)) for z in (False, True)]
    fig, axes = plt.subplots(len(joints), len(panels), figsize=(4.6 * len(panels), 2.4 * len(joints) + 0.6), sharex="col", squeeze=False)
    for p_idx, (k, zoomed) in enumerate(panels):
        col_title, lines = columns[k]
        if zoomed:
            col_title = f"{col_title}: first {zoom:g} s"
        for j, jn in enumerate(joints):
            ax = axes[j, p_idx]
            peak_late = 0.0
            for n, (label, c) in enumerate(lines):
                o = v.o(c)
                if o is None or not o.ran:
                    continue
                s = o.analysis.series
                colour = _COLOURS[n % len(_COLOURS)]
                ax.plot(s["t"], s["error"][:, j], lw=1.0, color=colour, label=label)
                if "envelope" in s:
                    b = np.where(np.isfinite(s["envelope"][:, j]), s["envelope"][:, j], np.nan)
                    ax.plot(s["t"], b, lw=0.7, ls="--", color=colour)
                    ax.plot(s["t"], -b, lw=0.7, ls="--", color=colour)
                peak_late = max(peak_late, float(np.max(np.abs(s["error"][:, j]))))
            if lines:
                _mark_faults(ax, v.fault_starts(lines[0][1].fault_case))
            ax.set_ylim(-1.1 * peak_late - 1e-3, 1.1 * peak_late + 1e-3)
            if zoomed:
                ax.set_xlim(0.0, zoom)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_title(col_title, fontsize=9)
                ax.legend(fontsize=7, loc="upper right")
            if p_idx == 0:
                ax.set_ylabel(f"e of {jn} [rad]", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title + "\n(dashed: each run's own envelope ±tan ℵ(t), where it has one; dotted: fault starts)", fontsize=9, y=1.02)
    _save(fig, path)


def fig_tracking(path: Path, v: _View, lines: list[tuple[str, Case]], title: str) -> None:
    joints = v.joint_names()
    fig, axes = plt.subplots(len(joints), 1, figsize=(8, 2.4 * len(joints) + 0.5), sharex=True, squeeze=False)
    for j, jn in enumerate(joints):
        ax = axes[j, 0]
        ref_done = False
        for n, (label, c) in enumerate(lines):
            o = v.o(c)
            if o is None or not o.ran:
                continue
            s = o.analysis.series
            if not ref_done:
                ax.plot(s["t"], s["q_ref"][:, j], "k--", lw=1.0, label="reference q_d")
                ref_done = True
            ax.plot(s["t"], s["q"][:, j], lw=1.0, color=_COLOURS[n % len(_COLOURS)], label=label)
        if lines:
            _mark_faults(ax, v.fault_starts(lines[0][1].fault_case))
        ax.set_ylabel(f"{jn} [rad]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[0, 0].set_title(title, fontsize=9)
    axes[-1, 0].set_xlabel("t [s]")
    _save(fig, path)


def fig_torques(path: Path, v: _View, rows: list[tuple[str, Case]], title: str) -> None:
    joints = v.joint_names()
    fig, axes = plt.subplots(len(rows), len(joints), figsize=(5.2 * len(joints), 2.2 * len(rows) + 0.5), sharex=True, squeeze=False)
    for r, (label, c) in enumerate(rows):
        o = v.o(c)
        for j, jn in enumerate(joints):
            ax = axes[r, j]
            if o is not None and o.ran:
                s = o.analysis.series
                u, tau = s["commanded_torque"][:, j], s["applied_torque"][:, j]
                ax.plot(s["t"], u, lw=0.9, label="commanded u")
                ax.plot(s["t"], tau, lw=0.9, ls="--", label="applied τ")
                body = np.concatenate([u[len(u) // 20 :], tau[len(tau) // 20 :]]) if len(u) > 40 else np.concatenate([u, tau])
                lo, hi = np.percentile(body, [0.5, 99.5]) if body.size else (-1.0, 1.0)
                pad = 0.2 * max(hi - lo, 1e-3)
                ax.set_ylim(lo - pad, hi + pad)
                _mark_faults(ax, v.fault_starts(c.fault_case))
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(f"{jn} [N m]", fontsize=9)
            if j == 0:
                ax.set_ylabel(label, fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title + "\n(axes clipped to 99 % of the samples after the first 5 %: the initial command is far larger)", fontsize=9, y=1.03)
    _save(fig, path)


def fig_table_v(path: Path, v: _View, cases: list[Case], title: str) -> None:
    """Bars of the steady-window Table V: all joints, actuated joints, and the paper's claims."""
    ctrls = [c.controller for c in cases]
    panels = [("ours, all joints", "all"), ("ours, actuated joints only", "actuated")]
    paper = [c for c in ctrls if c in PAPER_TABLE_V]
    n_pan = len(panels) + (1 if paper else 0)
    fig, axes = plt.subplots(1, n_pan, figsize=(5.0 * n_pan, 3.6), squeeze=False)
    width = 0.2
    for p, (ptitle, joints) in enumerate(panels):
        ax = axes[0, p]
        x = np.arange(len(cases))
        for k, metric in enumerate(METRICS):
            vals = [v.stat(c, joints, "steady", metric) for c in cases]
            ax.bar(x + (k - 1.5) * width, np.where(np.isfinite(vals), vals, np.nan), width, label=metric, color=_COLOURS[k])
        ax.set_xticks(x, [name_of(c) for c in ctrls], rotation=30, fontsize=8)
        ax.set_yscale("log")
        ax.yaxis.set_minor_locator(NullLocator())
        ax.set_title(ptitle, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        ax.set_ylabel("TE statistic, steady window [rad]")
    if paper:
        ax = axes[0, -1]
        x = np.arange(len(paper))
        for k, metric in enumerate(METRICS):
            ax.bar(x + (k - 1.5) * width, [PAPER_TABLE_V[c][metric] for c in paper], width, color=_COLOURS[k], hatch="//", edgecolor="white", label=metric)
        ax.set_xticks(x, [name_of(c) for c in paper], rotation=30, fontsize=8)
        ax.set_yscale("log")
        ax.yaxis.set_minor_locator(NullLocator())
        ax.set_title("the paper's claims (Table V; not our runs)", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        lims = [a.get_ylim() for a in axes[0]]
        lo, hi = min(lo for lo, _ in lims), max(hi for _, hi in lims)
        for a in axes[0]:
            a.set_ylim(lo, hi)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=4, fontsize=8, bbox_to_anchor=(0.5, 0.0))
    fig.suptitle(title, fontsize=9)
    _save(fig, path)


# --------------------------------------------------------------------------- tables


