"""The arms fault campaign (issue 11): sweeps on the --robot defaults, and a CI subset through the sweep machinery.

The subset: 2 arms (the UR5 and a seeded random 3-link chain) x no fault and a bias of
twice the joint's effort limit on the first, middle and last joint, 1 plant seed, 4 s
horizons, through ``run_sweep`` (Dask, the same assessors and table as the full campaign).
It asserts structure and outcomes that physics decides, not stored numbers: every record
has ``feasible`` and ``recovered``; fault-free runs on the defaults recover; a bias that
the actuator cannot cancel (twice its limit) on a joint that carries load is infeasible.
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

from ppgeneric.campaigns.robot_base import chain_file
from ppgeneric.campaigns.sweep import expand, load_sweep, sweep_from_dict
from ppgeneric.errors import ScenarioError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PPGENERIC_CACHE", str(tmp_path / "cache"))


def _sweep(tmp_path, **kw) -> dict:
    d = {"name": "arms_ci", "base_robot": ["chain:3:1"], "base_robot_options": {"horizon": 4.0, "T_d": 1.0}}
    d.update(kw)
    return d


# --------------------------------------------------------------------------- the sweep file format


def test_base_and_base_robot_exactly_one(tmp_path):
    with pytest.raises(ScenarioError, match="base: required key is missing.*base_robot"):
        sweep_from_dict({"name": "x"})
    with pytest.raises(ScenarioError, match="exactly one of base.*not both"):
        sweep_from_dict({"name": "x", "base": "a.toml", "base_robot": "ur5"})
    with pytest.raises(ScenarioError, match="base_robot_options applies to base_robot only"):
        sweep_from_dict({"name": "x", "base": "a.toml", "base_robot_options": {"horizon": 3.0}})
    with pytest.raises(ScenarioError, match=r"unknown option.*'speed'.*valid:.*horizon"):
        sweep_from_dict({"name": "x", "base_robot": "ur5", "base_robot_options": {"speed": 3.0}})


@pytest.mark.parametrize("entry, msg", [("chain:6", "chain:N:SEED"), ("chain:0:1", "N >= 1"), ("chainx", "chain:N:SEED")])
def test_bad_chain_entries_are_refused(entry, msg):
    with pytest.raises(ScenarioError, match=msg):
        sweep_from_dict({"name": "x", "base_robot": [entry]})


def test_duplicate_robot_and_unknown_robot_and_missing_urdf(tmp_path):
    with pytest.raises(ScenarioError, match="more than once"):
        sweep_from_dict({"name": "x", "base_robot": ["ur5", "ur5"]})
    with pytest.raises(ScenarioError, match="base_robot 'no_such_arm'.*valid: an example-robot-data name"):
        expand(sweep_from_dict({"name": "x", "base_robot": "no_such_arm"}, tmp_path))
    with pytest.raises(ScenarioError, match="URDF file not found.*missing.urdf"):
        expand(sweep_from_dict({"name": "x", "base_robot": "missing.urdf"}, tmp_path))


def test_chain_file_is_content_addressed_and_case_ids_do_not_depend_on_the_cache(tmp_path, monkeypatch):
    p1 = chain_file(3, 1, tmp_path / "a")
    p2 = chain_file(3, 1, tmp_path / "b")
    assert p1.name == p2.name and p1.read_text() == p2.read_text()
    assert chain_file(3, 2, tmp_path / "a").name != p1.name  # another seed, another file
    sw = _sweep(tmp_path, grid={"faults": {"modes": ["normal"]}})
    monkeypatch.setenv("PPGENERIC_CACHE", str(tmp_path / "c1"))
    ids1 = [c.id for c in expand(sweep_from_dict(sw, tmp_path)).cases]
    monkeypatch.setenv("PPGENERIC_CACHE", str(tmp_path / "c2"))
    exp2 = expand(sweep_from_dict(sw, tmp_path))
    assert ids1 == [c.id for c in exp2.cases] and len(ids1) == 1
    c = exp2.cases[0]
    assert not Path(c.scenario["robot"]["source"]).is_absolute() and Path(c.base_dir, c.scenario["robot"]["source"]).is_file()
    assert c.axes["robot"] == "chain:3:1" and c.scenario["controller"]["kind"] == "rl_ppftc_fdi"  # the --robot default


def test_urdf_path_base_robot(tmp_path):
    src = chain_file(3, 4, tmp_path / "cache2")
    (tmp_path / "arm.urdf").write_text(src.read_text())
    exp = expand(sweep_from_dict({"name": "x", "base_robot": "arm.urdf", "base_robot_options": {"horizon": 3.0},
                                  "grid": {"faults": {"modes": ["normal"]}}}, tmp_path))
    assert exp.cases[0].scenario["robot"]["source"] == "arm.urdf" and exp.cases[0].invalid is None


def test_bias_effort_fraction_levels_and_intermittent_cases(tmp_path):
    from ppgeneric.scenario.assembly import build_robot
    from ppgeneric.scenario.schema import scenario_from_dict

    sw = _sweep(tmp_path, grid={"faults": {
        "modes": ["normal", "loe", "bias"], "joints": "first_middle_last", "starts": [1.5],
        "params": {"loe": [{"effectiveness": 0.5}, {"effectiveness": 0.2}], "bias": [{"effort_fraction": 0.1}, {"effort_fraction": 0.3}]},
        "intermittent": [{"mode": "outage", "rate": 0.5, "mean_duration": 0.3, "start_after": 1.5, "seed": 3, "label": "io"}]}})
    exp = expand(sweep_from_dict(sw, tmp_path))
    assert len(exp.cases) == 1 + 3 * 4 + 3  # chain of 3: first, middle, last = all three joints
    assert all(c.invalid is None for c in exp.cases)
    c0 = exp.cases[0]
    robot = build_robot(scenario_from_dict(c0.scenario, c0.base_dir))
    limit = dict(zip(robot.joint_names, robot.effort_limit))
    bias = [c for c in exp.cases if c.axes["fault_mode"] == "bias"]
    assert {c.axes["fault_level"] for c in bias} == {"effort_fraction=0.1", "effort_fraction=0.3"}
    for c in bias:
        (f,) = c.scenario["faults"]
        frac = float(c.axes["fault_level"].split("=")[1])
        assert math.isclose(f["value"], frac * limit[f["joint"]], rel_tol=1e-12)
    loe = {(c.axes["fault_joint"], c.scenario["faults"][0]["effectiveness"]) for c in exp.cases if c.axes["fault_mode"] == "loe"}
    assert len(loe) == 6
    inter = [c for c in exp.cases if c.axes["fault_mode"] == "intermittent_outage"]
    assert len(inter) == 3 and all(c.scenario["faults"] == [] and len(c.scenario["intermittent_faults"]) == 1 for c in inter)
    assert all(c.axes["fault_level"] == "io" and c.axes["fault_class"] == "TLOE" for c in inter)
    assert all(c.scenario.get("intermittent_faults", []) == [] for c in exp.cases if c.axes["fault_mode"] != "intermittent_outage")


def test_effort_fraction_errors(tmp_path):
    with pytest.raises(ScenarioError, match="effort_fraction is a bias parameter"):
        sweep_from_dict(_sweep(tmp_path, grid={"faults": {"modes": ["loe"], "params": {"loe": {"effort_fraction": 0.1}}}}))
    with pytest.raises(ScenarioError, match="value.*or effort_fraction.*not both"):
        sweep_from_dict(_sweep(tmp_path, grid={"faults": {"modes": ["bias"], "params": {"bias": {"effort_fraction": 0.1, "value": 1.0}}}}))
    sw = _sweep(tmp_path, override={"plant": {"torque_limit": "none"}},
                grid={"faults": {"modes": ["bias"], "params": {"bias": {"effort_fraction": 0.1}}}})
    with pytest.raises(ScenarioError, match="chain:3:1: .*effort_fraction needs the effort limit of joint 'j1'"):
        expand(sweep_from_dict(sw, tmp_path))


def test_the_shipped_campaign_files_expand():
    full = load_sweep(ROOT / "scenarios" / "arms_fault_campaign.toml")
    quick = load_sweep(ROOT / "scenarios" / "arms_fault_campaign_quick.toml")
    assert full.robots() == quick.robots() and {"ur5", "panda", "kinova", "z1", "xarm7"} <= set(full.robots())
    assert {"chain:3:1", "chain:6:1", "chain:10:1"} <= set(full.robots())
    assert full.grid.faults.joints == "all" and quick.grid.faults.joints == "first_middle_last"


# --------------------------------------------------------------------------- the CI subset, run


def test_ci_subset_runs_through_the_sweep_machinery(tmp_path):
    from ppgeneric.api import run_sweep
    from ppgeneric.report.arms import summarize_arms

    sw = sweep_from_dict({
        "name": "arms_ci", "base_robot": ["ur5", "chain:3:1"], "base_robot_options": {"horizon": 4.0, "T_d": 1.0},
        "grid": {"faults": {"modes": ["normal", "bias"], "joints": "first_middle_last", "starts": [1.5],
                            "params": {"bias": {"effort_fraction": 2.0}}}},
    }, tmp_path)
    run = run_sweep(sw, tmp_path / "out", workers=2, progress=False)
    t = pd.read_csv(tmp_path / "out" / "results.csv")
    assert len(t) == 2 * (1 + 3) and set(t["robot"]) == {"ur5", "chain:3:1"}
    assert set(t["status"]) <= {"ok", "diverged", "failed"} and (t["status"] != "failed").all(), t[["status", "error"]]
    for k in ("feasible", "feasibility_margin", "recovered", "excursion_ratio", "declared_dead", "first_declaration_s", "first_off_track_s"):
        assert k in t and (k in ("declared_dead", "first_declaration_s", "first_off_track_s") or t[k].notna().all()), k
    assert t["first_off_track_s"].isna().all()  # no fault here kills a joint
    free = t[t["fault_mode"] == "normal"]
    assert len(free) == 2 and free["feasible"].astype(bool).all()
    assert free["recovered"].astype(bool).all(), free[["robot", "excursion_ratio"]]  # the defaults hold fault-free
    # a bias of twice the effort limit cannot be cancelled: on a joint that carries load the task is infeasible
    bias = t[t["fault_mode"] == "bias"]
    assert (~bias["feasible"].astype(bool)).any(), bias[["robot", "fault_joint", "feasibility_margin"]]
    assert (bias.loc[~bias["feasible"].astype(bool), "feasibility_margin"] < 0).all()
    s = summarize_arms(tmp_path / "out")
    md = s.markdown()
    assert "## Infeasible cases" in md and len(s.infeasible) == int((~t["feasible"].astype(bool)).sum())
    assert s.targets[1]["measured"].startswith("2/2")  # fault-free row counts both arms
    assert run.out == tmp_path / "out"


# --------------------------------------------------------------------------- issue 17: every controller, causal feasibility


def test_summary_of_several_controllers_has_a_table_per_controller():
    from ppgeneric.report.arms import summarize_arms

    rows = []
    for c, rec in (("pdg", [True, False, False]), ("rl_ppftc_fdi", [True, True, False])):
        for k, (mode, feas, inf) in enumerate((("normal", True, True), ("bias", True, True), ("jammed", False, True))):
            rows.append({"controller": c, "robot": "ur5", "status": "ok", "fault_mode": mode, "fault_level": "", "fault_joint": "j1",
                         "sample": 0, "feasible": feas, "feasible_informed": inf, "feasibility_margin": 0.5, "recovered": rec[k],
                         "excursion_ratio": 0.5 if rec[k] else 3.0, "wall_time_s": 1.0, "fault_start": 3.0})
    s = summarize_arms(pd.DataFrame(rows))
    cmp = s.controllers.set_index("controller")
    assert cmp.loc["pdg", "recovered / feasible"].startswith("0/1") and cmp.loc["rl_ppftc_fdi", "recovered / feasible"].startswith("1/1")
    assert cmp.loc["pdg", "recovered / feasible (informed)"].startswith("0/2")  # the jammed case counts for the informed ORACLE only
    assert cmp.loc["rl_ppftc_fdi", "fault-free recovered"].startswith("1/1")
    assert set(s.per_controller) == {"pdg", "rl_ppftc_fdi"} and s.detailed == "rl_ppftc_fdi"
    assert set(s.table["controller"]) == {"rl_ppftc_fdi"}  # the detailed sections: the recommended controller only
    md = s.markdown()
    assert "## Every controller on the same cases" in md and "### pdg: per arm" in md
    # the header names the whole table before the detailed controller's counts (it read "3 cases ... Controllers: rl_ppftc_fdi")
    assert "6 cases in results.csv over 2 controllers (pdg, rl_ppftc_fdi)" in md.splitlines()[2]
    assert any("informed ORACLE" in x["target"] and x["measured"] == "1" for x in s.targets)


def test_latency_targets_follow_the_issue_per_mode():
    """Jammed: within 0.1 s, every case; stuck/outage: within 0.5 s in >= 95 % of the cases that leave half the envelope."""
    from ppgeneric.report.arms import summarize_arms

    base = {"controller": "rl_ppftc_fdi", "robot": "ur5", "status": "ok", "fault_level": "", "fault_joint": "j1", "sample": 0,
            "feasible": True, "feasible_informed": True, "feasibility_margin": 0.5, "recovered": True, "excursion_ratio": 0.5,
            "wall_time_s": 1.0, "fault_start": 3.0}
    rows = [{**base, "fault_mode": "normal", "declared_dead": "", "first_declaration_s": None, "steady_MAE[j1]": 0.01}]
    # two jams: declared at 0.06 s and at 0.2 s (late for the 0.1 s target, in time for 0.5 s)
    rows += [{**base, "fault_mode": "jammed", "declared_dead": "j1", "first_declaration_s": 3.0 + d, "steady_MAE[j1]": 0.3} for d in (0.06, 0.2)]
    # stuck/outage: two leave half the envelope (one declared in time, one late), one stays near its reference (not counted)
    rows += [{**base, "fault_mode": "stuck", "declared_dead": "j1", "first_declaration_s": 3.3, "steady_MAE[j1]": 0.4},
             {**base, "fault_mode": "outage", "declared_dead": "j1", "first_declaration_s": 4.0, "steady_MAE[j1]": 0.4},
             {**base, "fault_mode": "outage", "declared_dead": "", "first_declaration_s": None, "steady_MAE[j1]": 0.02}]
    s = summarize_arms(pd.DataFrame(rows))
    by = {x["target"].split(" declared")[0]: x for x in s.targets if "declared within" in x["target"]}
    assert by["jammed joint"]["measured"] == "1 of 2" and by["jammed joint"]["verdict"] == "MISSED by 1 case(s)"
    assert by["stuck/outage joint"]["measured"].startswith("1/2") and by["stuck/outage joint"]["verdict"] == "MISSED by 1 case(s)"
    pm = s.diagnosis["per_mode"].set_index("mode")
    assert pm.loc["jammed", "within 0.1 s"] == 1 and pm.loc["jammed", "within 0.5 s"] == 2
    assert pm.loc["outage", "within 0.5 s, of off track"] == 0


def test_the_causal_latency_clock_starts_when_the_dead_joint_leaves_half_its_envelope():
    """An outage declared 1 s after the fault but 0.2 s after the joint first left half its envelope is within 0.5 s on
    the causal clock and late on the fault's; a case that never left it is not counted; a run without the column: no row."""
    from ppgeneric.report.arms import summarize_arms

    base = {"controller": "rl_ppftc_fdi", "robot": "ur5", "status": "ok", "fault_level": "", "fault_joint": "j1", "sample": 0,
            "feasible": True, "feasible_informed": True, "feasibility_margin": 0.5, "recovered": True, "excursion_ratio": 0.5,
            "wall_time_s": 1.0, "fault_start": 3.0}
    rows = [{**base, "fault_mode": "outage", "declared_dead": "j1", "first_declaration_s": 4.0, "first_off_track_s": 3.8, "steady_MAE[j1]": 0.4},
            {**base, "fault_mode": "stuck", "declared_dead": "j1", "first_declaration_s": 4.5, "first_off_track_s": 3.2, "steady_MAE[j1]": 0.4},
            {**base, "fault_mode": "outage", "declared_dead": "", "first_declaration_s": None, "first_off_track_s": None, "steady_MAE[j1]": 0.02}]
    s = summarize_arms(pd.DataFrame(rows))
    causal = [x for x in s.targets if x["target"].startswith("(the same, on the causal clock)")]
    fault_clock = [x for x in s.targets if x["target"].startswith("stuck/outage joint declared")]
    assert causal and causal[0]["measured"].startswith("1/2") and causal[0]["verdict"] == "MISSED by 1 case(s)"
    assert fault_clock[0]["measured"].startswith("0/2")
    pm = s.diagnosis["per_mode"].set_index("mode")
    assert pm.loc["outage", "within 0.5 s of leaving half its envelope"] == 1 and pm.loc["outage", "left half its envelope"] == 1
    assert pm.loc["stuck", "within 0.5 s of leaving half its envelope"] == 0
    old = summarize_arms(pd.DataFrame([{k: v for k, v in r.items() if k != "first_off_track_s"} for r in rows]))
    assert not any(x["target"].startswith("(the same, on the causal clock)") for x in old.targets)


