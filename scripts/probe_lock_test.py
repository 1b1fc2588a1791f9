"""The lock test's statistics, sample by sample, on one run (issue 17: light-joint jams).

    nice -n 10 python scripts/probe_lock_test.py CASE.toml [--joint J] [--horizon H] [--every 5] [--from T] [--to T]
    nice -n 10 python scripts/probe_lock_test.py --robot chain:10:1 --seed 0 [--horizon 8]   # fault-free

Runs the case with the diagnoser's numpy path (the reference, bit-equal to the kernel) and records, at each
lock step, per joint: ``|v|``, the still and should-move ages, the residual's move since the joint came to rest
``|r - r_still0|``, the noise ``sigma`` and the drive's nominal numbers (Coulomb friction ``F0``, effort limit, the
mass matrix's diagonal ``M0_ii``) and the floor the test compares with (``Diagnoser._lock_floor``, or on main before it
the 1 N m ``test_excitation``). ``--joint``: print that joint's trace. Always prints, per joint, over the
samples where the joint has been still AND should have moved for ``lock_time`` (the samples the lock test can
fire on), the largest ``|r - r_still0| - significance sigma``: the floor a healthy joint needed not to be locked
(on a fault-free run), or, on the faulty joint, when ``|r - r_still0|`` crossed each candidate floor.
Measures only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parent))


def instrument(diag):
    """Record the lock test's inputs at every lock step of ``diag`` (numpy path)."""
    diag.disable_compiled()
    rows = []
    orig = type(diag)._lock_step

    def step(self, t):
        noise = np.sqrt(self._noise_dr2).copy()
        # the floor the lock test compares with (main before issue 17's floor: test_excitation, 1 N m)
        floor = self._lock_floor() if hasattr(self, "_lock_floor") else self.test_excitation.copy()
        orig(self, t)
        d = self.dyn
        M = d.mass(self._state.q)
        rows.append(dict(t=float(t), v=np.asarray(self._state.v, float).copy(), r=self.residual.copy(), r0=self._r_still0.copy(),
                         still=self._still_age.copy(), should=self._should_age.copy(), noise=noise, floor=floor, uf=self.u_filtered.copy(),
                         Mii=np.diag(M).copy(), locked=self.locked.copy(), dead=self.dead.copy(), armed=self.armed))

    diag._lock_step = step.__get__(diag)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?")
    ap.add_argument("--robot")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--joint")
    ap.add_argument("--horizon", type=float)
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--from", dest="t_from", type=float, default=0.0)
    ap.add_argument("--to", dest="t_to", type=float, default=1e9)
    a = ap.parse_args()
    from ppgeneric.scenario import load_scenario
    from ppgeneric.scenario.assembly import build, run_setup
    from ppgeneric.scenario.schema import scenario_from_dict, scenario_to_dict

    if a.case:
        sc = load_scenario(a.case)
        if a.horizon:
            d = scenario_to_dict(sc)
            d["simulation"]["horizon"] = a.horizon
            sc = scenario_from_dict(d, str(Path(a.case).resolve().parent), sc.name)
    else:
        from ppgeneric.campaigns.robot_base import derive_base

        rb = derive_base(a.robot, ".", {"horizon": a.horizon or 8.0, "T_d": 2.0})
        d = dict(rb.data)
        d["faults"] = []
        d["plant"] = {**d["plant"], "perturbation": {**d["plant"]["perturbation"], "seed": a.seed}}
        sc = scenario_from_dict(d, rb.base_dir, f"{a.robot} fault-free seed {a.seed}")
    setup = build(sc)
    diag = setup.controller.diagnoser
    rows = instrument(diag)
    res = run_setup(setup)
    g = diag.gains
    names = setup.robot.joint_names
    F0, lim = diag.friction, diag.torque_limit
    faults = [(names[f.joint], f.mode, f.start) for f in setup.plant.faults.faults]
    decl = [(x["joint"], round(x["t"], 3), x.get("test", "sens")) for x in res.controller_report["diagnosis"]["declarations"]]
    print(f"{sc.name}: faults {faults} declared {decl} completed {res.completed}")
    T = np.array([r["t"] for r in rows])
    V = np.array([r["v"] for r in rows])
    DR = np.array([np.abs(r["r"] - r["r0"]) for r in rows])
    N = np.array([r["noise"] for r in rows])
    ST = np.array([r["still"] for r in rows])
    SH = np.array([r["should"] for r in rows])
    MII = np.array([r["Mii"] for r in rows])
    armed = np.array([r["armed"] for r in rows])
    can = (ST >= g.lock_time - 1e-12) & (SH >= g.lock_time - 1e-12) & armed[:, None]
    print(f"{'joint':24s} {'F0':>7s} {'limit':>7s} {'M0_ii':>8s} {'n_can':>6s} {'max(|dr|-3s)':>12s} {'at t':>7s} {'|dr|':>8s} {'sigma':>7s}")
    for i, nm in enumerate(names):
        k = np.flatnonzero(can[:, i])
        if k.size:
            m = DR[k, i] - g.significance * N[k, i]
            j = k[np.argmax(m)]
            print(f"{nm:24s} {F0[i]:7.4f} {lim[i]:7.2f} {MII[0, i]:8.4f} {k.size:6d} {m.max():12.4f} {T[j]:7.3f} {DR[j, i]:8.4f} {N[j, i]:7.4f}")
        else:
            print(f"{nm:24s} {F0[i]:7.4f} {lim[i]:7.2f} {MII[0, i]:8.4f} {0:6d}")
    if a.joint:
        i = names.index(a.joint)
        print(f"\n{a.joint}: F0 {F0[i]:.4g} N m, limit {lim[i]:.4g} N m; t |v| still should |r-r0| sigma floor thr(floor+3s) uf r locked dead")
        for k in range(0, len(rows), a.every):
            if not a.t_from <= T[k] <= a.t_to:
                continue
            r = rows[k]
            print(f"{T[k]:.3f} {abs(V[k, i]):.2e} {ST[k, i]:.3f} {SH[k, i]:.3f} {DR[k, i]:.4f} {N[k, i]:.4f} "
                  f"{r['floor'][i]:.4f} {r['floor'][i] + g.significance * N[k, i]:.4f} {r['uf'][i]:+.4f} {r['r'][i]:+.4f} {int(r['locked'][i])} {int(r['dead'][i])}")


if __name__ == "__main__":
    main()
