"""The comparison controllers' ``--robot`` defaults track fault-free (issue 17, item 5).

A comparison against a broken baseline proves nothing. Two failures of the full arms campaign
(docs/campaigns/arms/controllers_full), each reproduced here on its own case, short:

- ``rl_ppftc`` (plain RL-PPFTC) on the UR5: the nominal model carries the UR5's drives (200 N m s/rad
  on joints 1-3) but the torque did not supply their loss; the second identifier and the robust gain
  grew without converging and the elbow left its envelope (excursion 1.04 / 1.17 at 8 s). Its
  ``--robot`` defaults now feed the nominal drive loss forward along the reference
  (``gains.drive_compensation``), and only this kind's: ``rl_ppftc_fdi`` is unchanged.
- ``ctc_fdi`` on the random 10-link chain, the campaign's sample 1 (its second plant seed): fault-free, the ``xi``
  dead test (the ``"spec"`` preset, xi_hat < 0.1 for 50 ms, ungated) declared j6 then j5 dead at
  4.56 s (the model error, learned as an offset during calibration, is explained by xi_hat as j6's
  torque passes through zero) and the arm fell (excursion 11.7). Its ``--robot`` defaults now declare
  a joint dead as the recommended controller does: by the sensitivity test, only while off track.
"""

from __future__ import annotations

import numpy as np
import pytest

from ppgeneric.api import build, run_setup
from ppgeneric.campaigns.sweep import expand, sweep_from_dict
from ppgeneric.controllers import RLPPFTC, State
from ppgeneric.controllers.registry import REGISTRY
from ppgeneric.controllers.rl_ppftc import RLPPFTCGains
from ppgeneric.drives import FRICTION_VELOCITY
from ppgeneric.scenario.schema import scenario_from_dict

ENVELOPE = 0.2  # rad: the --robot defaults' envelope tan(0.2) ~ 0.2 rad (the campaign's excursion ratio divides by it)


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PPGENERIC_CACHE", str(tmp_path / "cache"))


def _campaign_case(tmp_path, robot: str, controller: str, sample: int, horizon: float):
    """The full arms campaign's fault-free case (scenarios/arms_controllers_full.toml: its seeds), shortened."""
    sw = {"name": "ff", "base_robot": [robot], "base_robot_options": {"horizon": horizon, "T_d": 2.0},
          "grid": {"controllers": [controller], "faults": {"modes": ["normal"]}},
          "random": {"samples": 2, "seed": 2026, "perturbation_seed": True}}
    (case,) = [c for c in expand(sweep_from_dict(sw, tmp_path)).cases if c.axes["sample"] == sample]
    return scenario_from_dict(case.scenario, case.base_dir)


def _run(sc):
    setup = build(sc)
    res = run_setup(setup)
    assert res.t[-1] == pytest.approx(sc.simulation.horizon - setup.control_dt, abs=2e-3), "the run did not complete"
    return setup, res


# --------------------------------------------------------------------------- rl_ppftc: the drive loss


def test_rl_ppftc_robot_defaults_and_only_its_own_feed_the_drive_loss_forward(ur5):
    assert REGISTRY["rl_ppftc"].defaults_for(ur5)["gains"] == {"drive_compensation": True}
    for kind in ("rl_ppftc_fdi", "ppc", "ppftc", "rl_nn"):  # the recommended controller and the ablations: unchanged
        assert "drive_compensation" not in str(REGISTRY[kind].defaults_for(ur5)), kind
    assert RLPPFTCGains().drive_compensation is False