def test_a_summary_without_fault_free_cases_says_no_case_rather_than_missed():
    from ppgeneric.report.arms import summarize_arms

    row = {"controller": "rl_ppftc_fdi", "robot": "ur5", "status": "ok", "fault_level": "", "fault_joint": "j1", "sample": 0,
           "feasible": True, "feasible_informed": True, "feasibility_margin": 0.5, "recovered": True, "excursion_ratio": 0.5,
           "wall_time_s": 1.0, "fault_start": 3.0, "fault_mode": "jammed", "declared_dead": "j1", "first_declaration_s": 3.05}
    s = summarize_arms(pd.DataFrame([row]))
    free = [x for x in s.targets if x["target"].startswith("fault-free: 100 %")][0]
    assert free["measured"].startswith("0/0") and free["verdict"] == "no case"


def test_base_robot_drives_option_reaches_every_case(tmp_path):
    """``drives = "bare"`` in base_robot_options derives the bare robot (the stress setting's campaign), "auto" the drives."""
    bare = expand(sweep_from_dict(_sweep(tmp_path, base_robot_options={"horizon": 4.0, "T_d": 1.0, "drives": "bare"}),
                                  base_dir=tmp_path))
    auto = expand(sweep_from_dict(_sweep(tmp_path), base_dir=tmp_path))
    assert {c.scenario["robot"]["drives"] for c in bare.cases} == {"bare"}
    assert {c.scenario["robot"]["drives"] for c in auto.cases} == {"auto"}
    with pytest.raises(ScenarioError, match="drives"):
        expand(sweep_from_dict(_sweep(tmp_path, base_robot_options={"drives": "none"}), base_dir=tmp_path))


