"""Declaration latency and false declarations of the recommended controller's diagnoser (issue 17).

Faulty runs: for each arm, mode (jammed, stuck, outage) and joint (first, middle, last), run ``rl_ppftc_fdi``
on the ``ppgeneric run --robot`` defaults (drives ``auto``: armature, damping, friction) with that fault from
``--start`` and record: when (if) the faulty joint was declared dead, whether it was declared locked, whether
and when it left half its envelope (``|e| > 0.5 x`` its task envelope after the fault: the cases the issue's
stuck/outage target counts), and any other joint declared (a wrong declaration).
Fault-free runs (``--seeds N``): every arm over plant seeds 0..N-1 (the perturbation's seed), over
``--free-horizon``; any declaration is a false one.

Targets (issue 17): jammed declared within 0.1 s; stuck/outage within 0.5 s in >= 95 % of the cases where
the joint leaves half its envelope; no false declaration fault-free over 10 seeds on every arm.

    nice -n 10 python scripts/declaration_latency.py [--robots ur5 panda ...] [--seeds 10] [--no-faults]
    nice -n 10 python scripts/declaration_latency.py --cases RESULTS/cases/ID.toml ...   # rerun campaign cases

``--cases``: rerun saved campaign cases (their TOML) and print every declaration, whether the faulty joint
was declared, and the campaign's ``recovered`` / ``excursion_ratio`` verdict of this run.

Measures only; prints one line per run, the per-mode and per-arm summaries and the wall time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ppgeneric.campaigns.assessors import task_envelope
from ppgeneric.campaigns.robot_base import derive_base
from ppgeneric.scenario.assembly import build, run_setup
from ppgeneric.scenario.schema import scenario_from_dict

MODES = ("jammed", "stuck", "outage")
TARGET = {"jammed": 0.1, "stuck": 0.5, "outage": 0.5}
ROBOTS = ["ur5", "panda", "kinova", "z1", "xarm7", "chain:6:1", "chain:10:1"]


def _run(rb, robot: str, faults: list[dict], seed: int | None, horizon: float, track_gate: float | str | None = None,
         sensitivity_command: str | None = None, test_excitation_fraction: float | None = None):
    d = dict(rb.data)
    d["faults"] = faults
    if track_gate is not None:  # a measurement of the gate's effect, not a per-arm setting
        d["controller"] = {**d["controller"], "accommodation": {**d["controller"].get("accommodation", {}), "track_gate": track_gate}}
    for key, val in (("sensitivity_command", sensitivity_command), ("test_excitation_fraction", test_excitation_fraction)):
        if val is not None:  # a diagnoser option (a measurement of it, not a per-arm setting)
            d["controller"] = {**d["controller"], "diagnosis": {**(d["controller"].get("diagnosis") or {}), key: val}}
    if seed is not None:
        d["plant"] = {**d["plant"], "perturbation": {**d["plant"]["perturbation"], "seed": int(seed)}}
    d["simulation"] = {**d["simulation"], "horizon": horizon}
    setup = build(scenario_from_dict(d, rb.base_dir, f"{robot} {faults} seed {seed}"))
    return setup, run_setup(setup)


def rerun_cases(paths: list[str]) -> None:
    from ppgeneric.campaigns.assessors import recovery
    from ppgeneric.metrics import Metrics
    from ppgeneric.scenario import load_scenario

    for path in paths:
        t0 = time.perf_counter()
        setup = build(load_scenario(path))
        res = run_setup(setup)
        rec = recovery(setup, res, Metrics.of(res, setup.steady_from))
        faults = [(setup.robot.joint_names[f.joint], f.mode, f.start) for f in setup.plant.faults.faults]
        decl = [(x["joint"], round(x["t"], 3), x.get("test", "sensitivity"), bool(x.get("locked"))) for x in res.controller_report["diagnosis"]["declarations"]]
        print(f"{path}: faults={faults} declared={decl} completed={res.completed} recovered={rec['recovered']} "
              f"excursion_ratio={rec['excursion_ratio']:.3f} wall={time.perf_counter() - t0:.1f}s", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=ROBOTS)
    ap.add_argument("--modes", nargs="+", default=list(MODES))
    ap.add_argument("--horizon", type=float, default=4.5)
    ap.add_argument("--start", type=float, default=3.0)
    ap.add_argument("--seeds", type=int, default=0, help="fault-free runs over N plant seeds from --first-seed (0: none)")
    ap.add_argument("--first-seed", type=int, default=0, help="fault-free seeds start here")
    ap.add_argument("--free-horizon", type=float, default=8.0)
    ap.add_argument("--no-faults", action="store_true", help="only the fault-free runs")
    ap.add_argument("--cases", nargs="+", help="rerun these saved campaign cases (TOML) instead")
    ap.add_argument("--track-gate", type=lambda x: x if x == "off" else float(x), default=None,
                    help="the accommodation's track_gate (fraction of the envelope, or 'off') instead of the preset's, to measure its effect")
    ap.add_argument("--sensitivity-command", choices=("applied", "demand"), default=None,
                    help="the diagnoser's sensitivity_command instead of the preset's, to measure its effect")
    ap.add_argument("--test-excitation-fraction", type=float, default=None,
                    help="the diagnoser's test_excitation_fraction (0: the absolute excitation), to measure its effect")
    a = ap.parse_args()
    if a.cases:
        return rerun_cases(a.cases)
    t_all = time.perf_counter()
    rows, free = [], []
    for robot in a.robots:
        rb = derive_base(robot, ".", {"horizon": a.horizon, "T_d": 2.0})
        names = [t["joint"] for t in rb.data["reference"]["terms"]]
        n = len(names)
        for seed in range(a.first_seed, a.first_seed + a.seeds):
            t0 = time.perf_counter()
            setup, res = _run(rb, robot, [], seed, a.free_horizon, a.track_gate, a.sensitivity_command,
                              a.test_excitation_fraction)
            decl = res.controller_report["diagnosis"]["declarations"]
            free.append(dict(robot=robot, seed=seed, declared=[(x["joint"], round(x["t"], 3), x.get("test", "sensitivity")) for x in decl],
                             completed=res.completed))
            print(f"{robot:10s} fault-free seed {seed}: declared={free[-1]['declared']} completed={res.completed} "
                  f"wall={time.perf_counter() - t0:.1f}s", flush=True)
        if a.no_faults:
            continue
        for mode in a.modes:
            for j in sorted({0, n // 2, n - 1}):
                t0 = time.perf_counter()
                setup, res = _run(rb, robot, [{"joint": names[j], "mode": mode, "start": a.start}], None, a.horizon, a.track_gate,
                                  a.sensitivity_command, a.test_excitation_fraction)
                env = task_envelope(setup)[j]
                i = setup.robot.joint_names.index(names[j])
                after = res.t >= a.start
                out = np.abs(res.error[:, i]) > 0.5 * env
                k_out = np.flatnonzero(after & out)
                left_half = bool(k_out.size)
                t_left = float(res.t[k_out[0]]) - a.start if left_half else float("nan")
                decl = res.controller_report["diagnosis"]["declarations"]
                own = [x for x in decl if x["joint"] == names[j]]
                lat = own[0]["t"] - a.start if own else float("nan")
                locked = bool(own and own[0].get("locked"))
                others = sorted({x["joint"] for x in decl if x["joint"] != names[j]})
                rows.append(dict(robot=robot, mode=mode, joint=names[j], latency=lat, locked=locked, left_half=left_half,
                                 t_left=t_left, completed=res.completed, others=others))
                print(f"{robot:10s} {mode:7s} {names[j]:22s} declared={'%.3f s' % lat if own else 'no':>9s} locked={locked!s:5s} "
                      f"left_half_envelope={'%.3f s' % t_left if left_half else 'no':>8s} completed={res.completed!s:5s} "
                      f"other_declared={others} wall={time.perf_counter() - t0:.1f}s", flush=True)
    if rows:
        print("\nper mode (target: jammed <= 0.1 s in every case; stuck/outage <= 0.5 s in >= 95 % of the cases leaving half the envelope)")
        for mode in a.modes:
            g = [r for r in rows if r["mode"] == mode]
            lim = TARGET[mode]
            base = g if mode == "jammed" else [r for r in g if r["left_half"]]
            ok = [r for r in base if r["latency"] <= lim]
            lat = np.array([r["latency"] for r in g if np.isfinite(r["latency"])])
            print(f"  {mode:7s}: {len(g)} runs, declared {len(lat)}, locked {sum(r['locked'] for r in g)}; counted {len(base)}, "
                  f"within {lim:g} s {len(ok)} ({100 * len(ok) / max(len(base), 1):.0f} %)",
                  f"latency median {np.median(lat):.3f} s, max {lat.max():.3f} s" if lat.size else "",
                  f"; runs with another joint declared: {sum(bool(r['others']) for r in g)}")
        print("per arm: counted cases within target / counted")
        for robot in a.robots:
            g = [r for r in rows if r["robot"] == robot]
            cells = []
            for mode in a.modes:
                base = [r for r in g if r["mode"] == mode and (mode == "jammed" or r["left_half"])]
                cells.append(f"{mode} {sum(r['latency'] <= TARGET[mode] for r in base)}/{len(base)}")
            print(f"  {robot:10s} " + ", ".join(cells) + f"; wrong joint declared in {sum(bool(r['others']) for r in g)} runs")
    if free:
        bad = [f for f in free if f["declared"]]
        print(f"\nfault-free: {len(free)} runs, {len(bad)} with a (false) declaration, {sum(not f['completed'] for f in free)} not completed")
        for robot in a.robots:
            g = [f for f in free if f["robot"] == robot]
            if g:
                print(f"  {robot:10s} {sum(bool(f['declared']) for f in g)}/{len(g)} false: " + "; ".join(f"seed {f['seed']}: {f['declared']}" for f in g if f["declared"]))
    print(f"total wall time {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
