"""Robustness campaigns (``ppgeneric.campaigns.sweep``): sweep files, case ids, Dask runs, resume, failures, report.

The sweeps here are tiny (the paper's two-link arm over 0.3-1 s), so that the
whole file runs in well under a minute with one shared two-worker
``LocalCluster`` (reached through its address, i.e. the ``--scheduler`` path)
plus one embedded default cluster and one killed subprocess campaign.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomllib

from ppgeneric.api import run, run_sweep
from ppgeneric.campaigns.engine import case_id
from ppgeneric.campaigns.sweep import expand, load_sweep, sweep_from_dict
from ppgeneric.campaigns.sweep_runs import finished_ids, run_case, summarize
from ppgeneric.cli.main import main
from ppgeneric.errors import ScenarioError
from ppgeneric.scenario.schema import load_scenario, scenario_from_dict, scenario_to_dict
from ppgeneric.scenario.toml import dumps
from ppgeneric.storage import to_jsonable

REPO = Path(__file__).resolve().parents[1]
BASE = REPO / "scenarios" / "paper_2dof_nofault.toml"

TINY = f"""
name = "tiny"
base = "{BASE}"

[override]
simulation.horizon = {{horizon}}
simulation.T_d = 0.15
metrics.steady_from = 0.15

[grid]
controllers = ["rl_ppftc", "ctc", {{{{kind = "pdg", omega = 15.0, label = "pdg_stiff"}}}}]

[grid.faults]
modes = ["normal", "loe", "outage"]
joints = ["joint2"]
starts = [0.1]

[random]
samples = 2
seed = 11
perturbation_seed = true
perturbation_size = [0.1, 0.3]
"""
TINY_COUNT = 3 * 3 * 2


def write_sweep(folder: Path, text: str, name: str = "sweep.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def scheduler():
    """Address of a two-worker local Dask cluster shared by this module's tests."""
    import logging

    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        yield cluster.scheduler_address


def no_nan_equal(a, b) -> bool:
    return (a == b) or (isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b))


# --------------------------------------------------------------------------- sweep files


def test_sweep_file_errors_name_the_key_and_the_choices(tmp_path):
    with pytest.raises(ScenarioError, match=r"grid\.T_ds?: unknown key|grid\.T_dd: unknown key"):
        sweep_from_dict({"name": "x", "base": str(BASE), "grid": {"T_dd": [1.0]}})
    with pytest.raises(ScenarioError, match=r"unknown controller 'nope'.*ctc.*rl_ppftc"):
        sweep_from_dict({"name": "x", "base": str(BASE), "grid": {"controllers": ["nope"]}})
    with pytest.raises(ScenarioError, match=r"unknown fault mode.*'melted'.*loe"):  # ("jammed" is a mode since issue 11)
        sweep_from_dict({"name": "x", "base": str(BASE), "grid": {"faults": {"modes": ["melted"]}}})
    with pytest.raises(ScenarioError, match="no random axis is on"):
        sweep_from_dict({"name": "x", "base": str(BASE), "random": {"samples": 3}})
    with pytest.raises(ScenarioError, match="base: required key is missing"):
        sweep_from_dict({"name": "x"})
    sw = sweep_from_dict({"name": "x", "base": str(BASE), "grid": {"faults": {"joints": ["elbow"]}}})
    with pytest.raises(ScenarioError, match=r"unknown joint\(s\) \['elbow'\].*joint1, joint2"):
        expand(sw)
    with pytest.raises(ScenarioError, match="base scenario not found"):
        expand(sweep_from_dict({"name": "x", "base": "missing.toml"}, tmp_path))
    with pytest.raises(ScenarioError, match="no disturbance of kind = \"noise\""):
        expand(sweep_from_dict({"name": "x", "base": str(BASE), "random": {"disturbance_seed": True}}))
    with pytest.raises(ScenarioError, match="used more than once"):
        expand(sweep_from_dict({"name": "x", "base": str(BASE), "grid": {"controllers": ["ctc", {"kind": "ctc", "omega": 3.0}]}}))