@pytest.mark.parametrize("name", ["arms_unseen_check.toml", "arms_unseen_check2.toml"])
def test_the_unseen_checks_share_no_arm_chain_or_plant_seed_with_the_campaign(name):
    """Issue 17: "arms outside the campaign meet the same targets". A check that ran a robot model, chain or plant
    seed of the campaign would not be one (``ur5_limited``, the UR5 with its limited joint ranges, is another model
    and URDF); the second check also shares none with the first, nor a fault level or fault time with either."""
    import tomllib

    def read(n):
        return tomllib.loads((ROOT / "scenarios" / n).read_text())

    camp, check = read("arms_fault_campaign.toml"), read(name)
    assert not set(check["base_robot"]) & set(camp["base_robot"])
    assert check["random"]["seed"] != camp["random"]["seed"]
    if name == "arms_unseen_check2.toml":
        first = read("arms_unseen_check.toml")
        assert not set(check["base_robot"]) & set(first["base_robot"])
        assert check["random"]["seed"] != first["random"]["seed"]
        for mode in ("loe", "bias"):
            levels = {tuple(sorted(p.items())) for c in (camp, first) for p in c["grid"]["faults"]["params"][mode]}
            assert not {tuple(sorted(p.items())) for p in check["grid"]["faults"]["params"][mode]} & levels
        assert set(check["grid"]["faults"]["starts"]).isdisjoint(camp["grid"]["faults"]["starts"] + first["grid"]["faults"]["starts"])