@pytest.fixture(scope="module")
def ur5_drives():
    """The UR5 as ``--robot`` loads it: with its drives (the nominal model carries them)."""
    from ppgeneric.scenario.derive import derive_scenario

    return derive_scenario("ur5", controller="rl_ppftc", horizon=1.0).robot


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_drive_feedforward_adds_the_nominal_loss_at_the_reference_velocity(ur5_drives, backend):
    """``u(on) - u(off) = (D0 v_d + F0 tanh(v_d / v_c)) / xi_hat``: of the reference velocity, not the measured one."""
    from ppgeneric.reference import RefSample

    ur5 = ur5_drives
    assert ur5.drives is not None and np.all(ur5.drives.damping[:3] == 200.0)  # the UR5's cited drives
    n = ur5.nv
    q = np.linspace(-0.5, 0.5, n)
    state = State(q, np.linspace(0.3, -0.2, n))  # measured velocity != reference velocity
    ref = RefSample(q + 0.01, np.linspace(-0.25, 0.25, n), np.zeros(n))
    u = {}
    for on in (False, True):
        c = RLPPFTC(ur5, gains=RLPPFTCGains(exact_feedforward=True, drive_compensation=on), backend=backend,
                    torque_limit=1e6)  # no torque scaling: the difference is the feedforward alone
        c.reset(0.0, state, 1e-3)
        c.set_effectiveness(np.full(n, 0.5))
        u[on] = c.compute(0.0, state, ref)
    D0, F0 = ur5.drives.damping, ur5.drives.friction
    loss = D0 * ref.v + F0 * np.tanh(ref.v / FRICTION_VELOCITY)
    np.testing.assert_allclose(u[True] - u[False], loss / 0.5, rtol=1e-9, atol=1e-9)


def test_rl_ppftc_tracks_the_ur5_fault_free_on_its_robot_defaults(tmp_path):
    """Before: the elbow reached 0.67 of its envelope by 4 s and left it by 8 s (the loss, 59 N m, unsupplied)."""
    sc = _campaign_case(tmp_path, "ur5", "rl_ppftc", sample=1, horizon=4.0)
    assert sc.controller.params()["gains"] == {"drive_compensation": True}
    _, res = _run(sc)
    worst = np.abs(res.error[res.t >= 2.0]).max(0) / ENVELOPE
    assert worst.max() < 0.3, worst  # measured 0.04 (the elbow: 0.67 without the feedforward)


# --------------------------------------------------------------------------- ctc_fdi: the dead test


def test_ctc_fdi_robot_defaults_declare_dead_as_the_recommended_controller_does(ur5):
    """The sensitivity test, only while off track: |e| > 0.5 x the --robot envelope tan(0.2) (CTC has none of its own)."""
    from ppgeneric.controllers.accommodated import FDI_PRESETS

    d = REGISTRY["ctc_fdi"].defaults_for(ur5)
    assert d["diagnosis"] == {"dead_test": FDI_PRESETS["default"]["dead_test"]} == {"dead_test": "sensitivity"}
    assert d["accommodation"] == {"track_gate": FDI_PRESETS["default"]["track_gate"], "envelope": pytest.approx(np.tan(0.2))}
    c = REGISTRY["ctc_fdi"].factory(ur5, REGISTRY["ctc_fdi"].params(**d), {"T_d": 2.0})
    assert c.track_gate == 0.5 and c.gate_envelope == pytest.approx(np.tan(0.2)) and c.diagnoser.gains.dead_test == "sensitivity"
    e = np.zeros(ur5.nv)
    e[2] = 0.11  # beyond half the envelope (0.101 rad): off track
    from ppgeneric.reference import RefSample

    q = np.zeros(ur5.nq)
    off = c._off_track(2.5, State(q + e, np.zeros(ur5.nv)), RefSample(q, np.zeros(ur5.nv), np.zeros(ur5.nv)))
    assert off.tolist() == [False, False, True, False, False, False]


def test_ctc_fdi_declares_no_healthy_joint_of_the_10_link_chain_dead(tmp_path):
    """Before: j6 and j5 declared dead at 4.56 s fault-free, the chain then fell (excursion 11.7 by 8 s)."""
    sc = _campaign_case(tmp_path, "chain:10:1", "ctc_fdi", sample=1, horizon=5.0)
    _, res = _run(sc)
    dead = res.signals["fdi_dead"]
    assert not np.any(dead), [res.joint_names[j] for j in np.flatnonzero(dead.any(0))]
    worst = np.abs(res.error[res.t >= 2.0]).max() / ENVELOPE
    assert worst < 0.5, worst  # measured 0.10 (CTC alone: 0.10)