def test_expansion_counts_axes_and_ids_are_content_hashes(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, TINY.format(horizon=0.3)))
    exp = expand(sw)
    assert len(exp.cases) == TINY_COUNT
    assert "3 controllers x 3 faults x 1 T_d x 1 initial conditions x 2 random samples = 18 cases" in exp.describe()
    assert len({c.id for c in exp.cases}) == TINY_COUNT
    # same content, same ids (a second expansion, another process, any order)
    assert [c.id for c in expand(load_sweep(tmp_path / "sweep.toml")).cases] == [c.id for c in exp.cases]
    c0 = exp.cases[0]
    assert c0.id == case_id(c0.scenario, c0.urdf_sha256)
    changed = json.loads(json.dumps(c0.scenario))
    changed["simulation"]["horizon"] = 0.31
    assert case_id(changed, c0.urdf_sha256) != c0.id
    # every case is a complete, valid scenario: validating it again changes nothing
    for c in exp.cases:
        assert c.invalid is None
        assert scenario_to_dict(scenario_from_dict(c.scenario, c.base_dir)) == c.scenario
    # common random numbers: one perturbation per sample, shared by every controller and fault
    seeds = {(c.axes["sample"], c.scenario["plant"]["perturbation"]["seed"], c.scenario["plant"]["perturbation"]["random_size"]) for c in exp.cases}
    assert len(seeds) == 2 and all(0.1 <= s[2] <= 0.3 for s in seeds)
    # a fault replaces the base's faults; "normal" is one fault-free case, not one per joint and start
    modes = [(c.axes["fault_mode"], len(c.scenario["faults"])) for c in exp.cases]
    assert modes.count(("normal", 0)) == 3 * 2 and modes.count(("loe", 1)) == 3 * 2
    # the gain set keeps its label and its parameters
    pdg = [c for c in exp.cases if c.axes["controller"] == "pdg_stiff"]
    assert pdg and all(c.scenario["controller"] == {"kind": "pdg", "omega": 15.0} for c in pdg)


def test_T_d_axis_sets_the_steady_window_and_duplicates_merge(tmp_path):
    sw = sweep_from_dict({"name": "x", "base": str(BASE), "grid": {"T_d": [1.0, 2.5, 2.5], "initial": [{"error": [0.1, 0.1], "label": "near"}]}})
    exp = expand(sw)
    assert len(exp.cases) == 2 and exp.duplicates == 1
    for c in exp.cases:
        assert c.scenario["metrics"]["steady_from"] == c.scenario["simulation"]["T_d"] == c.axes["T_d"]
        assert c.axes["initial"] == "near" and c.scenario["initial"]["error"] == [0.1, 0.1]


def test_toml_writer_round_trips_a_scenario():
    d = scenario_to_dict(load_scenario(REPO / "scenarios" / "paper_2dof.toml"))
    d["plant"]["torque_limit"] = [float("inf"), 20.0]
    d["name"] = 'quote " and \\ backslash'
    text = dumps(d, "a header\nof two lines")

    def drop_none(x):
        if isinstance(x, dict):
            return {k: drop_none(v) for k, v in x.items() if v is not None}
        if isinstance(x, list):
            return [drop_none(v) for v in x]
        return x

    assert text.startswith("# a header\n# of two lines\n")
    assert tomllib.loads(text) == drop_none(d)


# --------------------------------------------------------------------------- one case


def _short(**controller) -> dict:
    d = scenario_to_dict(load_scenario(BASE))
    d["simulation"].update(horizon=0.2, T_d=0.1)
    d["metrics"]["steady_from"] = 0.1
    d["controller"] = controller
    return d


def test_run_case_records_divergence_and_exceptions_without_raising():
    unstable = _short(kind="pdg", omega=3000.0)
    unstable["plant"]["hard_stops"] = False  # with its stops the arm is slammed onto them and rests there: no runaway
    rec = run_case({"id": "d", "scenario": unstable, "base_dir": str(BASE.parent), "success_bound": 1.0})
    assert rec["status"] == "diverged" and "diverged at t = " in rec["error"]
    assert rec["metrics"]["completed"] is False and rec["summary"]["success"] is False
    rec = run_case({"id": "f", "scenario": _short(kind="ppftc", rho0=1.2), "base_dir": str(BASE.parent), "success_bound": 1.0})
    assert rec["status"] == "failed" and "funnel" in rec["error"] and "rho0" in rec["error"] and "Traceback" in rec["traceback"]
    assert rec["ppgeneric_version"] and rec["wall_time_s"] >= 0


