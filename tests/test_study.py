"""Study files, the fair harness, and the reduced paper study through the CLI."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest
import tomllib

from conftest import REPO
from ppgeneric.campaigns.study import (
    VARIED_FIELDS,
    controller_params,
    expand,
    load_study,
    study_from_dict,
    varied_fields,
)
from ppgeneric.campaigns.study_runs import run_plan
from ppgeneric.cli.main import build_parser, main
from ppgeneric.errors import ScenarioError

SCENARIOS = REPO / "scenarios"
QUICK = SCENARIOS / "paper_study_quick.toml"
FULL = SCENARIOS / "paper_study.toml"


def study_dict(**overrides) -> dict:
    d = {
        "name": "tiny",
        "base": "paper_2dof.toml",
        "horizon": 0.2,
        "controllers": ["pdg", "ctc"],
        "fault_cases": [{"name": "none", "faults": []}],
        "comparison": {"q": [-1.3, 0.7], "fault_case": "none"},
    }
    d.update(overrides)
    return d


def tiny(**overrides):
    return study_from_dict(study_dict(**overrides), SCENARIOS, "tiny.toml")


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "overrides, key",
    [
        ({"colour": "red"}, r"colour: unknown key"),
        ({"controllers": ["pdg", "pid"]}, r"controllers: .*unknown controller 'pid'.*valid: .*ctc"),
        ({"controllers": []}, r"controllers: .*at least one"),
        ({"controller_params": {"ftc": {"lamda": 3.0}}, "controllers": ["ftc"]}, r"controller_params\.ftc\.lamda: unknown key"),
        ({"controller_params": {"pid": {}}}, r"controller_params: .*unknown controller 'pid'"),
        ({"comparison": {"fault_case": "mian"}}, r"comparison\.fault_case: unknown fault case 'mian'; valid: base, none"),
        ({"comparison": {"q": [0.1, 0.2, 0.3]}}, r"comparison\.q: expected 2 values"),
        ({"fault_cases": [{"name": "x", "faults": [{"joint": "joint3", "mode": "stuck", "start": 1.0}]}]},
         r"fault_cases\[0\]\.faults\[0\]\.joint: unknown joint 'joint3'"),
        ({"fault_cases": [{"name": "x", "faults": [{"joint": "joint1", "mode": "stuk", "start": 1.0}]}]},
         r"fault_cases\.0\.faults\.0\.mode: .*unknown fault mode 'stuk'"),
        ({"fault_cases": [{"name": "a b", "faults": []}]}, r"fault_cases\.0\.name: .*file names"),
        ({"T_d_sweep": {"values": [2.0, -1.0]}}, r"T_d_sweep\.values: .*> 0 s"),
        ({"horizon": 0.0}, r"horizon: .*must be > 0"),
        ({"base": "nowhere.toml"}, r"base: scenario file not found"),
        ({"comparison": None}, r"needs at least one group"),
    ],
)
def test_bad_study_files_name_the_key(overrides, key):
    with pytest.raises(ScenarioError, match=key):
        tiny(**overrides)


def test_load_study_reports_missing_and_malformed_files(tmp_path):
    with pytest.raises(ScenarioError, match="study file not found"):
        load_study(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_study(bad)


def test_the_study_files_of_the_repository_validate():
    for path in (FULL, QUICK):
        st = load_study(path)
        assert st.base_path == (SCENARIOS / "paper_2dof.toml").resolve()
    full = tomllib.loads(FULL.read_text())
    quick = tomllib.loads(QUICK.read_text())
    for kind in ("ftc", "ctc", "pdg"):  # the same tuned gains (docs/baselines.md)
        assert full["controller_params"][kind] == quick["controller_params"][kind]
    assert full["fault_cases"] == quick["fault_cases"]
    paper_and_baselines = {"rl_ppftc", "ppftc", "ppc", "ftc", "rl_nn", "ctc", "pdg"}
    assert paper_and_baselines <= set(full["controllers"])


# --------------------------------------------------------------------------- the fair harness


def test_runs_differ_only_in_the_varied_fields():
    plan = expand(load_study(FULL))
    assert set(varied_fields(plan)) <= set(VARIED_FIELDS)
    base = plan.study.base
    for r in plan.runs.values():
        d = r.scenario
        assert d["plant"] == plan.study.base_data["plant"]
        assert d["disturbance"] == plan.study.base_data["disturbance"]
        assert d["reference"] == plan.study.base_data["reference"]
        assert d["robot"] == plan.study.base_data["robot"]
        assert d["simulation"]["control_rate"] == base.simulation.control_rate
        assert d["simulation"]["integrator"] == base.simulation.integrator
        assert d["simulation"]["horizon"] == 20.0
    # the paper's groups: every controller x (1 comparison + 4 fault cases + 3 initial conditions), 2 x 5 T_d
    n = len(plan.study.spec.controllers)
    groups = {g: len(plan.cases_of(g)) for g in ("comparison", "faults", "initial_conditions", "T_d_sweep")}
    assert groups == {"comparison": n, "faults": 4 * n, "initial_conditions": 3 * n, "T_d_sweep": 10}
    # T_d = 2 s of the sweep is the comparison run itself: simulated once
    assert len(plan.runs) == len(plan.cases) - 2
    cmp_rl = next(c for c in plan.cases_of("comparison") if c.controller == "rl_ppftc")
    td2 = next(c for c in plan.cases_of("T_d_sweep") if c.controller == "rl_ppftc" and c.T_d == 2.0)
    assert cmp_rl.run_key == td2.run_key
    # the T_d sweep moves the steady window with T_d
    assert {c.steady_from for c in plan.cases_of("T_d_sweep")} == {2.0, 3.0, 4.0, 5.0, 6.0}
    assert {c.steady_from for c in plan.cases if c.group != "T_d_sweep"} == {2.0}


def test_controllers_inherit_only_the_base_parameters_they_accept():
    st = load_study(FULL)
    assert controller_params(st, "ppc") == {"preset": "spec", "aleph_inf": 0.78, "kappa": 2.0, "clamp_fraction": 0.8}
    assert controller_params(st, "ftc") == {"lam": 20.0, "c1": 10.0, "c2": 10.0}
    assert controller_params(st, "ctc") == {"omega": 40.0}
    st2 = tiny(inherit_controller_params=False, controllers=["ppc"])
    assert controller_params(st2, "ppc") == {}


def test_quick_flag_shortens_and_truncates():
    plan = expand(load_study(FULL), quick=True)
    n = len(plan.study.spec.controllers)
    assert plan.horizon == 3.0
    assert len(plan.cases_of("faults")) == 2 * n
    assert len(plan.cases_of("initial_conditions")) == 2 * n
    # T_d = 3 s is not shorter than the 3 s horizon: skipped, and the report says so
    assert {c.T_d for c in plan.cases_of("T_d_sweep")} == {2.0}
    assert any("skipped" in n for n in plan.notes)


def test_a_failed_run_is_recorded_not_fatal():
    st = tiny(controllers=["ppftc", "pdg"], comparison={"q": [-3.0, 0.7], "fault_case": "none"})  # PPFTC: |e1(0)| > rho0
    plan = expand(st)
    out = run_plan(plan, workers=1, progress=False)
    by = {c.controller: out[c.run_key] for c in plan.cases}
    assert not by["ppftc"].ran and "outside its funnel" in by["ppftc"].error and "joint1" in by["ppftc"].error
    assert by["pdg"].ran and by["pdg"].metrics.completed


# --------------------------------------------------------------------------- the reduced study, end to end


def test_cli_has_the_study_subcommand():
    args = build_parser().parse_args(["study", "x.toml", "--out", "o", "--horizon", "2", "--workers", "1", "--quick"])
    assert (args.studyfile, args.out, args.horizon, args.workers, args.quick) == ("x.toml", "o", 2.0, 1, True)


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("study") / "report"
    rc = main(["study", str(QUICK), "--out", str(out), "--no-progress"])
    assert rc == 0
    return out


def test_quick_study_writes_every_file_its_report_promises(quick_report):
    text = (quick_report / "report.md").read_text()
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    local = sorted({x for x in links if not re.match(r"^[a-z]+://", x)})
    assert any(x.endswith(".png") for x in local) and any(x.endswith(".csv") for x in local)
    for rel in local:
        p = quick_report / rel
        assert p.is_file() and p.stat().st_size > 0, rel
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    expected_figures = {"fig03_tracking_initial_conditions", "fig04_errors_initial_conditions", "fig05_errors_T_d_sweep",
                        "fig07_errors_fault_cases", "fig08_torques_fault_cases", "fig11_errors_comparison", "fig12_table_v"}
    assert expected_figures <= {Path(x).stem for x in images}
    for png in images:
        assert (quick_report / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("table_v_main.csv", "table_v_no_fault.csv", "table_v_fault2.csv", "loss_of_actuation.csv",
                 "initial_conditions.csv", "T_d_sweep.csv", "cases.csv"):
        assert name in local


def test_quick_study_table_v_has_every_controller_window_and_joint_set(quick_report):
    rows = list(csv.DictReader((quick_report / "table_v_main.csv").open()))
    ours = [r for r in rows if r["source"] == "ours"]
    ctrls = tomllib.loads(QUICK.read_text())["controllers"]
    assert {(r["controller"], r["joints"], r["window"]) for r in ours} == {
        (c, j, w) for c in ctrls for j in ("all", "actuated") for w in ("whole", "steady")}
    for r in ours:
        assert float(r["RMSE"]) >= 0 and float(r["MAE"]) >= float(r["ME"]) - 1e-12
        if r["joints"] == "actuated":
            assert r["joints_used"] == "joint1"  # joint 2 is stuck from 1.5 s
    paper = {r["controller"]: r for r in rows if r["source"] == "paper claim"}
    assert set(paper) == {"rl_ppftc", "ppftc", "ppc", "ftc"}
    assert float(paper["rl_ppftc"]["RMSE"]) == 0.0113
    # no paper rows where the paper gives no numbers
    assert not [r for r in csv.DictReader((quick_report / "table_v_no_fault.csv").open()) if r["source"] != "ours"]


def test_quick_study_reports_the_loss_of_actuation(quick_report):
    rows = list(csv.DictReader((quick_report / "loss_of_actuation.csv").open()))
    assert rows and {r["joint"] for r in rows} == {"joint2"}
    assert {float(r["from_s"]) for r in rows} == {1.5}
    spun = [r for r in rows if r["case"] == "fault2"]
    assert spun and all(abs(float(r["applied_torque_Nm"]) + 20.0) < 1e-9 for r in spun)
    main_case = [r for r in rows if r["case"] == "main"]
    assert all(abs(float(r["applied_torque_Nm"]) - 2.0) < 1e-9 for r in main_case)
    text = (quick_report / "report.md").read_text()
    assert "which joints lost actuation" in text and "joint2" in text
    assert "Where our results disagree with the paper" in text
    assert "paper's claim" in text or "paper's claims" in text
    # the settings the fair harness shares are printed
    for s in ("plant perturbation", "seed 1", "1000 Hz", "rk4", "steady window t ≥ 2 s"):
        assert s in text, s
