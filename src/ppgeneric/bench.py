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
from typing import Callable, Sequence

import numpy as np
import pinocchio as pin

from .controllers import RLPPFTC, ComputedTorque
from .controllers.controller import State
from .model import Robot, load_robot
from .reference import SinusoidReference
from .sim.loop import simulate
from .sim.plant import Perturbation, Plant
from .storage import atomic_path, atomic_write_text
from .synthetic import write_chain_urdf

REPO = Path(__file__).resolve().parents[2]


#: "cpu": time this process spent on a core (``time.process_time``), the figure that other jobs' load
#: distorts least; "wall": elapsed time. Set by ``--clock``.
CLOCK = "cpu"


def _clock() -> Callable[[], float]:
    return time.process_time if CLOCK == "cpu" else time.perf_counter


def timeit(f: Callable[[], object], repeat: int = 2000, rounds: int = 7) -> tuple[float, float]:
    """Median and interquartile range of the time of one call [us], over ``rounds`` batches, on :data:`CLOCK`."""
    f()
    per = []
    clock = _clock()
    for _ in range(rounds):
        t0 = clock()
        for _ in range(repeat):
            f()
        per.append((clock() - t0) / repeat * 1e6)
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
    clock = _clock()
    for _ in range(5):
        c = RLPPFTC(robot)
        t0 = clock()
        res = simulate(plant, c, ref, ref.sample(0.0).q, ref.sample(0.0).v, steps * 1e-3)
        runs.append((clock() - t0) / steps * 1e6)
        if res.divergence is not None:
            out["note"] = f"the closed-loop run diverged ({res.divergence}); its step time covers {len(res.t)} of {steps} steps"
    q1, med, q3 = np.percentile(runs, [25, 50, 75])
    out["closed_loop_rl_rk4"] = (float(med), float(q3 - q1))
    return out


def realtime_factor(scenario: str, horizon: float | None = None) -> tuple[float, float]:
    """(simulated seconds per wall second, simulated seconds) of a scenario file."""
    from .api import run_setup
    from .scenario.assembly import build
    from .scenario.schema import load_scenario

    sc = load_scenario(scenario)
    setup = build(sc)
    h = horizon or setup.horizon
    run_setup(setup, horizon=0.05)  # kernels loaded
    clock = _clock()
    t0 = clock()
    run_setup(setup, horizon=h)
    return h / (clock() - t0), h


def peak_memory(horizon: float = 20.0) -> dict:
    """Peak traced memory [MB] of a 20 s, 1 kHz two-link run with full recording, vs the bytes stored."""
    from .api import run_setup
    from .scenario.assembly import build
    from .scenario.schema import load_scenario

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