def test_run_case_uses_the_urdf_text_it_carries_when_the_path_is_not_there(tmp_path):
    """What a remote worker sees: the client's URDF path does not exist there."""
    d = _short(kind="ctc")
    d["robot"]["source"] = "../urdf/two_link.urdf"
    text = (REPO / "urdf" / "two_link.urdf").read_text()
    import hashlib

    sha = hashlib.sha256(text.encode()).hexdigest()
    elsewhere = str(tmp_path / "not" / "here")
    payload = {"id": "u", "scenario": d, "base_dir": elsewhere, "urdf_sha256": sha, "success_bound": 1.0}
    rec = run_case(payload, {sha: text})
    assert rec["status"] == "ok", rec["error"]
    local = run_case({**payload, "base_dir": str(BASE.parent)})
    assert local["metrics"] == rec["metrics"]
    assert run_case(payload)["status"] == "failed"


# --------------------------------------------------------------------------- campaigns on Dask


def test_local_cluster_sweep_table_equals_cases_run_one_by_one(tmp_path, capsys):
    """The embedded default (no scheduler address): a LocalCluster started for the sweep."""
    path = write_sweep(tmp_path, TINY.format(horizon=0.3))
    out = tmp_path / "out"
    res = run_sweep(path, out, workers=2, progress=False)
    assert res.ran and len(res.ran) == TINY_COUNT and set(res.ran.values()) == {"ok"}
    assert "= 18 cases" in capsys.readouterr().out  # the count is printed before anything runs
    table = pd.read_csv(out / "results.csv")
    assert len(table) == TINY_COUNT and set(table["status"]) == {"ok"}
    assert sorted(table["case_id"]) == sorted(c.id for c in res.expansion.cases)
    for case in res.expansion.cases:
        alone = run(scenario_from_dict(case.scenario, case.base_dir)).metrics
        row = table[table["case_id"] == case.id].iloc[0]
        rec = json.loads((out / "cases" / f"{case.id}.json").read_text())
        assert rec["metrics"] == to_jsonable(alone)  # bit for bit
        for key, value in summarize(alone).items():
            if isinstance(value, float):  # the CSV's text round trip: exact with pandas >= 3, to the last digit before
                assert float(row[key]) == pytest.approx(value, rel=1e-15, abs=0, nan_ok=True), (case.id, key)
                assert no_nan_equal(rec["summary"][key] if rec["summary"][key] != "NaN" else float("nan"), value)
        assert rec["scenario"] == case.scenario and rec["ppgeneric_version"]
    # the report exists with its plots, and a worst case's command reruns it alone with the same metrics
    report = (out / "report" / "report.md").read_text()
    assert (out / "report" / "rmse_box.png").stat().st_size > 0 and (out / "report" / "success_rate.png").stat().st_size > 0
    cmd = next(line for line in report.splitlines() if "`ppgeneric run " in line).split("`ppgeneric run ")[1].split("`")[0]
    case_toml = Path(cmd) if Path(cmd).is_absolute() else Path.cwd() / cmd
    cid = case_toml.stem
    assert main(["run", str(case_toml), "--out", str(tmp_path / "alone"), "--no-plots", "--no-progress"]) == 0
    again = json.loads((tmp_path / "alone" / "metrics.json").read_text())
    assert again == json.loads((out / "cases" / f"{cid}.json").read_text())["metrics"]


