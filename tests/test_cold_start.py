"""Cold start (issue 18): a run imports nothing it does not use; CSV and plots are cheap and unchanged in content and look."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("trimesh", "scipy.spatial", "matplotlib", "dask", "distributed", "pandas", "meshcat")


def _modules_after(code: str) -> list[str]:
    script = code + "\nimport sys, json\nprint(json.dumps(sorted(sys.modules)))\n"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, cwd=REPO).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_a_run_without_a_results_folder_imports_no_mesh_plot_or_campaign_stack():
    mods = _modules_after("from ppgeneric.api import run\nr = run('scenarios/paper_2dof_nofault.toml', horizon=0.05)\n"
                          "assert r.result.completed")
    heavy = [m for m in mods if m.split(".")[0] in {h.split(".")[0] for h in HEAVY} and (m in HEAVY or m.split(".")[0] != "scipy")]
    assert not heavy, f"imported though unused: {heavy[:10]}"
    assert "yourdfpy" in mods  # the URDF is still read by yourdfpy


def test_the_cli_parser_imports_no_plot_mesh_or_campaign_stack():
    mods = _modules_after("from ppgeneric.cli.main import build_parser\nbuild_parser()")
    assert not [m for m in mods if m.split(".")[0] in ("trimesh", "matplotlib", "distributed", "dask", "pandas")]


def test_yourdfpy_still_reaches_the_real_trimesh_when_a_scene_is_built():
    code = ("import ppgeneric.model, yourdfpy, sys\n"
            "assert 'trimesh' not in sys.modules\n"
            "u = yourdfpy.URDF.load('urdf/two_link.urdf', build_scene_graph=True, load_meshes=False)\n"
            "import trimesh\n"
            "assert isinstance(u.scene, trimesh.Scene) and yourdfpy.urdf.trimesh.Scene is trimesh.Scene\n")
    mods = _modules_after(code)
    assert "trimesh.scene.scene" in mods


def test_the_animation_page_imports_no_trimesh_and_pinocchio_visualize_still_loads_whole(tmp_path):
    """animation.html needs Pinocchio's meshcat visualizer only, not the package's viser one (trimesh, scipy.spatial)."""
    page = tmp_path / "animation.html"
    code = ("import sys\n"
            "from ppgeneric.api import run\n"
            "from ppgeneric.viz.static import export_static_html\n"
            "r = run('scenarios/paper_2dof_nofault.toml', horizon=0.2)\n"
            f"export_static_html(r.setup.robot, r.result.t, r.result.q, {str(page)!r})\n"
            "assert 'trimesh' not in sys.modules and 'scipy.spatial' not in sys.modules, 'the page imported the mesh stack'\n"
            "import pinocchio.visualize as pv\n"
            "from ppgeneric.viz.geometry import pinocchio_meshcat\n"
            "assert pv.MeshcatVisualizer is pinocchio_meshcat().MeshcatVisualizer and hasattr(pv, 'GepettoVisualizer')\n")
    mods = _modules_after(code)
    assert "pinocchio.visualize.meshcat_visualizer" in mods and "meshcat" in mods
    assert page.stat().st_size > 10_000 and b"three" in page.read_bytes().lower()


def test_csv_text_is_exactly_what_numpy_savetxt_writes():
    from ppgeneric.report.results import csv_text

    rng = np.random.default_rng(3)
    data = rng.standard_normal((257, 7)) * 10.0 ** rng.integers(-12, 12, (257, 7))
    data[3, 2], data[5, 1], data[7, 0] = np.nan, np.inf, -0.0
    names = [f"c{i}" for i in range(7)]
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    assert csv_text(names, data) == buf.getvalue()


def test_decimated_series_keep_every_runs_extremes_and_gaps():
    from ppgeneric.report.plots import decimated

    t = np.arange(20001) * 1e-3
    y = np.sin(7 * t) + 0.01 * np.random.default_rng(0).standard_normal(t.size)
    y[100] = 5.0  # one spike
    y[9000:9003] = np.nan  # a gap
    td, yd = decimated(t, y, 4000)
    assert len(td) <= 4000 + 10 and np.all(np.diff(td) > 0)
    assert np.nanmax(yd) == 5.0 and np.nanmin(yd) == np.nanmin(y)
    assert np.isnan(yd).any()  # the line still breaks at the gap
    m = -(-len(y) // 2000)
    for b in range(0, len(y), m):  # every run's minimum and maximum are drawn
        seg = y[b:b + m]
        if np.isfinite(seg).any():
            assert np.nanmax(seg) in yd and np.nanmin(seg) in yd
    short_t, short_y = decimated(t[:300], y[:300], 4000)
    assert short_y is not None and np.array_equal(short_y, y[:300])


def test_decimated_plots_look_like_the_full_ones(tmp_path, monkeypatch):
    import matplotlib.image as mpimg

    from ppgeneric.api import run
    from ppgeneric.report import plots

    r = run(str(REPO / "scenarios" / "paper_2dof.toml"), horizon=10.0)
    assert len(r.result.t) > 2 * plots.MAX_POINTS  # the thin plot really is thinned
    plots.plot_torques(tmp_path / "thin.png", r.result)
    monkeypatch.setattr(plots, "MAX_POINTS", 10**9)
    monkeypatch.setattr(plots.decimated, "__defaults__", (10**9,))
    plots.plot_torques(tmp_path / "full.png", r.result)
    a, b = mpimg.imread(tmp_path / "thin.png"), mpimg.imread(tmp_path / "full.png")
    assert a.shape == b.shape
    differ = np.mean(np.any(np.abs(a - b) > 0.25, axis=-1))
    assert differ < 0.01, f"{100 * differ:.2f} % of the pixels differ"



def test_the_progress_bar_restarts_its_clock_after_the_first_step(monkeypatch):
    """The first step loads (on a fresh clone: compiles) the kernels; the bar's rate and ETA leave it out."""
    import tqdm

    from ppgeneric.api import run
    from ppgeneric.sim import loop

    seen = []
    real = loop._advance

    def spy(bar, k):
        before = bar.start_t
        real(bar, k)
        seen.append((k, bar.n, bar.start_t > before, bar.desc))

    monkeypatch.setattr(loop, "_advance", spy)
    monkeypatch.setattr(tqdm.std.tqdm, "__init__", _slow_init(tqdm.std.tqdm.__init__))
    run(str(REPO / "scenarios" / "paper_2dof_nofault.toml"), horizon=0.5, progress=True)
    k0, n0, restarted, desc = seen[0]
    assert (k0, n0) == (0, 1) and restarted and "first step" not in desc
    assert all(not r for _, _, r, _ in seen[1:]) and seen[-1][1] == 1 + 200 * (len(seen) - 1)


