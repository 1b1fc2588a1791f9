"""Benchmark suite: controller and plant steps against the Pinocchio calls they cannot avoid.

``ppgeneric bench [--out docs/benchmarks.md] [--quick]`` prints and writes, for
the two-link arm, UR5, Panda and a synthetic 20-joint chain:

- the bare Pinocchio calls a controller step needs (crba + Coriolis + gravity)
  and a plant step needs (one ABA per stage), timed in the same process;
- one RL-PPFTC step, one computed-torque step, one plant step (RK4 and
  semi-implicit Euler), one full closed-loop step;
- each as a ratio to the bare calls, so that the figures survive a drift in
  the machine's speed;
- simulated seconds per wall second for the paper's 20 s scenario and for the
  Panda at 1 kHz;
- the peak memory of a 20 s run at 1 kHz with full recording;
- the cost per closed-loop step for chains of 2 to 20 joints (a plot).

Medians and the spread (interquartile range) over many repetitions. Nothing
here is a test: the numbers depend on the machine, which the output names.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Callable

import numpy as np
import pinocchio as pin

from .controllers import RLPPFTC, ComputedTorque
from .controllers.controller import State
from .model import Robot, load_robot
from .plant import Perturbation, Plant
from .reference import SinusoidReference
from .simulate import simulate
from .storage import atomic_path, atomic_write_text
from .synthetic import write_chain_urdf

REPO = Path(__file__).resolve().parents[2]


def timeit(f: Callable[[], object], repeat: int = 2000, rounds: int = 7) -> tuple[float, float]:
    """Median and interquartile range of the time of one call [us], over ``rounds`` batches."""
    f()
    per = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(repeat):
            f()
        per.append((time.perf_counter() - t0) / repeat * 1e6)
    q1, med, q3 = np.percentile(per, [25, 50, 75])
    return float(med), float(q3 - q1)


def _home_and_reference(robot: Robot) -> tuple[np.ndarray, SinusoidReference]:
    lo, hi, bounded = robot.position_bounds()
    home_t = np.where(bounded, 0.5 * (np.where(bounded, lo, 0) + np.where(bounded, hi, 0)), 0.0) + 0.2
    home = pin.integrate(robot.model, pin.neutral(robot.model), home_t)
    ref = SinusoidReference(robot.model, home, np.zeros(robot.nv), [[(0.05, 1.0 + 0.1 * i, 0.0)] for i in range(robot.nv)])
    return home, ref


def bench_robot(name: str, robot: Robot, repeat: int) -> dict:
    """Per-step timings [us] of one arm."""
    m, d = robot.model, robot.model.createData()
    home, ref = _home_and_reference(robot)
    q = ref.sample(0.0).q.copy()
    v = np.full(robot.nv, 0.1)
    tau = pin.rnea(m, d, q, v, np.zeros(robot.nv))
    bare_mcg = timeit(lambda: (pin.crba(m, d, q), pin.computeCoriolisMatrix(m, d, q, v), pin.computeGeneralizedGravity(m, d, q)), repeat)
    bare_aba = timeit(lambda: pin.aba(m, d, q, v, tau), repeat)
    rs = ref.sample(0.5)
    st = State(q, v)
    out = {"robot": name, "n": robot.nv, "bare_mcg": bare_mcg, "bare_aba": bare_aba}
    rl = RLPPFTC(robot)
    rl.reset(0.0, st, 1e-3)
    out["rl_ppftc_step"] = timeit(lambda: rl.compute(0.5, st, rs), repeat)
    ctc = ComputedTorque(robot)
    ctc.reset(0.0, st, 1e-3)
    out["ctc_step"] = timeit(lambda: ctc.compute(0.5, st, rs), repeat)
    plant = Plant(robot, Perturbation(random_size=0.1, seed=0))
    out["plant_rk4"] = timeit(lambda: plant.step(0.5, q, v, tau, 1e-3, "rk4"), repeat)
    out["plant_euler"] = timeit(lambda: plant.step(0.5, q, v, tau, 1e-3, "euler"), repeat)
    # full closed-loop step: a short run, divided by its steps
    steps = max(repeat, 500)
    runs = []
    for _ in range(5):
        c = RLPPFTC(robot)
        t0 = time.perf_counter()
        res = simulate(plant, c, ref, ref.sample(0.0).q, ref.sample(0.0).v, steps * 1e-3)
        runs.append((time.perf_counter() - t0) / steps * 1e6)
        if res.divergence is not None:
            out["note"] = f"the closed-loop run diverged ({res.divergence}); its step time covers {len(res.t)} of {steps} steps"
    q1, med, q3 = np.percentile(runs, [25, 50, 75])
    out["closed_loop_rl_rk4"] = (float(med), float(q3 - q1))
    return out


def realtime_factor(scenario: str, horizon: float | None = None) -> tuple[float, float]:
    """(simulated seconds per wall second, simulated seconds) of a scenario file."""
    from .api import run_setup
    from .scenario.schema import build, load_scenario

    sc = load_scenario(scenario)
    setup = build(sc)
    h = horizon or setup.horizon
    t0 = time.perf_counter()
    run_setup(setup, horizon=h)
    return h / (time.perf_counter() - t0), h


def peak_memory(horizon: float = 20.0) -> dict:
    """Peak traced memory [MB] of a 20 s, 1 kHz two-link run with full recording, vs the bytes stored."""
    from .api import run_setup
    from .scenario.schema import build, load_scenario

    setup = build(load_scenario(REPO / "scenarios" / "paper_2dof.toml"))
    tracemalloc.start()
    res = run_setup(setup, horizon=horizon)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    stored = sum(a.nbytes for a in res.arrays().values())
    return {"peak_MB": peak / 1e6, "stored_MB": stored / 1e6, "samples": len(res.t)}


def scaling(ns: list[int], repeat: int) -> list[tuple[int, float, float]]:
    """(n, closed-loop step [us], bare M + C + G [us]) for synthetic chains."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in ns:
            robot = load_urdf_quiet(write_chain_urdf(Path(tmp) / f"chain{n}.urdf", n))
            r = bench_robot(f"chain{n}", robot, max(200, repeat // 4))
            rows.append((n, r["closed_loop_rl_rk4"][0], r["bare_mcg"][0]))
    return rows


def load_urdf_quiet(path: Path, armature: float = 0.05) -> Robot:
    """A synthetic chain, with a rotor inertia (armature) [kg m^2] per joint as real drives have.

    Without it the light distal links (inertia ~1e-4 kg m^2) make the 20-joint
    chain stiff enough for RL-PPFTC's closed loop to run away at 1 kHz.
    """
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        robot = load_robot(path)
    robot.model.armature = np.full(robot.nv, armature)
    return robot


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, pinocchio {pin.__version__}, numpy {np.__version__}"


def commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except Exception:
        return "unknown"


def _fmt(x: tuple[float, float]) -> str:
    return f"{x[0]:.1f} ± {x[1]:.1f}"


def run_benchmarks(quick: bool = False) -> tuple[str, list[tuple[int, float, float]]]:
    repeat = 300 if quick else 2000
    robots = [("two-link", load_robot(REPO / "urdf" / "two_link.urdf", gravity=9.8)), ("ur5", load_robot("ur5")), ("panda", load_robot("panda", None))]
    with tempfile.TemporaryDirectory() as tmp:
        robots.append(("chain20", load_urdf_quiet(write_chain_urdf(Path(tmp) / "chain20.urdf", 20))))
        rows = [bench_robot(name, r, repeat) for name, r in robots]
    lines = [
        f"Measured at commit `{commit()}` on {machine()}; medians ± interquartile range over batches of {repeat} calls, in microseconds.",
        "Ratios are to the bare Pinocchio calls of the same step, timed in the same process.",
        "",
        "| robot | n | bare M+C+G | bare ABA | RL-PPFTC step | ratio to M+C+G | CTC step | plant RK4 step | ratio to 4 ABA | plant Euler | closed loop (RL-PPFTC + RK4) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['robot']} | {r['n']} | {_fmt(r['bare_mcg'])} | {_fmt(r['bare_aba'])} | {_fmt(r['rl_ppftc_step'])} | "
            f"{r['rl_ppftc_step'][0] / r['bare_mcg'][0]:.1f}x | {_fmt(r['ctc_step'])} | {_fmt(r['plant_rk4'])} | "
            f"{r['plant_rk4'][0] / (4 * r['bare_aba'][0]):.1f}x | {_fmt(r['plant_euler'])} | {_fmt(r['closed_loop_rl_rk4'])} |"
        )
    notes = [f"- {r['robot']}: {r['note']}" for r in rows if "note" in r]
    if notes:
        lines += ["", "Notes (a diverged closed-loop run stops early, so its per-step figure is not comparable):"] + notes
    rt_paper, h1 = realtime_factor(REPO / "scenarios" / "paper_2dof.toml", 4.0 if quick else None)
    lines += ["", f"- Paper scenario (two-link, RL-PPFTC, RK4, 1 kHz), {h1:g} s simulated: **{rt_paper:.1f}x real time**."]
    panda = sorted((REPO / "scenarios").glob("panda_nofault*.toml")) or sorted((REPO / "scenarios").glob("panda*.toml"))
    panda = [p for p in panda if "campaign" not in p.name]
    if panda:
        rt_panda, h2 = realtime_factor(panda[0], 2.0 if quick else 10.0)
        lines.append(f"- Panda scenario `{panda[0].name}` (7 joints, RL-PPFTC, RK4, 1 kHz control), {h2:g} s simulated: **{rt_panda:.1f}x real time**.")
    mem = peak_memory(4.0 if quick else 20.0)
    lines.append(
        f"- Peak traced memory of a {mem['samples'] / 1000:g} s run at 1 kHz with full recording: {mem['peak_MB']:.1f} MB, "
        f"for {mem['stored_MB']:.1f} MB of recorded arrays (the rest is the model, the controller and the interpreter's working set)."
    )
    ns = [2, 4, 7, 10, 15, 20] if not quick else [2, 7, 20]
    curve = scaling(ns, repeat)
    lines += ["", "Closed-loop step (RL-PPFTC + RK4) on synthetic chains:", "", "| n | closed-loop step [us] | bare M+C+G [us] |", "|---|---|---|"]
    lines += [f"| {n} | {c:.1f} | {b:.1f} |" for n, c, b in curve]
    return "\n".join(lines) + "\n", curve


def plot_scaling(path: Path, curve: list[tuple[int, float, float]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, c, b = (np.array(x) for x in zip(*curve))
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(n, c, "o-", label="closed-loop step (RL-PPFTC + RK4 plant)")
    ax.plot(n, b, "s--", label="bare M + C + G")
    ax.set_xlabel("joints n")
    ax.set_ylabel("time per 1 kHz step [µs]")
    ax.grid(alpha=0.3)
    ax.legend()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)


def cmd_bench(args: argparse.Namespace) -> int:
    text, curve = run_benchmarks(quick=args.quick)
    print(text)
    if args.out:
        out = Path(args.out)
        atomic_write_text(out, "# Benchmarks\n\nWritten by `ppgeneric bench`.\n\n" + text + f"\n![cost per step against n]({out.stem}_scaling.png)\n")
        plot_scaling(out.with_name(out.stem + "_scaling.png"), curve)
        print(f"written: {out}")
    return 0


def add_subparser(sub) -> None:
    p = sub.add_parser("bench", help="benchmark controller, plant and closed-loop steps against the bare Pinocchio calls")
    p.add_argument("--out", default=None, help="write the table as Markdown here (e.g. docs/benchmarks.md)")
    p.add_argument("--quick", action="store_true", help="fewer repetitions and shorter runs")
    p.set_defaults(func=cmd_bench)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(cmd_bench(argparse.Namespace(quick="--quick" in sys.argv, out=None)))