def test_failing_cases_are_recorded_and_the_others_finish(tmp_path, scheduler):
    text = f"""
name = "with_failures"
base = "{BASE}"
override = {{simulation = {{horizon = 0.2, T_d = 0.1}}, metrics = {{steady_from = 0.1}}}}
[grid]
controllers = ["ctc", {{kind = "ppc", clamp_fraction = 1.5, label = "ppc_bad_clamp"}}, {{kind = "ppftc", rho0 = 1.2, label = "ppftc_narrow"}}]
initial = [{{q = [-1.3, 0.7], v = [0.0, 0.0]}}, {{q = [0.0, 0.0], error = [0.1, 0.1], label = "both_q_and_error"}}]
"""
    out = tmp_path / "out"
    res = run_sweep(write_sweep(tmp_path, text), out, scheduler=scheduler, progress=False)
    table = pd.read_csv(out / "results.csv")
    assert len(table) == 6
    by = {(r.controller, r.initial): r for r in table.itertuples()}
    assert by[("ctc", "ic0")].status == "ok"
    assert by[("ppc_bad_clamp", "ic0")].status == "failed" and "clamp_fraction must be in (0, 1)" in by[("ppc_bad_clamp", "ic0")].error
    assert by[("ppftc_narrow", "ic0")].status == "failed" and "funnel" in by[("ppftc_narrow", "ic0")].error and "rho0" in by[("ppftc_narrow", "ic0")].error
    for ctrl in ("ctc", "ppc_bad_clamp", "ppftc_narrow"):  # an invalid generated scenario
        r = by[(ctrl, "both_q_and_error")]
        assert r.status == "failed" and "either 'q'" in r.error
    rec = json.loads((out / "cases" / f"{by[('ppftc_narrow', 'ic0')].case_id}.json").read_text())
    assert "Traceback" in rec["traceback"] and rec["scenario"]["controller"] == {"kind": "ppftc", "rho0": 1.2}
    assert "## Failed cases (5)" in (out / "report" / "report.md").read_text()
    # a failure is a finished case (deterministic): not rerun, unless asked
    assert run_sweep(out.parent / "sweep.toml", out, scheduler=scheduler, progress=False).ran == {}
    again = run_sweep(out.parent / "sweep.toml", out, scheduler=scheduler, progress=False, retry_failed=True)
    assert len(again.ran) == 5 and set(again.ran.values()) == {"failed"}
    assert res.skipped == 0


def _snapshot(out: Path) -> dict[str, bytes]:
    return {p.stem: p.read_bytes() for p in (out / "cases").glob("*.json")}


def _check_resumed(out: Path, before: dict[str, bytes], res) -> None:
    """Every case done exactly once: the records from before are untouched, the rest were run by the resume."""
    after = _snapshot(out)
    ids = {c.id for c in res.expansion.cases}
    assert set(after) == ids
    for cid, data in before.items():
        assert after[cid] == data, f"case {cid} was run again"
    assert set(res.ran) == ids - set(before) and res.skipped == len(before)
    sessions = {cid: json.loads(data)["session"] for cid, data in after.items()}
    assert {cid for cid, s in sessions.items() if s == res.session} == ids - set(before)
    assert all(sessions[cid] != res.session for cid in before)
    assert set(finished_ids(out)) == ids  # every case file parses: none was half-written by the kill
    table = pd.read_csv(out / "results.csv")
    assert len(table) == len(ids) and table["case_id"].is_unique and set(table["status"]) == {"ok"}


def test_interrupted_by_a_case_limit_then_resumed(tmp_path, scheduler):
    path = write_sweep(tmp_path, TINY.format(horizon=0.3))
    out = tmp_path / "out"
    first = run_sweep(path, out, scheduler=scheduler, max_cases=7, progress=False)
    assert len(first.ran) == 7
    assert (pd.read_csv(out / "results.csv")["status"] == "missing").sum() == TINY_COUNT - 7
    before = _snapshot(out)
    _check_resumed(out, before, run_sweep(path, out, scheduler=scheduler, progress=False))


def test_killed_campaign_resumes_and_ends_with_every_case_done_once(tmp_path, scheduler):
    """SIGKILL to the whole campaign (client, nannies, workers) part way, then the same command again."""
    path = write_sweep(tmp_path, TINY.format(horizon=1.0))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "ppgeneric.cli.main", "sweep", str(path), "--out", str(out), "--workers", "1", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while len(list((out / "cases").glob("*.json"))) < 4:
            assert proc.poll() is None, "the campaign ended before it could be killed"
            assert time.monotonic() < deadline, "no case finished within 60 s"
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    before = _snapshot(out)
    assert 4 <= len(before) < TINY_COUNT
    res = run_sweep(path, out, scheduler=scheduler, progress=False)
    _check_resumed(out, before, res)


def test_cli_dry_run_prints_the_count(tmp_path, capsys):
    path = write_sweep(tmp_path, TINY.format(horizon=0.3))
    assert main(["sweep", str(path), "--dry-run"]) == 0
    assert "= 18 cases" in capsys.readouterr().out
    assert main(["sweep", str(tmp_path / "nope.toml")]) == 2


@pytest.mark.parametrize("name", ["paper_campaign.toml", "panda_campaign.toml"])
def test_repository_campaigns_expand(name):
    exp = expand(load_sweep(REPO / "scenarios" / name))
    assert len(exp.cases) > 10 and all(c.invalid is None for c in exp.cases)