def hand_loop(model: pin.Model, ref: SinusoidReference, q0: np.ndarray, v0: np.ndarray, K: int, dt: float, integrator: str,
              kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
    """The minimal hand-written Pinocchio loop of issue 13: computed torque, ZOH, exact plant; returns q (K, nq).

    Per step: the reference (one sinusoid per joint, in numpy), ``u = crba @ a +
    coriolis @ v + gravity``, then four ``aba`` calls with ``q + h v`` (RK4) or
    one (semi-implicit Euler). It records only ``q``.
    """
    data = model.createData()
    q, v = q0.copy(), v0.copy()
    A, w, p, home = ref._A[:, 0], ref._w[:, 0], ref._p[:, 0], ref.home
    Aw, Aw2 = A * w, A * w * w
    Q = np.empty((K, model.nq))
    h = 0.5 * dt
    rk4 = integrator == "rk4"
    crba, cor, grav, aba = pin.crba, pin.computeCoriolisMatrix, pin.computeGeneralizedGravity, pin.aba
    for k in range(K):
        ph = w * (k * dt) + p
        c = np.cos(ph)
        a = -Aw2 * c - kd * (v + Aw * np.sin(ph)) - kp * (q - home - A * c)
        u = crba(model, data, q) @ a + cor(model, data, q, v) @ v + grav(model, data, q)
        Q[k] = q
        if rk4:
            a1 = aba(model, data, q, v, u)
            v2 = v + h * a1
            a2 = aba(model, data, q + h * v, v2, u)
            v3 = v + h * a2
            a3 = aba(model, data, q + h * v2, v3, u)
            v4 = v + dt * a3
            a4 = aba(model, data, q + dt * v3, v4, u)
            q = q + (dt / 6.0) * (v + 2.0 * (v2 + v3) + v4)
            v = v + (dt / 6.0) * (a1 + 2.0 * (a2 + a3) + a4)
        else:
            v = v + dt * aba(model, data, q, v, u)
            q = q + dt * v
    return Q


def _best(fs: dict[str, Callable[[], object]], rounds: int) -> dict[str, float]:
    """Best time [s] of each callable over ``rounds`` interleaved rounds, on :data:`CLOCK`."""
    clock = _clock()
    best = {k: np.inf for k in fs}
    for _ in range(rounds):
        for k, f in fs.items():
            t0 = clock()
            f()
            best[k] = min(best[k], clock() - t0)
    return best


def loop_vs_hand(horizon: float = 10.0, rounds: int = 3) -> dict:
    """CTC ``simulate`` against the hand-written loop, Panda, exact plant, RK4 and Euler [us per step]."""
    robot = load_robot("panda", None)
    _, ref = _home_and_reference(robot)
    r0 = ref.sample(0.0)
    K = int(round(horizon / 1e-3))
    omega = 10.0
    kp, kd = np.full(robot.nv, omega**2), np.full(robot.nv, 2 * omega)
    plant = Plant(robot)  # exact: the nominal model, no disturbance, no friction, no fault
    out = {"horizon": horizon, "K": K}
    for integ in ("rk4", "euler"):
        ctc = ComputedTorque(robot, omega)
        simulate(plant, ctc, ref, r0.q, r0.v, 0.05, integrator=integ)  # kernels loaded
        best = _best({
            "hand": lambda: hand_loop(robot.model, ref, r0.q, r0.v, K, 1e-3, integ, kp, kd),
            "simulate": lambda: simulate(plant, ctc, ref, r0.q, r0.v, horizon, integrator=integ),
        }, rounds)
        out[integ] = {k: v / K * 1e6 for k, v in best.items()}
    return out


def _compiled(c) -> bool:
    """Whether a controller's arithmetic runs in numba kernels (a wrapper: its inner controller and diagnoser)."""
    from .controllers.computed_torque import ComputedTorque as _CTC
    from .controllers.computed_torque import _desired

    if getattr(c, "inner", None) is not None:  # a wrapper: its fast path (kernels) ran, and its inner controller is compiled
        return bool(getattr(c, "_plan", None)) and _compiled(c.inner)
    if isinstance(c, _CTC):
        return _desired is not None and c.dyn.flat
    return getattr(c, "backend", "numpy") == "numba"


def time_compute(controller, clock: Callable[[], float]) -> list:
    """Wrap ``controller.compute`` with a timer; returns ``[seconds, calls]``, summed until reset (``del controller.compute`` undoes it)."""
    spent = [0.0, 0]
    compute = controller.compute

    def timed(t, state, ref, _f=compute, _s=spent):
        t0 = clock()
        u = _f(t, state, ref)
        _s[0] += clock() - t0
        _s[1] += 1
        return u

    controller.compute = timed
    return spent


def _timed_steps(names: Sequence[str], horizon: float, rounds: int) -> list[tuple[str, object, float, bool]]:
    """Each controller of ``names`` on ``panda_nofault`` with its registry defaults (the scenario's controller table
    replaced by ``kind`` alone), its ``compute`` timed on :data:`CLOCK` inside closed-loop runs.

    The controllers take turns, ``rounds`` times (one run each per round), and each keeps its best round: a slow
    spell of the machine then costs every controller a round, not one controller its figure. Returns
    ``(name, setup, us per call, the last run completed)`` per controller, the timer removed.
    """
    from .api import run_setup
    from .scenario import build, read_toml, scenario_from_dict

    path = REPO / "scenarios" / "panda_nofault.toml"
    base = read_toml(path)
    clock = _clock()
    timed_setups = []
    for name in names:
        setup = build(scenario_from_dict({**base, "controller": {"kind": name}}, path.parent.resolve(), name))
        run_setup(setup, horizon=0.05)
        timed_setups.append((name, setup, time_compute(setup.controller, clock)))
    best = {name: np.inf for name in names}
    completed = {}
    for _ in range(rounds):
        for name, setup, spent in timed_setups:
            spent[0], spent[1] = 0.0, 0
            completed[name] = run_setup(setup, horizon=horizon).completed
            best[name] = min(best[name], spent[0] / max(spent[1], 1) * 1e6)
    for _, setup, _ in timed_setups:
        del setup.controller.compute
    return [(name, setup, best[name], completed[name]) for name, setup, _ in timed_setups]


def controller_steps(horizon: float = 1.0, rounds: int = 3) -> list[dict]:
    """Every registered controller's ``compute`` [us per call] inside a closed-loop run of ``panda_nofault``
    (:func:`_timed_steps`)."""
    from .controllers.registry import REGISTRY

    return [{"name": name, "step": step, "compiled": _compiled(setup.controller), "wrapped": hasattr(setup.controller, "inner"),
             "completed": completed} for name, setup, step, completed in _timed_steps(sorted(REGISTRY), horizon, rounds)]


def fdi_step_parts(horizon: float = 0.5, repeat: int = 2000) -> dict:
    """Where the recommended ``rl_ppftc_fdi`` step's time beyond a plain RL-PPFTC step goes, on ``panda_nofault`` [us].

    Both steps are timed by :func:`_timed_steps` (``compute`` inside closed-loop runs, best of
    rounds). The wrapper's fast path adds: Pinocchio's Coriolis matrix (the momentum observer's ``C0^T v``;
    its ``crba`` and gravity are the inner step's, shared, so not an addition), the drive loss's
    ``tanh(v / v_c)`` (numpy's, the numpy path's bits), and two kernels (the diagnoser's ``fast_step``:
    what the wrapper tells it, its update and the divisors; ``command``). Each is timed alone, on copies of
    the arguments a real step gave it; the rest of the difference is the wrapper's Python. The issue's 1.3x
    leaves ``0.3 x`` the RL-PPFTC step for all of it: ``floor`` is the Coriolis matrix, the tanh and
    ``fast_step``, what the diagnoser cannot do without while its numbers stay exact.
    """
    from .api import run_setup
    from .controllers import _accommodated_kernels as AK
    from .diagnosis import _kernels as DK

    timed = _timed_steps(("rl_ppftc", "rl_ppftc_fdi"), horizon, 3)
    steps = {name: step for name, _, step, _ in timed}
    setup = timed[1][1]
    captured: dict[str, tuple] = {}
    patched = [(DK, "fast_step"), (AK, "command")]
    originals = [getattr(mod, name) for mod, name in patched]

    def capture(name, f):
        def wrapper(*a):
            captured[name] = (f, a)  # the last call's (armed): copied below
            return f(*a)
        return wrapper

    try:
        for (mod, name), f in zip(patched, originals):
            setattr(mod, name, capture(name, f))
        run_setup(setup, horizon=1.0)  # past the diagnoser's arming (at 0.5 s at the earliest): update_full runs its whole test
    finally:
        for (mod, name), f in zip(patched, originals):
            setattr(mod, name, f)
    parts = {}
    for name in ("fast_step", "command"):
        if name in captured:
            f, args = captured[name]
            args = tuple(x.copy() if isinstance(x, np.ndarray) else x for x in args)  # timed on copies: the run's state stays
            parts[name] = timeit(lambda f=f, a=args: f(*a), repeat, 5)[0]
    D = setup.controller.diagnoser
    m, d = D.dyn.model, D.dyn.data
    rng = np.random.default_rng(0)
    q, v = pin.randomConfiguration(m), rng.uniform(-1.0, 1.0, m.nv)
    parts["coriolis"] = timeit(lambda: pin.computeCoriolisMatrix(m, d, q, v), repeat, 5)[0]
    if D.has_losses:
        buf, row = np.empty(m.nv), np.empty(m.nv)
        vc = D.gains.friction_velocity
        parts["tanh"] = timeit(lambda: np.tanh(np.divide(v, vc, out=buf), out=row), repeat, 5)[0]
    extra = steps["rl_ppftc_fdi"] - steps["rl_ppftc"]
    floor = parts["coriolis"] + parts.get("tanh", 0.0) + parts.get("fast_step", 0.0)
    return {"steps": steps, "parts": parts, "extra": extra, "python": extra - sum(parts.values()), "floor": floor,
            "budget": 0.3 * steps["rl_ppftc"]}


def realtime_runs(horizon: float, rounds: int = 2) -> dict:
    """Real-time factor and per-step cost of RL-PPFTC on ``panda_nofault``, with and without diagnosis."""
    from .api import run_setup
    from .scenario import build, read_toml, scenario_from_dict

    path = REPO / "scenarios" / "panda_nofault.toml"
    base = read_toml(path)
    # the scenario's own controller is the recommended rl_ppftc_fdi: each variant names its controller
    plain = {k: v for k, v in base["controller"].items() if k not in ("preset", "kind")}
    variants = {
        "rl_ppftc": {**base, "controller": plain | {"kind": "rl_ppftc"}},
        "rl_ppftc+diagnosis": {**base, "controller": plain | {"kind": "rl_ppftc"}, "diagnosis": {}},
        "rl_ppftc_fdi": {**base, "controller": plain | {"kind": "rl_ppftc_fdi"}},
    }
    setups = {k: build(scenario_from_dict(d, path.parent.resolve(), k)) for k, d in variants.items()}
    for s in setups.values():
        run_setup(s, horizon=0.05)
    best = _best({k: (lambda s=s: run_setup(s, horizon=horizon)) for k, s in setups.items()}, rounds)
    K = int(round(horizon / 1e-3))
    return {k: {"us_per_step": v / K * 1e6, "realtime": horizon / v} for k, v in best.items()}


def env_step_cost(horizon: float = 2.0, rounds: int = 3) -> dict | None:
    """``ppgeneric/FaultyArm-v0`` against ``simulate`` on ``paper_2dof`` (RL-PPFTC, main fault): us per control sample.

    A zero-residual episode steps the same run as ``run_setup``; the difference is the agent interface
    (greenlet switch, observation, reward, ``step``'s checks) once per decision. ``None`` without gymnasium.
    """
    try:
        from .envs import FaultyArmEnv
        from .envs.evaluate import run_episode
    except ImportError:
        return None
    from .scenario import build, load_scenario, run_setup
    from .scenario.schema import with_horizon

    path = REPO / "scenarios" / "paper_2dof.toml"
    setup = build(with_horizon(load_scenario(path), horizon))
    envs = {every: FaultyArmEnv(path, horizon=horizon, action_every=every, random={"perturbation_seed": False}) for every in (1, 10)}
    fs: dict[str, Callable[[], object]] = {"simulate": lambda: run_setup(setup)}
    fs.update({f"env, a decision every {every} samples": (lambda e=e: run_episode(e, None, 0)) for every, e in envs.items()})
    for f in fs.values():
        f()
    K = int(round(horizon / setup.control_dt))
    return {k: v / K * 1e6 for k, v in _best(fs, rounds).items()}


def linear_scaling(ns: list[int], horizon: float = 0.5) -> dict:
    """Closed-loop step (RL-PPFTC + RK4) [us] on synthetic chains, and its straight-line fit."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in ns:
            robot = load_urdf_quiet(write_chain_urdf(Path(tmp) / f"chain{n}.urdf", n))
            plant = Plant(robot, Perturbation(random_size=0.1, seed=0))
            _, ref = _home_and_reference(robot)
            r0 = ref.sample(0.0)
            simulate(plant, RLPPFTC(robot), ref, r0.q, r0.v, 0.02)
            K = int(round(horizon / 1e-3))
            best = _best({"run": lambda: simulate(plant, RLPPFTC(robot), ref, r0.q, r0.v, horizon)}, 3)["run"]
            m, d = robot.model, robot.model.createData()
            q, v = r0.q, np.full(n, 0.1)
            aba = timeit(lambda: pin.aba(m, d, q, v, q), 300)[0]
            rows.append((n, best / K * 1e6, aba))
    n, c = np.array([r[0] for r in rows], float), np.array([r[1] for r in rows])
    slope, icpt = np.polyfit(n, c, 1)
    fit = slope * n + icpt
    r2 = 1 - np.sum((c - fit) ** 2) / np.sum((c - c.mean()) ** 2)
    return {"rows": rows, "slope": float(slope), "intercept": float(icpt), "r2": float(r2),
            "max_rel_dev": float(np.max(np.abs(c - fit) / fit))}


def campaign_overhead(rounds: int = 3) -> list[dict]:
    """Where a campaign worker's time goes on a 2 s case [ms]: build, plant URDF, simulation, metrics, serialisation.

    Measured through the existing pieces (``scenario_from_dict``, ``scenario.assembly``,
    ``scenario.run_setup``, ``metrics.compute_metrics``, the campaign engine's ``execute_case``),
    not a rewrite of them.
    """
    import json
    import pickle

    from .campaigns.engine import Case, _cached_robot, execute_case
    from .metrics import compute_metrics
    from .scenario import build, build_perturbation, read_toml, run_setup, scenario_from_dict
    from .sim.plant import build_true_model

    out = []
    for fname in ("paper_2dof.toml", "panda_shoulder_loe.toml"):
        path = REPO / "scenarios" / fname
        data = read_toml(path)
        data["simulation"]["horizon"] = 2.0
        base_dir = str(path.parent.resolve())
        sc = scenario_from_dict(data, base_dir, fname)
        robot = _cached_robot(sc)
        run_setup(build(sc, robot=robot), horizon=0.05)
        t = {k: np.inf for k in ("validate", "build", "plant_urdf", "simulate", "metrics", "serialise", "run_case")}
        clock = _clock()
        share = 0.0
        for _ in range(rounds):
            t0 = clock()
            sc = scenario_from_dict(data, base_dir, fname)
            t1 = clock()
            setup = build(sc, robot=_cached_robot(sc))
            t2 = clock()
            build_true_model(setup.robot, build_perturbation(sc, setup.robot))
            t3 = clock()
            res = run_setup(setup)
            t4 = clock()
            metrics = compute_metrics(res, setup.steady_from)
            t5 = clock()
            blob = pickle.dumps({"metrics": metrics}) + json.dumps(metrics, default=str).encode()
            t6 = clock()
            rec = execute_case(Case(id="0" * 16, scenario=data, labels={}, base_dir=base_dir))
            t7 = clock()
            # the worker's own phases of this round (validate, build, simulate, metrics, serialise)
            share = max(share, (t4 - t3) / ((t2 - t0) + (t4 - t3) + (t6 - t4)))
            for k, dt in zip(t, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t7 - t6)):
                t[k] = min(t[k], dt)
        t = {k: v * 1e3 for k, v in t.items()}
        t["share"] = share
        t["bytes"] = len(blob)
        t["status"] = rec.status
        out.append({"case": fname, **t})
    return out


def _child(cmd: list[str], env: dict | None = None) -> tuple[float, float]:
    """CPU time of a child process running ``cmd`` (this package's sources first on its path) and its wall time [s]."""
    r0, t0 = os.times(), time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, "PYTHONPATH": str(REPO / "src"), **(env or {})})
    wall, r1 = time.perf_counter() - t0, os.times()
    return (r1.children_user - r0.children_user) + (r1.children_system - r0.children_system), wall


def _run_command(args: list[str], env: dict | None = None) -> tuple[float, float]:
    """CPU time of a ``ppgeneric ARGS`` child process and its wall time [s]."""
    exe = Path(sys.executable).with_name("ppgeneric")
    return _child(([str(exe)] if exe.exists() else [sys.executable, "-m", "ppgeneric.cli"]) + args, env)


def _python_cpu(code: str) -> float:
    """CPU time of ``python -c code`` in a new process [s]."""
    return _child([sys.executable, "-c", code])[0]


def cold_parts(scenario: str = "paper_2dof.toml", rounds: int = 2) -> dict:
    """Where a cold ``ppgeneric run`` spends its CPU: each row a new process, best of ``rounds`` [s].

    ``interpreter``: Python and numpy alone; ``imports``: what every run imports (numpy, pinocchio, numba, pydantic,
    the package's run path); ``data``: the run writing its data only (``--no-plots --no-html``); ``plots``: with the
    PNG plots; ``all``: with ``animation.html`` too (the default).
    """
    path = REPO / "scenarios" / scenario
    out = {"interpreter": min(_python_cpu("import numpy") for _ in range(rounds)),
           "imports": min(_python_cpu("import numpy, pinocchio, numba, pydantic\nimport ppgeneric.api, ppgeneric.sim.loop, "
                                      "ppgeneric.controllers.rl_ppftc") for _ in range(rounds))}
    with tempfile.TemporaryDirectory() as tmp:
        base = ["run", str(path), "--no-progress", "--out", str(Path(tmp) / "run")]
        for name, extra in (("data", ["--no-plots", "--no-html"]), ("plots", ["--no-html"]), ("all", [])):
            out[name] = min(_run_command(base + extra)[0] for _ in range(rounds))
    return out


def cold_start(rounds: int = 3, scenario: str = "paper_2dof_nofault.toml", html: bool = False, first: bool = False) -> dict:
    """The whole ``ppgeneric run SCENARIO`` command in a new process against the warm in-process simulation [s].

    ``first``: also once with an empty numba cache (``NUMBA_CACHE_DIR`` a new folder), i.e. as the first
    run on a fresh clone, which compiles every kernel the run uses.
    """
    from .api import run_setup
    from .scenario import build, load_scenario

    path = REPO / "scenarios" / scenario
    setup = build(load_scenario(path))
    run_setup(setup, horizon=0.05)
    warm = _best({"warm": lambda: run_setup(build(load_scenario(path)))}, 2)["warm"]
    walls, elapsed = [], []
    out = {"warm": warm, "horizon": setup.horizon, "scenario": scenario}
    with tempfile.TemporaryDirectory() as tmp:
        args = ["run", str(path), "--no-progress", "--out", str(Path(tmp) / "run")] + ([] if html else ["--no-html"])
        if first:
            cpu, wall = _run_command(args, {"NUMBA_CACHE_DIR": str(Path(tmp) / "empty_numba_cache")})
            out.update(first_cpu=cpu, first_wall=wall)
        for _ in range(rounds):
            cpu, wall = _run_command(args)
            walls.append(cpu if CLOCK == "cpu" else wall)
            elapsed.append(wall)
    out.update(cold_best=min(walls), cold_median=float(np.median(walls)), wall_best=min(elapsed))
    if first:
        out["compile"] = out["first_cpu" if CLOCK == "cpu" else "first_wall"] - out["cold_best"]
    return out


def campaign_throughput(cases: int = 8, workers: int = 2, horizon: float = 8.0) -> dict:
    """Seconds per case of a subset of the arms fault campaign on a local process pool, and the share spent simulating.

    The first ``cases`` cases of ``scenarios/arms_fault_campaign.toml`` (with ``horizon``), through the
    campaign engine as ``ppgeneric sweep`` runs them (records kept in memory). The share is the summed
    simulation time of the cases over ``workers`` x the wall time. The full campaign's time is this
    figure times its case count over ``workers``: an extrapolation, labelled as such.
    """
    from .campaigns.engine import open_pool, run_cases
    from .campaigns.sweep import expand, load_sweep
    from .campaigns.sweep_runs import SWEEP_JOB

    exp = expand(load_sweep(REPO / "scenarios" / "arms_fault_campaign.toml"))
    step = max(1, len(exp.cases) // cases)
    todo = exp.cases[::step][:cases]
    for c in todo:
        c.scenario["simulation"]["horizon"] = horizon
    recs = []
    t0 = time.perf_counter()
    with open_pool("process", workers) as pool:
        t1 = time.perf_counter()
        run_cases(todo, SWEEP_JOB, pool, lambda c, r: recs.append(r), shared=exp.urdf_texts or None)
    wall = time.perf_counter() - t1
    sim = sum(r.simulate_s or 0.0 for r in recs)
    return {"cases": len(recs), "total": len(exp.cases), "workers": workers, "wall": wall, "startup": t1 - t0,
            "per_case": wall / max(1, len(recs)), "share": sim / (workers * wall), "horizon": horizon,
            "statuses": sorted({r.status for r in recs}), "per_case_worker": sum(r.wall_time_s or 0.0 for r in recs) / max(1, len(recs))}


def campaign_record(folder: Path) -> dict:
    """The measured time of a finished sweep, from its case records (``cases/*.json``).

    ``wall``: from the first case's start to the last case's end [s] (the pool's start before the
    first case is not in it; ``ppgeneric sweep`` prints the whole command's time); ``workers``: the
    distinct worker processes that ran cases; ``share``: the cases' summed simulation time over
    ``workers`` x ``wall``. Raises ``ValueError`` for a folder with no case record.
    """
    import json
    from datetime import datetime

    recs = []
    for f in sorted(Path(folder).glob("cases/*.json")):
        try:
            recs.append(json.loads(f.read_text()))
        except (OSError, ValueError) as e:
            raise ValueError(f"campaign folder {folder}: unreadable case record {f.name} ({e})") from None
    if not recs:
        raise ValueError(f"campaign folder {folder}: no case records (cases/*.json); run `ppgeneric sweep ... --out {folder}` first")
    start = min(datetime.fromisoformat(r["started_at"]) for r in recs)
    end = max(datetime.fromisoformat(r["finished_at"]) for r in recs)
    wall = (end - start).total_seconds()
    workers = len({(r.get("host"), r.get("pid")) for r in recs})
    statuses: dict[str, int] = {}
    for r in recs:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    per_case = sorted(float(r.get("wall_time_s") or 0.0) for r in recs)
    return {"folder": str(folder), "cases": len(recs), "wall": wall, "workers": workers, "statuses": statuses,
            "share": sum(float(r.get("simulate_s") or 0.0) for r in recs) / max(workers * wall, 1e-9),
            "median_case": per_case[len(per_case) // 2], "sweep": recs[0].get("sweep"),
            "revisions": sorted({str(r.get("source_revision")) for r in recs})}


def run_full_campaign(folder: Path, workers: int = 2) -> dict:
    """Run ``ppgeneric sweep scenarios/arms_fault_campaign.toml`` into ``folder`` (its finished cases are kept) and read it."""
    cmd = [sys.executable, "-m", "ppgeneric.cli", "sweep", str(REPO / "scenarios" / "arms_fault_campaign.toml"), "--out", str(folder),
           "--workers", str(workers)]
    print("running the full arms campaign:", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)
    return campaign_record(folder)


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


def run_benchmarks(quick: bool = False, campaign: dict | None = None) -> tuple[str, list[tuple[int, float, float]]]:
    """The whole benchmark as Markdown, and the scaling curve; ``campaign``: a full campaign's :func:`campaign_record`."""
    repeat = 300 if quick else 2000
    robots = [("two-link", load_robot(REPO / "urdf" / "two_link.urdf", gravity=9.8)), ("ur5", load_robot("ur5")), ("panda", load_robot("panda", None))]
    with tempfile.TemporaryDirectory() as tmp:
        robots.append(("chain20", load_urdf_quiet(write_chain_urdf(Path(tmp) / "chain20.urdf", 20))))
        rows = [bench_robot(name, r, repeat) for name, r in robots]
    lines = [
        f"Measured at commit `{commit()}` on {machine()}; medians ± interquartile range over batches of {repeat} calls, in microseconds "
        f"of {'CPU time of this process (`--clock cpu`: one core, what other jobs on a loaded machine distort least)' if CLOCK == 'cpu' else 'wall time'}; "
        f"load average at the start {_load()}.",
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
    per = "CPU second" if CLOCK == "cpu" else "wall second"
    lines += ["", f"- Paper scenario (two-link, RL-PPFTC, RK4, 1 kHz), {h1:g} s simulated: **{rt_paper:.1f}x real time** (simulated seconds per {per})."]
    env_cost = env_step_cost(1.0 if quick else 4.0, 2 if quick else 3)
    if env_cost is not None:  # issue 20: the Gymnasium environment's step against the plain loop's
        sim = env_cost.pop("simulate")
        lines.append(f"- `ppgeneric/FaultyArm-v0` on the paper scenario (RL-PPFTC base, zero residual): `simulate` {sim:.1f} us per control step; "
                     + "; ".join(f"{k}: {v:.1f} us per control step ({v / sim:.2f}x)" for k, v in env_cost.items()) + ".")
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
    lines += issue13_section(quick, repeat, campaign)
    lines += issue19_section(quick)
    ns = [2, 4, 7, 10, 15, 20] if not quick else [2, 7, 20]
    curve = scaling(ns, repeat)
    lines += ["", "Closed-loop step (RL-PPFTC + RK4) on synthetic chains:", "", "| n | closed-loop step [us] | bare M+C+G [us] |", "|---|---|---|"]
    lines += [f"| {n} | {c:.1f} | {b:.1f} |" for n, c, b in curve]
    return "\n".join(lines) + "\n", curve


def _load() -> str:
    try:
        return ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover
        return "unknown"


def issue13_section(quick: bool, repeat: int, campaign: dict | None = None) -> list[str]:
    """The ratios of issue 13, all measured in this process: best of interleaved rounds."""
    H = 2.0 if quick else 10.0
    lines = ["", "## Closed loop against a hand-written Pinocchio loop (issue 13)", "",
             f"Load average (1, 5, 15 min) when this section started: {_load()} on {os.cpu_count()} cores. "
             f"Times are {'CPU time of this process (time.process_time: one core, what other jobs steal least)' if CLOCK == 'cpu' else 'wall time'}, "
             "best of interleaved rounds; ratios are robust to the machine's speed, absolute figures are not.", ""]
    lh = loop_vs_hand(H, 2 if quick else 3)
    lines += ["| loop (Panda, 7 joints, exact plant, 1 kHz ZOH, "
              f"{H:g} s) | hand loop [us/step] | `simulate` + CTC [us/step] | speed vs hand loop | target |", "|---|---|---|---|---|"]
    for integ, label in (("rk4", "RK4 (4 ABA per step)"), ("euler", "semi-implicit Euler (1 ABA)")):
        r = lh[integ]
        lines.append(f"| {label} | {r['hand']:.1f} | {r['simulate']:.1f} | **{r['hand'] / r['simulate']:.2f}x** | >= 1.5x |")
    rt = realtime_runs(H, 2)
    base = rt["rl_ppftc"]
    lines += ["", f"| RL-PPFTC on `panda_nofault` ({H:g} s) | us per control step, all in | real-time factor | vs RL-PPFTC | target |",
              "|---|---|---|---|---|"]
    for k, r in rt.items():
        target = "<= 33 us, >= 30x" if k == "rl_ppftc" else ("<= 1.3x" if k == "rl_ppftc+diagnosis" else "")
        lines.append(f"| {k} | {r['us_per_step']:.1f} | {r['realtime']:.1f}x | {r['us_per_step'] / base['us_per_step']:.2f}x | {target} |")
    lines.append(f"| (hand RK4 loop, same machine, same moment) | {lh['rk4']['hand']:.1f} | {1e3 / lh['rk4']['hand']:.1f}x | | |")
    steps = controller_steps(0.5 if quick else 1.0)
    rl = next(r["step"] for r in steps if r["name"] == "rl_ppftc")
    lines += ["", "Every registered controller's step on the Panda: `compute` timed inside a closed-loop run of `panda_nofault` "
              "with the controller's registry defaults:", "",
              "| controller | step [us] | vs RL-PPFTC step | compiled path | within target (compiled or <= 1.5x) |", "|---|---|---|---|---|"]
    for r in steps:
        ratio = r["step"] / rl
        ok = r["compiled"] or ratio <= 1.5
        note = (" (wrapped with diagnosis)" if r["wrapped"] else "") + ("" if r["completed"] else " (run diverged)")
        lines.append(f"| {r['name']}{note} | {r['step']:.1f} | {ratio:.2f}x | "
                     f"{'yes' if r['compiled'] else 'no'} | {'yes' if ok else '**no**'} |")
    ns = [2, 4, 7, 10, 15, 20] if quick else list(range(2, 21, 2))
    lin = linear_scaling(ns, 0.2 if quick else 0.5)
    lines += ["", "Cost against n (synthetic chains, RL-PPFTC + RK4 closed loop, whole `simulate`):", "",
              "| n | closed-loop step [us] | one ABA [us] |", "|---|---|---|"]
    lines += [f"| {n} | {c:.1f} | {a:.2f} |" for n, c, a in lin["rows"]]
    lines += ["", f"Straight-line fit: {lin['slope']:.2f} us per joint + {lin['intercept']:.1f} us, R^2 = {lin['r2']:.4f}, "
              f"largest deviation from the line {100 * lin['max_rel_dev']:.1f} %."]
    camp = campaign_overhead(2 if quick else 3)
    lines += ["", "Campaign worker, one 2 s case (best of rounds) [ms]: where the time goes outside the simulation:", "",
              "| case | validate | build (incl. plant URDF) | plant URDF alone | simulate | metrics | serialise | `engine.execute_case` whole | simulating |",
              "|---|---|---|---|---|---|---|---|---|"]
    for c in camp:
        share = c["share"]
        lines.append(f"| {c['case']} | {c['validate']:.1f} | {c['build']:.1f} | {c['plant_urdf']:.1f} | {c['simulate']:.1f} | "
                     f"{c['metrics']:.1f} | {c['serialise']:.2f} ({c['bytes'] / 1024:.0f} kB) | {c['run_case']:.1f} | {100 * share:.0f} % |")
    lines += ["", "(target: >= 90 % of a worker's time simulating: the share is simulate / (validate + build + simulate + metrics + "
              "serialise) within one round, best round; the plant URDF column is a second, separate build of the perturbed model, "
              "inside `build` in a real case; `execute_case` does not write files, the driver does.)"]
    cs = cold_start(2 if quick else 3)
    lines += ["", f"Cold start: `ppgeneric run scenarios/paper_2dof_nofault.toml --no-html` takes {cs['cold_best']:.2f} s (best; median "
              f"{cs['cold_median']:.2f} s) for {cs['warm']:.2f} s of warm in-process simulation of its {cs['horizon']:g} s: "
              f"**{cs['cold_best'] / cs['warm']:.2f}x** (target <= 1.6x); wall time of the command {cs['wall_best']:.2f} s. "
              f"Load average at the end: {_load()}."]
    lines += issue18_section(quick, {"hand": lh["rk4"]["hand"], "runs": rt, "steps": steps}, campaign)
    # every target of issue 13 against what was measured above
    rl_us = base["us_per_step"]
    diag = rt["rl_ppftc+diagnosis"]["us_per_step"] / rl_us
    worst = max((r for r in steps if not r["compiled"]), key=lambda r: r["step"], default=None)
    slow = [r["name"] for r in steps if not r["compiled"] and r["step"] / rl > 1.5]
    sim_share = min(c["share"] for c in camp)

    def verdict(ok: bool, miss: str) -> str:
        return "met" if ok else f"**missed**: {miss}"

    rk, eu = lh["rk4"]["hand"] / lh["rk4"]["simulate"], lh["euler"]["hand"] / lh["euler"]["simulate"]
    cold = cs["cold_best"] / cs["warm"]
    worst_ratio = worst["step"] / rl if worst else 0.0
    lines += ["", "| target (issue 13) | measured here | verdict |", "|---|---|---|",
              f"| CTC `simulate` >= 1.5x the hand loop's speed (RK4) | {rk:.2f}x | {verdict(rk >= 1.5, f'{1.5 / rk:.2f}x too slow')} |",
              f"| Euler plant >= 1.5x the hand Euler loop | {eu:.2f}x | {verdict(eu >= 1.5, f'{1.5 / eu:.2f}x too slow')} |",
              f"| RL-PPFTC on panda_nofault <= 33 us per step (>= 30x real time) | {rl_us:.1f} us ({1e3 / rl_us:.1f}x); hand loop here "
              f"{lh['rk4']['hand']:.1f} us (issue's machine: 32 us) | {verdict(rl_us <= 33.0, f'{rl_us / 33.0:.2f}x over')} |",
              f"| RL-PPFTC + diagnosis <= 1.3x RL-PPFTC | {diag:.2f}x | {verdict(diag <= 1.3, f'{diag / 1.3:.2f}x over')} |",
              f"| every controller compiled or <= 1.5x an RL-PPFTC step | worst uncompiled: "
              f"{worst['name'] if worst else '-'} {worst_ratio:.2f}x | {verdict(worst_ratio <= 1.5, 'uncompiled over 1.5x: ' + ', '.join(slow) + ' (wrappers on their general numpy path: the fast path needs the compiled diagnoser and a plain inner controller)')} |",
              f"| cold start <= 1.6x the warm simulation | {cold:.2f}x | {verdict(cold <= 1.6, 'the interpreter, numpy, pinocchio, pydantic and numba imports and numba loading each cached kernel (see the table of parts below), then the plots (matplotlib) and the CSV; trimesh, pandas and the study report are no longer imported by a run (issue 18)')} |",
              f"| campaign worker >= 90 % simulating (2 s cases) | {100 * sim_share:.0f} % (lowest case) | {verdict(sim_share >= 0.9, 'building the perturbed plant (URDF document round trip) and the scenario')} |",
              f"| cost linear in n, 2..20 | R^2 = {lin['r2']:.4f}, {100 * lin['max_rel_dev']:.1f} % off the line | "
              f"{verdict(lin['r2'] >= 0.99, 'not a straight line')} |"]
    return lines


def issue18_section(quick: bool, loops: dict | None = None, campaign: dict | None = None) -> list[str]:
    """Issue 18: cold and warm ``ppgeneric run`` (paper scenario, ``panda_nofault``), compile time, campaign throughput, targets.

    ``loops``: issue 13's figures of this run (``hand``: the hand RK4 loop [us/step], ``runs``:
    :func:`realtime_runs`, ``steps``: :func:`controller_steps`), for the target table;
    ``campaign``: a full campaign's :func:`campaign_record` (else its target says it was not measured).
    """
    clock = "CPU time of the command's process (`--clock cpu`)" if CLOCK == "cpu" else "wall time"
    lines = ["", "## Cold start and campaign throughput (issue 18)", "",
             f"Load average at the start: {_load()}. Times are {clock}. `first run` is the command with an empty numba "
             "cache (`NUMBA_CACHE_DIR` a new folder), as the first run on a fresh clone: it compiles every kernel the run uses; "
             "`cold` is a new process with the kernels cached; `warm` the simulation alone, in this process, kernels loaded.", "",
             "| `ppgeneric run` (default outputs: CSV, plots, animation.html) | simulated | first run | compiling (first - cold) | "
             "cold | warm simulation | cold / warm | target |", "|---|---|---|---|---|---|---|---|"]
    rows = {}
    for scenario in ("paper_2dof.toml", "panda_nofault.toml"):
        r = cold_start(1 if quick else 2, scenario, html=True, first=True)
        rows[scenario] = r
        target = "cold <= 2x warm; compiling <= 10 s" if scenario == "paper_2dof.toml" else "compiling <= 10 s"
        lines.append(f"| `{scenario}` | {r['horizon']:g} s | {r['first_cpu' if CLOCK == 'cpu' else 'first_wall']:.2f} s | "
                     f"{r['compile']:.2f} s | {r['cold_best']:.2f} s | {r['warm']:.2f} s | **{r['cold_best'] / r['warm']:.2f}x** | {target} |")
    parts = cold_parts("paper_2dof.toml", 1 if quick else 2)
    warm = rows["paper_2dof.toml"]["warm"]
    lines += ["", "Where a cold `ppgeneric run paper_2dof.toml` spends its CPU (each a new process, kernels cached, best of rounds; "
              "the increments are the differences between rows):", "",
              "| part | CPU [s] | increment [s] |", "|---|---|---|",
              f"| Python and numpy | {parts['interpreter']:.2f} | {parts['interpreter']:.2f} |",
              f"| + pinocchio, numba, pydantic and the package's run path (imports only) | {parts['imports']:.2f} | "
              f"{parts['imports'] - parts['interpreter']:.2f} |",
              f"| + the run, writing its data only (`--no-plots --no-html`) | {parts['data']:.2f} | {parts['data'] - parts['imports']:.2f} |",
              f"| + the PNG plots (`--no-html`) | {parts['plots']:.2f} | {parts['plots'] - parts['data']:.2f} |",
              f"| + `animation.html` (the default outputs) | {parts['all']:.2f} | {parts['all'] - parts['plots']:.2f} |",
              f"| (the warm simulation, in process) | {warm:.2f} | |", "",
              f"The imports alone are {parts['imports'] / warm:.2f}x the warm simulation, and the run without plots or page "
              f"{parts['data'] / warm:.2f}x: the target of 2x leaves {2 * warm - parts['imports']:.2f} s for the run and all its outputs.", ""]
    n = 4 if quick else 8
    c = campaign_throughput(n, 2, 8.0)
    full_s = c["per_case"] * c["total"]
    lines += ["", f"Campaign throughput: {c['cases']} cases of `arms_fault_campaign.toml` (every {c['total'] // c['cases']}th, "
              f"{c['horizon']:g} s each, statuses {', '.join(c['statuses'])}) on {c['workers']} local worker processes: "
              f"**{c['per_case']:.2f} s per case** of wall time ({c['per_case_worker']:.2f} s per case inside a worker; pool start "
              f"{c['startup']:.2f} s), **{100 * c['share']:.0f} % of the workers' time simulating**. "
              f"Extrapolated (not measured) to the full campaign's {c['total']} cases: {full_s / 60:.1f} min on {c['workers']} workers "
              "(with so few cases on a fresh pool, the workers' start, imports and kernel loading, is much of it; the target is judged "
              "on a measured full campaign below).", "",
              "Where the first run's time goes: numba compiling every kernel the run uses, once per clone (`cache=True`; "
              "a second process loads them). RL-PPFTC's `packed_pre` and `packed_adapt` are each one kernel (their bodies "
              "were 48- and 43-argument callees, compiled alone and again around their caller) and the plant's stage and "
              "force kernels have one specialisation each (module constants passed as indices were numba literals, one "
              "compile per value; on the slower VM under load, not in this run: about 6 s of CPU each for the two RL-PPFTC kernels "
              "and 2 s for the stage), numba's own front end rather than LLVM (`NUMBA_OPT=0` saves about a third). A run of the recommended "
              "`rl_ppftc_fdi` (every arm scenario, `run --robot`; neither row above) also compiles the diagnoser's "
              "`update_full` kernel once (on the slower VM at load 7, not in this run: about 10 s of CPU more; `np.dot` alone "
              "about 2.6 s of it). A cold run's remainder: "
              "the interpreter with numpy, pinocchio, pydantic and numba, numba loading each cached kernel, the plots "
              "(matplotlib's axes, ticks and PNG writing; each figure is drawn once and cropped, where `bbox_inches='tight'` "
              "drew it three times; lines are drawn with at most 4000 points; `timeseries.npz` is not compressed) and, with `animation.html`, meshcat and Pinocchio's meshcat visualizer (loaded "
              "without `pinocchio.visualize`'s other visualizers, whose viser one imports trimesh). A run imports trimesh "
              "and scipy.spatial for no page, matplotlib only to plot, pandas and Dask only in campaigns.", ""]
    if campaign is not None:
        st = ", ".join(f"{v} {k}" for k, v in sorted(campaign["statuses"].items()))
        lines += [f"**The full campaign, measured:** `{campaign['folder']}` ({campaign['sweep']}, source revision "
                  f"{', '.join(campaign['revisions'])}): {campaign['cases']} cases ({st}) in **{campaign['wall']:.1f} s** "
                  f"({campaign['wall'] / 60:.1f} min) from the first case's start to the last one's end, on {campaign['workers']} "
                  f"worker processes; median case {campaign['median_case']:.2f} s; {100 * campaign['share']:.0f} % of the workers' "
                  "time in the cases' own simulations (the rest: each case's two feasibility-ORACLE runs, building and assessing).", ""]
    if loops is not None:
        lines += issue18_targets(rows, loops, campaign)
    lines += fdi_parts_lines(fdi_step_parts(0.3 if quick else 1.0, 300 if quick else 2000))
    return lines


def fdi_parts_lines(f: dict) -> list[str]:
    """:func:`fdi_step_parts` as a table and its reading."""
    labels = {"coriolis": "Pinocchio's Coriolis matrix (`C0^T v`)", "tanh": "the drive loss's `tanh(v / v_c)` (numpy)",
              "fast_step": "kernel `fast_step` (gate, reference and command into the diagnoser; its update; partition check, divisors)",
              "command": "kernel `command` (compensation, division)"}
    st = f["steps"]
    lines = ["", "Where the recommended controller's step goes beyond a plain RL-PPFTC step (Panda, `panda_nofault`; the two steps "
             f"timed in closed loop, each part alone on a real step's arguments, medians): `rl_ppftc_fdi` {st['rl_ppftc_fdi']:.1f} us "
             f"against `rl_ppftc` {st['rl_ppftc']:.1f} us, **{f['extra']:.1f} us more** ({st['rl_ppftc_fdi'] / st['rl_ppftc']:.2f}x).", "",
             "| part | us per step | share of the extra |", "|---|---|---|"]
    for k, v in f["parts"].items():
        lines.append(f"| {labels.get(k, k)} | {v:.2f} | {100 * v / f['extra']:.0f} % |")
    lines.append(f"| the wrapper's Python (the rest) | {f['python']:.2f} | {100 * f['python'] / f['extra']:.0f} % |")
    lines += ["", f"The 1.3x target leaves {f['budget']:.1f} us (0.3 x the RL-PPFTC step) for all of it. The Coriolis matrix, the tanh "
              f"and the diagnoser's kernel (`fast_step`) alone take {f['floor']:.1f} us: "
              + ("within it." if f["floor"] <= f["budget"] else
                 f"{f['floor'] / f['budget']:.2f}x the budget before any glue, so the target needs a diagnoser that does not "
                 "evaluate `C0(q, v)` (another residual, other numbers), not a faster wrapper.") ]
    return lines


def issue18_targets(cold: dict, loops: dict, campaign: dict | None) -> list[str]:
    """Issue 18's targets against the figures measured in this bench run (and a full campaign's record)."""
    def verdict(ok: bool, miss: str) -> str:
        return "met" if ok else f"**missed** by {miss}"

    hand, runs, steps = loops["hand"], loops["runs"], loops["steps"]
    by = {r["name"]: r["step"] for r in steps}
    fdi_step = by["rl_ppftc_fdi"] / by["rl_ppftc"]
    rl_loop = hand / runs["rl_ppftc"]["us_per_step"]
    fdi_loop = hand / runs["rl_ppftc_fdi"]["us_per_step"]
    paper, panda = cold["paper_2dof.toml"], cold["panda_nofault.toml"]
    cw = paper["cold_best"] / paper["warm"]
    compile_s = max(paper["compile"], panda["compile"])
    rows = ["", "| target (issue 18) | measured in this run | verdict |", "|---|---|---|",
            f"| `rl_ppftc_fdi` step <= 1.3x a plain RL-PPFTC step | {fdi_step:.2f}x ({by['rl_ppftc_fdi']:.1f} against "
            f"{by['rl_ppftc']:.1f} us) | {verdict(fdi_step <= 1.3, f'{fdi_step / 1.3:.2f}x')} |",
            f"| RL-PPFTC closed loop on `panda_nofault` >= 1.0x the hand RK4 loop | {rl_loop:.2f}x | "
            f"{verdict(rl_loop >= 1.0, f'{1.0 / rl_loop:.2f}x')} |",
            f"| the recommended `rl_ppftc_fdi` closed loop >= 0.8x the hand loop | {fdi_loop:.3f}x | "
            f"{verdict(fdi_loop >= 0.8, f'{0.8 / fdi_loop:.3f}x')} |",  # 3 digits: this one sits near its target
            f"| cold `ppgeneric run` of the paper scenario <= 2x its warm simulation | {cw:.2f}x | "
            f"{verdict(cw <= 2.0, f'{cw / 2.0:.2f}x (the imports alone are above it, see the table of parts)')} |",
            f"| a fresh clone's first run compiles for <= 10 s | paper {paper['compile']:.2f} s, Panda {panda['compile']:.2f} s | "
            f"{verdict(compile_s <= 10.0, f'{compile_s - 10.0:.2f} s')} |"]
    if campaign is None:
        rows.append("| the full arms campaign (832 cases) <= 10 min on 2 cores | not measured in this run "
                    "(`ppgeneric bench --campaign DIR` reads a finished one, `--full-campaign` runs it) | not judged |")
    else:
        full = campaign["cases"] >= 832 and campaign["workers"] <= 2
        rows.append(f"| the full arms campaign (832 cases) <= 10 min on 2 cores | {campaign['wall'] / 60:.1f} min, "
                    f"{campaign['cases']} cases on {campaign['workers']} workers | "
                    + (verdict(campaign["wall"] <= 600.0, f"{campaign['wall'] / 600.0:.2f}x") if full else "not judged (not the full campaign on 2 workers)")
                    + " |")
    return rows


# --------------------------------------------------------------------------- issue 19: the IK's share of a task-space run


def task_ik_cost(scenario: Path, horizon: float | None = None, rounds: int = 2) -> dict:
    """The IK of a task-space scenario against the rest of its run [s], best of ``rounds`` on :data:`CLOCK`.

    ``ik``: pink's IK along the whole path (``build_task_reference``, what ``build`` does for a
    ``kind = "task"`` reference); ``build``: the whole ``build`` (IK included); ``simulate``: the
    closed-loop run (the joint reference sampled from the IK's spline). The run without the IK is
    ``build - ik + simulate``.
    """
    import tomllib

    from .api import run_setup
    from .scenario.assembly import build, build_reference, build_robot
    from .scenario.schema import scenario_from_dict

    data = tomllib.loads(Path(scenario).read_text())
    if horizon is not None:
        data["simulation"]["horizon"] = float(horizon)
    sc = scenario_from_dict(data, Path(scenario).parent)
    robot = build_robot(sc)
    import pink  # noqa: F401  (imported once, outside the timing: a run imports it once too)
    import qpsolvers  # noqa: F401

    clock = _clock()
    best = {"ik": np.inf, "build": np.inf, "simulate": np.inf}
    for _ in range(rounds):
        t0 = clock()
        build_reference(sc, robot)
        best["ik"] = min(best["ik"], clock() - t0)
        t0 = clock()
        setup = build(sc)
        best["build"] = min(best["build"], clock() - t0)
        run_setup(setup, horizon=0.05)  # kernels loaded
        setup = build(sc)
        t0 = clock()
        run_setup(setup)
        best["simulate"] = min(best["simulate"], clock() - t0)
    without = best["build"] - best["ik"] + best["simulate"]
    return {"scenario": Path(scenario).name, "horizon": sc.simulation.horizon, "knots": len(setup.reference.solution.t),
            **best, "without": without, "share": best["ik"] / without}


def issue19_section(quick: bool) -> list[str]:
    """Issue 19: what pink's IK of a task-space path adds to a run's time (target <= 20 %)."""
    names = ["panda_task_circle.toml", "xarm7_task_circle.toml", "ur5_task_circle.toml"]
    rows = [task_ik_cost(REPO / "scenarios" / n, 3.0 if quick else None, 1 if quick else 2)
            for n in names if (REPO / "scenarios" / n).is_file()]
    unit = "s of CPU time of this process" if CLOCK == "cpu" else "s of wall time"
    lines = ["", "## The IK of a task-space reference (issue 19)", "",
             f"Load average at the start: {_load()}. Best of rounds, in {unit}. `IK`: pink's differential IK along the "
             "whole path before the run (what `build` does for `[reference] kind = \"task\"`); the run without the IK is "
             "the rest of `build` plus `simulate` (the closed loop, sampling the IK's spline). A reconfiguration "
             "(`task_reconfig`) solves the remaining path once more when the diagnoser declares a joint, not counted here.", "",
             "| scenario | simulated | knots | IK | build (with IK) | simulate | run without the IK | IK adds | target |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        verdict = "met" if r["share"] <= 0.2 else f"**missed** by {100 * (r['share'] - 0.2):.1f} points"
        lines.append(f"| `{r['scenario']}` | {r['horizon']:g} s | {r['knots']} | {r['ik']:.2f} | {r['build']:.2f} | "
                     f"{r['simulate']:.2f} | {r['without']:.2f} | **{100 * r['share']:.1f} %** | <= 20 %: {verdict} |")
    return lines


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
    global CLOCK
    CLOCK = getattr(args, "clock", "cpu") or "cpu"
    campaign = None
    if getattr(args, "full_campaign", None):
        campaign = run_full_campaign(Path(args.full_campaign))
    elif getattr(args, "campaign", None):
        campaign = campaign_record(Path(args.campaign))
    text, curve = run_benchmarks(quick=args.quick, campaign=campaign)
    print(text)
    if args.out:
        out = Path(args.out)
        atomic_write_text(out, "# Benchmarks\n\nWritten by `ppgeneric bench`.\n\n" + text + f"\n![cost per step against n]({out.stem}_scaling.png)\n")
        plot_scaling(out.with_name(out.stem + "_scaling.png"), curve)
        print(f"written: {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(cmd_bench(argparse.Namespace(quick="--quick" in sys.argv, out=None, clock="cpu", campaign=None, full_campaign=None)))
