"""One dead-joint case of the quick campaign, the sensitivity test's statistics against its thresholds (issue 17).

    nice -n 10 python scripts/probe_dead_test.py ROBOT JOINT MODE PLANT_SEED [HORIZON]

``--robot`` defaults with drives, the fault at 3 s. Rebuilt from the run's telemetry every 20 ms: the tracking
error ``e``, velocity ``v``, command ``u`` (clipped) and ``u_f`` (its low-pass), residual ``r``, the window moves
``du`` and ``dtau`` (of ``u_f + r``), the residual noise ``sigma``, the threshold ``excitation + 3 sigma``, whether
the command "moved", the recorded sensitivity and whether the joint is off track (the gate). Measures only.
"""
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from ppgeneric.campaigns.assessors import task_envelope
from ppgeneric.campaigns.robot_base import derive_base

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the script next to this one
from declaration_latency import _run  # noqa: E402

robot, joint, mode, seed = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
horizon = float(sys.argv[5]) if len(sys.argv) > 5 else 5.0
t0 = time.perf_counter()
rb = derive_base(robot, ".", {"horizon": horizon, "T_d": 2.0})
setup, res = _run(rb, robot, [{"joint": joint, "mode": mode, "start": 3.0}], seed, horizon)
names = setup.robot.joint_names
i = names.index(joint)
ctrl = setup.controller
diag = ctrl.diagnoser
g = diag.gains
lim = diag.torque_limit[i]
env = task_envelope(setup)[i]
S = res.signals
r = S["fdi_residual"][:, i]
noise = S["fdi_noise"][:, i]
u = np.clip(res.commanded_torque[:, i], -lim, lim)
dt = res.dt
K = g.observer_gain
uf = np.zeros_like(u)
for k in range(1, len(u)):  # u_f at sample k filters the command held over (k-1, k]
    uf[k] = (uf[k - 1] + K * dt * u[k - 1]) / (1 + K * dt)
tau = uf + r
m = int(round(g.window / dt))
du = np.zeros_like(u)
dtau = np.zeros_like(u)
du[m:] = uf[m:] - uf[:-m]
dtau[m:] = tau[m:] - tau[:-m]
thr = diag.test_excitation[i] + g.significance * noise
e = res.error[:, i]
v = res.v[:, i]
decl = res.controller_report["diagnosis"]["declarations"]
print(f"{robot} {joint} {mode} seed {seed}: limit {lim:.2f} N m, envelope {env:.4f}, gate 0.5 env; decl={[(d['joint'], round(d['t'],3), d.get('test','sens')) for d in decl]}")
drv = getattr(setup.robot, "drives", None)
if drv is not None:
    print(f"  drives: armature {drv.armature[i]:.4g} damping {drv.damping[i]:.4g} friction {drv.friction[i]:.4g}")
M = pin.crba(setup.robot.model, setup.robot.model.createData(), res.q[np.searchsorted(res.t, 3.0)])
print(f"  M_ii at fault {M[i,i]:.4g}")
print("   t     e      v      u      uf     r     du    dtau   noise   thr   moved sens  off")
for k in range(np.searchsorted(res.t, 2.9), len(res.t), 20):
    if res.t[k] > 3.0 + 2.0:
        break
    print(f"{res.t[k]:.3f} {e[k]:+.3f} {v[k]:+.3f} {u[k]:+.3f} {uf[k]:+.3f} {r[k]:+.3f} {du[k]:+.3f} {dtau[k]:+.3f} {noise[k]:.3f} {thr[k]:.3f}"
          f" {int(abs(du[k])>thr[k])} {S['fdi_sensitivity'][k,i]:.3f} {int(abs(e[k])>0.5*env)}")
print(f"wall {time.perf_counter()-t0:.1f}s")