def _slow_init(init):
    """tqdm's __init__, then a pause standing for the kernels' loading, so that a restarted clock is visible."""
    import time

    def wrapped(self, *a, **kw):
        init(self, *a, **kw)
        time.sleep(0.05)

    return wrapped


def _ink_box(img: np.ndarray) -> np.ndarray:
    ink = np.any(img[..., :3] < 0.999, axis=2)
    rows, cols = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    return img[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]


def test_a_plot_drawn_once_and_cropped_is_the_picture_of_matplotlibs_tight_box(tmp_path):
    """``_save`` draws a figure once and crops it; ``savefig(bbox_inches="tight")`` draws it three times: the same picture."""
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt

    from ppgeneric.api import run
    from ppgeneric.report import plots

    r = run(str(REPO / "scenarios" / "paper_2dof.toml"), horizon=3.0)
    real = plots._save
    for name in ("tight", "once"):
        def save(fig, path, name=name):
            if name == "once":
                return real(fig, path)
            fig.savefig(path, format="png", dpi=plots.DPI, bbox_inches="tight", pad_inches=plots.PAD)
            plt.close(fig)
        plots._save = save
        try:
            plots.plot_errors(tmp_path / f"{name}.png", r.result, 2.0)
        finally:
            plots._save = real
    a, b = (mpimg.imread(tmp_path / f"{name}.png") for name in ("tight", "once"))
    pad = round(plots.PAD * plots.DPI)
    assert np.all(b[:pad - 1, :, :3] == 1.0) and np.all(b[:, :pad - 1, :3] == 1.0) and np.all(b[-pad + 1:, :, :3] == 1.0)
    ia, ib = _ink_box(a), _ink_box(b)
    assert abs(ia.shape[0] - ib.shape[0]) <= 2 and abs(ia.shape[1] - ib.shape[1]) <= 2, (ia.shape, ib.shape)
    # the tight box's origin is a fraction of a pixel off the canvas's, so antialiased edges differ pixel by pixel:
    # the pictures are compared in blocks of 4 x 4 pixels
    k = 4
    h, w = (min(ia.shape[0], ib.shape[0]) // k) * k, (min(ia.shape[1], ib.shape[1]) // k) * k
    A, B = (x[:h, :w, :3].reshape(h // k, k, w // k, k, 3).mean(axis=(1, 3)) for x in (ia, ib))
    differ = np.mean(np.any(np.abs(A - B) > 0.25, axis=-1))
    assert differ < 0.01, f"{100 * differ:.2f} % of the blocks differ"


def test_a_drawing_beyond_the_canvas_is_not_cut_off(tmp_path):
    """Text outside the figure: the one-draw crop cannot see it, so matplotlib's tight box is used and the text is kept."""
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt

    from ppgeneric.report import plots

    def figure():
        fig, ax = plt.subplots(figsize=(4, 3))
        ax.plot([0, 1], [0, 1])
        ax.text(1.4, 0.5, "OUTSIDE THE FIGURE", transform=ax.transAxes)
        return fig

    assert plots._cropped(figure()) is None
    plots._save(figure(), tmp_path / "wide.png")
    img = mpimg.imread(tmp_path / "wide.png")
    assert img.shape[1] > 4 * plots.DPI  # wider than the canvas: the text was kept
    plt.close("all")
