"""A bounded fault campaign over arms and seeded random chains, on the ``ppgeneric run --robot`` defaults.

Every case is the scenario :func:`ppgeneric.defaults.derive_scenario` derives
for the arm (what a new user gets from ``ppgeneric run --robot ARM``), over a
short horizon, with one fault (or none) on one joint from ``--fault-at`` and
the plant perturbation's seed varied. Cases run in-process in a pool of
``--workers`` processes. Per case: diverged, ``excursion_ratio`` and
``recovered`` (:mod:`ppgeneric.recovery`), the diagnoser's declarations when
the controller has one. A table per arm and mode is printed.

Examples::

    python scripts/arms_check.py --arms panda,chain4,chain8 --modes none
    python scripts/arms_check.py --modes none,loe0.5,loe0.2,bias0.1,bias0.3,stuck,outage --seeds 1,2
    python scripts/arms_check.py --set controller.clamp_fraction=0.9 ...     # compare a variant
    python scripts/arms_check.py --modes none --seeds 1,2,3,4,5,6,7,8,9,10 --drives bare   # the bare URDFs

Arms: example-robot-data names (ur5, panda, kinova, z1, xarm7) or ``chainN`` / ``chainN:SEED``
(:func:`ppgeneric.synthetic.random_chain` with ``N`` links, seed 0 or SEED) or ``benchN``
(the benchmark's :func:`ppgeneric.synthetic.chain_urdf`).
Modes: ``none``, ``loeX`` (effectiveness X), ``biasX`` (X times the joint's
effort limit), ``stuck`` (held at its command), ``outage``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

DEFAULT_ARMS = "ur5,panda,kinova,z1,xarm7,chain3,chain6,chain10"
DEFAULT_MODES = "none,loe0.5,loe0.2,bias0.1,bias0.3,stuck,outage"
_cache: dict = {}
_tmp = Path(tempfile.gettempdir()) / f"arms_check_{os.getuid()}"


def _source(arm: str) -> str:
    if arm.startswith("chain"):  # chainN (seed 0) or chainN:SEED
        from ppgeneric.synthetic import write_random_chain

        _tmp.mkdir(exist_ok=True)
        n, _, s = arm[5:].partition(":")
        n, seed = int(n), int(s or 0)
        path = _tmp / f"random_chain{n}_s{seed}.urdf"
        if not path.exists():
            write_random_chain(path, n, seed)
        return str(path)
    if arm.startswith("bench"):  # the benchmark's chain (synthetic.chain_urdf), as a URDF: no armature
        from ppgeneric.synthetic import write_chain_urdf

        _tmp.mkdir(exist_ok=True)
        path = _tmp / f"bench_chain{int(arm[5:])}.urdf"
        if not path.exists():
            write_chain_urdf(path, int(arm[5:]))
        return str(path)
    return arm


#: the drives setting of every derived scenario (--drives)
DRIVES = {"setting": "auto"}


def _derived(arm: str, controller: str, horizon: float):
    key = (arm, controller, horizon, DRIVES["setting"])
    if key not in _cache:
        import warnings

        from ppgeneric.scenario.derive import derive_scenario

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _cache[key] = derive_scenario(_source(arm), controller=controller, horizon=horizon, drives=DRIVES["setting"])
    return _cache[key]


def _fault(mode: str, joint: str, effort: float, t0: float) -> list[dict]:
    if mode == "none":
        return []
    if mode.startswith("loe"):
        return [dict(joint=joint, mode="loe", start=t0, effectiveness=float(mode[3:]))]
    if mode.startswith("bias"):
        return [dict(joint=joint, mode="bias", start=t0, value=float(mode[4:]) * effort)]
    if mode in ("stuck", "outage", "jammed"):
        return [dict(joint=joint, mode=mode, start=t0)]
    raise ValueError(f"unknown mode {mode!r}")


def _torque_feasible(der, mode: str, j, effort: np.ndarray):
    """A necessary condition only (None: not decided here): can the faulty joint still give the torque
    the reference needs on the nominal model, max_t |tau_ref,j|? LOE: xi x limit; bias b: |tau_ref - b| <= limit.
    Stuck and outage need the feasibility oracle (the healthy joints must carry the dead one)."""
    if j is None:
        return True
    if mode.startswith("loe") or mode.startswith("bias"):
        from ppgeneric.scenario.derive import reference_torques

        key = ("tau", id(der))
        if key not in _cache:
            r = der.assumptions["reference"]
            _cache[key] = reference_torques(der.robot, np.asarray(der.assumptions["home"]), np.asarray(r["amplitude"]),
                                            np.asarray(r["omega"]), der.scenario.simulation.horizon)
        tau = _cache[key][:, j]
        if mode.startswith("loe"):
            return bool(np.abs(tau).max() < float(mode[3:]) * effort[j])
        b = float(mode[4:]) * effort[j]
        return bool(np.abs(tau - b).max() < effort[j])
    return None


def _set(d: dict, dotted: str, value) -> None:
    keys = dotted.split(".")
    for k in keys[:-1]:
        d = d.setdefault(k, {})
    d[keys[-1]] = value


def run_case(case: dict) -> dict:
    """Run one case; return its row (never raises: an exception is recorded)."""
    import warnings

    from ppgeneric.api import run_setup
    from ppgeneric.recovery import recovery
    from ppgeneric.scenario import build, scenario_from_dict, scenario_to_dict

    t_start = time.process_time()
    row = {k: case[k] for k in ("arm", "mode", "joint", "seed", "controller")}
    DRIVES["setting"] = row["drives"] = case.get("drives", "auto")
    try:
        der = _derived(case["arm"], case["controller"], case["horizon"])
        data = scenario_to_dict(der.scenario)
        data["plant"]["perturbation"]["seed"] = int(case["seed"])
        names = der.robot.joint_names
        effort = np.asarray(der.assumptions["torque_limit"])
        j = case["joint"]
        data["faults"] = _fault(case["mode"], names[j], float(effort[j]), case["fault_at"]) if j is not None else []
        for k, v in case.get("set", {}).items():
            _set(data, k, v)
        sc = scenario_from_dict(data, base_dir=".", where="(arms_check)")
        robot = der.robot.copy()
        robot.set_gravity(sc.robot.gravity)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            setup = build(sc, robot)
            result = run_setup(setup)
        T_d = sc.simulation.T_d
        tr = setup.controller.inner.transformation if hasattr(setup.controller, "inner") else setup.controller.transformation
        env = np.tan(tr.angle.aleph_inf)
        dead = [names[j]] if case["mode"] in ("stuck", "outage", "jammed") else []
        starts = [f["start"] for f in data["faults"]]
        rec = recovery(result, starts, T_d, env, dead)
        # tracking before any fault: RMS over [T_d, first fault) of each joint's error in units of its envelope, worst joint
        tt = np.asarray(result.t)
        win = (tt >= T_d) & (tt < (min(starts) if starts else np.inf))
        if win.any():
            row["track_rms"] = float(np.max(np.sqrt(np.mean((np.asarray(result.error)[win] / env) ** 2, axis=0))))
        row["torque_feasible"] = _torque_feasible(der, case["mode"], j, effort)
        row.update(diverged=rec.diverged, ratio=rec.excursion_ratio, recovered=rec.recovered, worst=rec.worst_joint,
                   worst_t=rec.worst_time, t_end=float(result.t[-1]) if len(result.t) else 0.0)
        rep = result.controller_report or {}
        diag = rep.get("diagnosis")
        if diag is not None:
            decl = diag.get("declarations", [])
            row["declared"] = [(d["joint"], round(d["t"], 4)) for d in decl]
            if dead:
                mine = [d["t"] for d in decl if d["joint"] == dead[0]]
                row["declared_after"] = (min(mine) - case["fault_at"]) if mine else None
            row["false_declarations"] = [d["joint"] for d in decl if d["joint"] not in dead]
        row["episodes"] = rep.get("envelope", {}).get("violations")
        wn = rep.get("final_weight_norms")
        if wn:
            row["max_wU"] = float(max(max(wn["U1"]), max(wn["U2"])))
        sat = rep.get("saturation", {}).get("torque_saturated_s")
        if sat:
            row["sat_s"] = float(max(sat.values()))
    except Exception as e:  # recorded, not lost
        row.update(diverged=True, ratio=float("inf"), recovered=False, error=f"{type(e).__name__}: {e}")
    row["cpu_s"] = time.process_time() - t_start
    return row


def cases(args) -> list[dict]:
    out = []
    sets = {}
    for s in args.set or []:
        k, v = s.split("=", 1)
        sets[k] = json.loads(v)
    for arm in args.arms.split(","):
        der = _derived(arm, args.controller, args.horizon)
        n = der.robot.nv
        joints = list(range(n))
        if args.max_joints and n > args.max_joints:  # evenly spread subsample
            joints = sorted({int(round(x)) for x in np.linspace(0, n - 1, args.max_joints)})
        for mode in args.modes.split(","):
            for seed in [int(s) for s in args.seeds.split(",")]:
                for j in ([None] if mode == "none" else joints):
                    out.append(dict(arm=arm, mode=mode, joint=j, seed=seed, controller=args.controller, horizon=args.horizon,
                                    fault_at=args.fault_at, set=sets, drives=args.drives))
    return out


def table_feasible(rows: list[dict]) -> str:
    """Per mode: recovered among the cases the necessary torque condition does not rule out."""
    out = []
    for m in dict.fromkeys(r["mode"] for r in rows):
        rs = [r for r in rows if r["mode"] == m]
        ok = [r for r in rs if r.get("torque_feasible") is not False]
        out.append(f"{m}: {sum(r['recovered'] for r in ok)}/{len(ok)} recovered, ratio<=5 in {sum(r['ratio'] <= 5 for r in ok)}/{len(ok)}"
                   f" ({len(rs) - len(ok)} ruled out: the joint lacks the torque)")
    return "\n".join(out)


def table(rows: list[dict]) -> str:
    by = defaultdict(list)
    for r in rows:
        by[(r["arm"], r["mode"])].append(r)
    arms = list(dict.fromkeys(r["arm"] for r in rows))
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    lines = ["| arm | " + " | ".join(modes) + " |", "|---|" + "---|" * len(modes)]
    for a in arms:
        cells = []
        for m in modes:
            rs = by.get((a, m), [])
            if not rs:
                cells.append("-")
                continue
            ok = sum(r["recovered"] for r in rs)
            div = sum(r["diverged"] for r in rs)
            worst = max(r["ratio"] for r in rs)
            cells.append(f"{ok}/{len(rs)}" + (f" ({div} div)" if div else "") + f" max {worst:.3g}")
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--arms", default=DEFAULT_ARMS)
    ap.add_argument("--modes", default=DEFAULT_MODES)
    ap.add_argument("--seeds", default="1,2", help="plant perturbation seeds")
    ap.add_argument("--controller", default="rl_ppftc_fdi")
    ap.add_argument("--horizon", type=float, default=5.0)
    ap.add_argument("--fault-at", type=float, default=2.0)
    ap.add_argument("--max-joints", type=int, default=0, help="faults on at most this many joints per arm (0: all)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--drives", default="auto", choices=("auto", "bare"), help="joint drives of every arm (ppgeneric.drives)")
    ap.add_argument("--set", action="append", help="scenario override KEY=JSON, e.g. controller.gains.k1=20")
    ap.add_argument("--json", help="write every row to this file")
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE.json", "AFTER.json"),
                    help="print both tables over the cases the two files share (no run)")
    args = ap.parse_args(argv)
    if args.compare:
        rows = [json.loads(Path(f).read_text()) for f in args.compare]
        key = lambda r: (r["arm"], r["mode"], r["joint"], r["seed"])  # noqa: E731
        shared = set(map(key, rows[0])) & set(map(key, rows[1]))
        for f, rs in zip(args.compare, rows):
            rs = [r for r in rs if key(r) in shared]
            for r in rs:
                r["ratio"] = float(r["ratio"])
            print(f"{f}: {len(rs)} cases, recovered {sum(r['recovered'] for r in rs)}, diverged {sum(r['diverged'] for r in rs)}")
            print(table(rs))
            print()
        return 0
    DRIVES["setting"] = args.drives
    todo = cases(args)
    print(f"{len(todo)} cases, controller {args.controller}, horizon {args.horizon:g} s, fault at {args.fault_at:g} s, "
          f"seeds {args.seeds}, {args.workers} workers; load {os.getloadavg()[0]:.2f}", flush=True)
    t0 = time.time()
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as ex:
            rows = list(ex.map(run_case, todo, chunksize=1))
    else:
        rows = [run_case(c) for c in todo]
    print(table(rows))
    print(table_feasible(rows))
    diag = [r for r in rows if "false_declarations" in r]
    if diag:
        ff = [r for r in diag if r["mode"] == "none"]
        print(f"diagnosis: fault-free runs with a false declaration: {sum(bool(r['false_declarations']) for r in ff)}/{len(ff)}; "
              f"faulty runs declaring a healthy joint dead: {sum(bool(r['false_declarations']) for r in diag if r['mode'] != 'none')}"
              f"/{sum(r['mode'] != 'none' for r in diag)}")
        dead = [r for r in diag if r["mode"] in ("stuck", "outage", "jammed")]
        if dead:
            lat = [r.get("declared_after") for r in dead]
            ok = sum(x is not None and x <= 0.5 for x in lat)
            print(f"  dead joints declared within 0.5 s: {ok}/{len(dead)}; never declared: {sum(x is None for x in lat)}; "
                  f"latencies [s] median {np.median([x for x in lat if x is not None]) if any(x is not None for x in lat) else float('nan'):.3f}")
    tr = [r for r in rows if r.get("track_rms") is not None]
    if tr:
        by_arm = defaultdict(list)
        for r in tr:
            by_arm[r["arm"]].append(r["track_rms"])
        print("tracking before the fault (RMS error / envelope, worst joint; median and max over the cases): "
              + ", ".join(f"{a} {np.median(v):.3f}/{max(v):.3f}" for a, v in by_arm.items()))
    bad = [r for r in rows if not r["recovered"]]
    for r in bad[:40]:
        print("  FAIL", {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items() if k not in ("controller",)})
    if len(bad) > 40:
        print(f"  ... {len(bad) - 40} more failures")
    ok = sum(r["recovered"] for r in rows)
    print(f"recovered {ok}/{len(rows)}, diverged {sum(r['diverged'] for r in rows)}, wall {time.time() - t0:.0f} s, "
          f"cpu {sum(r['cpu_s'] for r in rows):.0f} s, load {os.getloadavg()[0]:.2f}")
    if args.json:
        tmp = Path(args.json).with_suffix(".tmp")
        tmp.write_text(json.dumps(rows, indent=1, default=str))
        os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
