"""The campaign engine: typed records, executors, assessors, and the issue-14 guards (names, files, TLS, worker folders)."""

from __future__ import annotations

import hashlib
import json
import os
import stat
import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ppgeneric.api import run, run_sweep
from ppgeneric.campaigns import engine
from ppgeneric.campaigns.engine import (
    Case,
    CaseRecord,
    Job,
    RecordStore,
    case_id,
    execute_case,
    open_pool,
    run_cases,
    tls_security,
)
from ppgeneric.campaigns.study import study_from_dict
from ppgeneric.campaigns.sweep import expand, sweep_from_dict
from ppgeneric.campaigns.sweep_runs import SWEEP_JOB
from ppgeneric.cli.main import main
from ppgeneric.errors import ScenarioError
from ppgeneric.metrics import Metrics, compute_metrics
from ppgeneric.scenario.schema import load_scenario, scenario_from_dict, scenario_to_dict
from ppgeneric.storage import to_jsonable

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"
BASE = SCENARIOS / "paper_2dof_nofault.toml"


def _short(**controller) -> dict:
    d = scenario_to_dict(load_scenario(BASE))
    d["simulation"].update(horizon=0.2, T_d=0.1)
    d["metrics"]["steady_from"] = 0.1
    d["controller"] = controller or {"kind": "ctc"}
    return d


def _case(d: dict, **labels) -> Case:
    return Case(case_id(d), d, labels, str(BASE.parent), params={"success_bound": 1.0})


# --------------------------------------------------------------------------- typed results


def test_metrics_round_trip_the_metrics_json_structure():
    r = run(scenario_from_dict(_short(kind="pdg"), BASE.parent))
    typed = Metrics.of(r.result, r.setup.steady_from, r.setup.plant.faults)
    assert typed.to_dict() == r.metrics  # exactly what metrics.json holds
    via_json = Metrics.from_dict(json.loads(json.dumps(to_jsonable(r.metrics))))
    assert json.dumps(to_jsonable(via_json.to_dict())) == json.dumps(to_jsonable(r.metrics))
    assert typed.all_joints.steady.RMSE == r.metrics["all_joints"]["steady"]["RMSE"]
    assert typed.joint_set("actuated").window("whole").MAE == r.metrics["actuated_joints"]["whole"]["MAE"]
    # the largest steady |e_i| is the largest per-joint steady MAE, an independent path through the time series
    steady = r.result.t >= r.setup.steady_from - 1e-12
    assert typed.all_joints.steady_max_error() == pytest.approx(float(np.max(np.abs(r.result.error[steady]))), rel=0, abs=0)
    with pytest.raises(KeyError, match="valid: all, actuated"):
        typed.joint_set("some")


def test_case_record_round_trips_and_keeps_unknown_fields():
    rec = execute_case(_case(_short(), controller="ctc"), SWEEP_JOB)
    assert rec.status == "ok" and isinstance(rec.metrics, Metrics) and rec.ran
    assert rec.summary["success"] in (True, False)
    assert rec.feasible in (True, False) and rec.recovered in (True, False)  # every case is assessed (issue 11)
    assert rec.assessment_error is None
    d = rec.to_dict()
    assert d["axes"] == {"controller": "ctc"} and {"feasible", "feasibility_margin", "recovered", "excursion_ratio"} <= set(d)
    d["something_else"] = 1
    back = CaseRecord.from_dict(json.loads(json.dumps(to_jsonable(d))))
    assert back.metrics == Metrics.from_dict(json.loads(json.dumps(to_jsonable(rec.metrics.to_dict()))))
    assert back.extra == {"something_else": 1} and back.labels == rec.labels and back.status == "ok"


# --------------------------------------------------------------------------- executors and the assessor hook


def test_the_same_cases_on_a_process_pool_and_in_process_give_the_same_records():
    cases = [_case(_short(kind=k), controller=k) for k in ("ctc", "pdg", "ppc")]
    got: dict[str, dict[str, CaseRecord]] = {"pool": {}, "here": {}}
    with open_pool("process", 2) as pool:
        assert pool.executor is not None
        run_cases(cases, SWEEP_JOB, pool, lambda c, r: got["pool"].__setitem__(c.id, r))
    with open_pool("process", 1) as pool:
        assert pool.executor is None
        run_cases(cases, SWEEP_JOB, pool, lambda c, r: got["here"].__setitem__(c.id, r))
    assert set(got["pool"]) == set(got["here"]) == {c.id for c in cases}
    for cid, rec in got["here"].items():
        assert got["pool"][cid].metrics == rec.metrics and got["pool"][cid].summary == rec.summary
        assert got["pool"][cid].pid != os.getpid() and rec.pid == os.getpid()


def _crash(case, setup, result, metrics):  # a worker that dies in the middle of a case
    os._exit(1)


def test_a_worker_that_dies_gives_lost_records_not_a_crash():
    cases = [_case(_short(), controller="ctc")]
    recs = []
    with open_pool("process", 2) as pool:
        run_cases(cases, Job(analyse=_crash), pool, lambda c, r: recs.append(r))
    assert [r.status for r in recs] == ["lost"] and "worker lost" in recs[0].error
    assert "lost" not in engine.FINISHED  # retried on resume


def test_assessors_fill_the_optional_fields_and_their_failures_are_recorded(tmp_path, monkeypatch):
    (tmp_path / "my_assessors.py").write_text(textwrap.dedent("""
        def assess(setup, result, metrics):
            return {"feasible": bool(metrics.completed), "feasibility_margin": 0.25}

        def recovery(setup, result, metrics):
            return {"recovered": False, "excursion_ratio": float(metrics.all_joints.steady.MAE)}

        def broken(setup, result, metrics):
            raise RuntimeError("no idea")

        def wrong(setup, result, metrics):
            return {"feasibel": True}
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    case = _case(_short(), controller="ctc")
    rec = execute_case(case, Job(summarize=SWEEP_JOB.summarize, assessors=("my_assessors:assess", "my_assessors:recovery")))
    assert rec.status == "ok" and rec.assessment_error is None
    assert (rec.feasible, rec.feasibility_margin, rec.recovered) == (True, 0.25, False)
    assert rec.excursion_ratio == rec.metrics.all_joints.steady.MAE
    bad = execute_case(case, Job(assessors=("my_assessors:broken", "my_assessors:wrong", "nowhere:thing")))
    assert bad.status == "ok" and bad.metrics is not None  # the case keeps its result
    for part in ("RuntimeError: no idea", "unknown field(s) ['feasibel']", "assessor 'nowhere:thing' not found"):
        assert part in bad.assessment_error


def test_sweep_table_has_the_assessment_columns_and_the_report_splits_feasible_cases(tmp_path):
    sweep = sweep_from_dict({"name": "feas", "base": str(BASE), "override": {"simulation": {"horizon": 0.2, "T_d": 0.1}, "metrics": {"steady_from": 0.1}},
                             "grid": {"controllers": ["ctc", "pdg"], "initial": [{"error": [0.1, 0.1]}, {"error": [0.2, -0.1]}]}})
    out = tmp_path / "out"
    res = run_sweep(sweep, out, workers=1, progress=False, log=lambda *a: None)
    table = pd.read_csv(out / "results.csv")
    for k in ("feasible", "feasibility_margin", "recovered", "excursion_ratio"):
        assert k in table and table[k].notna().all()  # every case is assessed by the default assessors (issue 11)
    assert table["feasible"].all()  # unlimited torque on the paper arm: every fault-free task is feasible
    store = RecordStore(out / "cases")
    for k, c in enumerate(res.expansion.cases):  # what an assessor would have written
        rec = store.read(c.id)
        rec.feasible, rec.feasibility_margin = k % 2 == 0, 0.1 * (1 if k % 2 == 0 else -1)
        store.write(rec)
    from ppgeneric.report.sweep import build_table, write_report

    table = build_table(out)
    assert sorted(table["feasible"].tolist()) == [False, False, True, True]
    text = write_report(out, table).read_text()
    assert "## Feasible and infeasible cases" in text and "2 case(s) assessed feasible, 2 infeasible" in text


# --------------------------------------------------------------------------- issue 14: names and paths


@pytest.mark.parametrize("name", ["../escape", "a/b", "..", "x y", ""])
def test_study_and_sweep_names_are_file_names(name):
    with pytest.raises(ScenarioError, match=r"name: .*names are letters, digits"):
        sweep_from_dict({"name": name, "base": str(BASE)})
    with pytest.raises(ScenarioError, match=r"name: .*names are letters, digits"):
        study_from_dict({"name": name, "base": "paper_2dof.toml", "controllers": ["pdg"], "comparison": {}}, SCENARIOS, "s.toml")


def test_a_study_named_with_dots_deletes_nothing_outside_its_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    victim = tmp_path / "report.md"
    victim.write_text("someone else's report")
    study = tmp_path / "s.toml"
    study.write_text(f'name = "../"\nbase = "{SCENARIOS / "paper_2dof.toml"}"\ncontrollers = ["pdg"]\nhorizon = 2.5\n[comparison]\n')
    assert main(["study", str(study), "--no-progress"]) == 2
    assert victim.read_text() == "someone else's report" and not (tmp_path / "results").exists()


def test_a_tampered_sweep_json_cannot_point_outside_the_folder(tmp_path):
    out = tmp_path / "out"
    sweep = sweep_from_dict({"name": "t", "base": str(BASE), "override": {"simulation": {"horizon": 0.2, "T_d": 0.1}, "metrics": {"steady_from": 0.1}},
                             "grid": {"controllers": ["ctc"]}})
    run_sweep(sweep, out, workers=1, progress=False, log=lambda *a: None)
    meta = json.loads((out / "sweep.json").read_text())
    meta["cases"][0]["id"] = "../../evil"
    (out / "sweep.json").write_text(json.dumps(meta))
    from ppgeneric.report.sweep import build_table

    with pytest.raises(ScenarioError, match="is not a case id"):
        build_table(out)
    assert not (tmp_path / "evil.json").exists()


def test_a_study_horizon_shorter_than_T_d_is_a_clean_error_up_front(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["study", str(SCENARIOS / "paper_study_quick.toml"), "--out", str(out), "--horizon", "1.5", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "horizon 1.5 s is not longer than T_d = 2 s" in err and "Traceback" not in err
    assert not out.exists()  # nothing half-written


# --------------------------------------------------------------------------- issue 14: worker folders


@pytest.fixture
def fresh_private(tmp_path, monkeypatch):
    monkeypatch.setattr(engine.tempfile, "gettempdir", lambda: str(tmp_path))
    monkeypatch.setattr(engine, "_PRIVATE", {})
    return tmp_path


def test_worker_urdf_copies_live_in_a_private_folder_and_are_checked_by_sha256(fresh_private):
    text = (REPO / "urdf" / "two_link.urdf").read_bytes()
    sha = hashlib.sha256(text).hexdigest()
    d = _short()
    d["robot"]["source"] = "../urdf/two_link.urdf"
    elsewhere = str(fresh_private / "not" / "here")
    s, folder = engine.local_urdf(d, elsewhere, sha, {sha: text})
    target = Path(s["robot"]["source"])
    home = engine.private_dir()
    assert home == fresh_private / f"ppgeneric-{os.getuid()}" and target.is_relative_to(home)
    assert stat.S_IMODE(home.stat().st_mode) == 0o700 and home.stat().st_uid == os.getuid()
    assert target.read_bytes() == text
    target.write_text("<robot name='planted'/>")  # someone changed the file: it is not used as it is
    s2, _ = engine.local_urdf(d, elsewhere, sha, {sha: text})
    assert Path(s2["robot"]["source"]).read_bytes() == text
    with pytest.raises(ScenarioError, match="does not have the SHA-256"):
        engine.local_urdf(d, elsewhere, sha, {sha: text + b" "})
    rec = execute_case(Case("0" * 16, d, {}, elsewhere, sha, params={"success_bound": 1.0}), SWEEP_JOB, {sha: text})
    assert rec.status == "ok", rec.error


def test_a_shared_folder_someone_else_made_is_not_used(fresh_private):
    planted = fresh_private / f"ppgeneric-{os.getuid()}"
    planted.mkdir()
    os.chmod(planted, 0o777)
    home = engine.private_dir()
    assert home != planted and stat.S_IMODE(home.stat().st_mode) == 0o700


# --------------------------------------------------------------------------- issue 14: TLS to the scheduler


def test_tls_options_are_checked(tmp_path):
    assert tls_security(None) is None and tls_security("tcp://h:8786") is None
    with pytest.raises(ScenarioError, match="go with --scheduler tls://"):
        tls_security("tcp://h:8786", ca_file="ca.pem")
    with pytest.raises(ScenarioError, match="needs --tls-cert, --tls-key"):
        tls_security("tls://h:8786", ca_file=str(tmp_path))
    with pytest.raises(ScenarioError, match="--tls-ca-file: file not found"):
        tls_security("tls://h:8786", str(tmp_path / "ca.pem"), str(tmp_path / "c.pem"), str(tmp_path / "k.pem"))
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'name = "x"\nbase = "{BASE}"\n')
    assert main(["sweep", str(sweep), "--scheduler", "tls://127.0.0.1:1", "--dry-run"]) == 2


def _certificates(folder: Path) -> dict[str, str]:
    """A throwaway CA and one certificate it signed (openssl), for the cluster and the client."""
    def ssl(*args):
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True)

    ssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "1", "-subj", "/CN=ppgeneric-test-ca")
    ssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "node.key", "-out", "node.csr", "-subj", "/CN=localhost")
    (folder / "ext.cnf").write_text("basicConstraints=CA:FALSE\nsubjectAltName=DNS:localhost,IP:127.0.0.1\n")
    ssl("x509", "-req", "-in", "node.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out", "node.pem", "-days", "1",
        "-extfile", "ext.cnf")
    return {k: str(folder / f) for k, f in (("ca", "ca.pem"), ("cert", "node.pem"), ("key", "node.key"))}


@pytest.mark.skipif(subprocess.run(["which", "openssl"], capture_output=True).returncode != 0, reason="needs the openssl command")
def test_a_sweep_runs_on_a_tls_scheduler_with_certificates(tmp_path):
    import logging

    from distributed import LocalCluster, Security

    pem = _certificates(tmp_path)
    sec = Security(tls_ca_file=pem["ca"], tls_scheduler_cert=pem["cert"], tls_scheduler_key=pem["key"], tls_worker_cert=pem["cert"],
                   tls_worker_key=pem["key"], tls_client_cert=pem["cert"], tls_client_key=pem["key"], require_encryption=True)
    sweep = sweep_from_dict({"name": "tls", "base": str(BASE), "override": {"simulation": {"horizon": 0.2, "T_d": 0.1}, "metrics": {"steady_from": 0.1}},
                             "grid": {"controllers": ["ctc", "pdg"]}})
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, protocol="tls://", security=sec, dashboard_address=None,
                      silence_logs=logging.ERROR, host="127.0.0.1") as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tls://")
        client_sec = tls_security(address, pem["ca"], pem["cert"], pem["key"])
        res = run_sweep(sweep, tmp_path / "out", scheduler=address, security=client_sec, progress=False, log=lambda *a: None)
    assert set(res.ran.values()) == {"ok"} and len(res.ran) == 2
    for c in expand(sweep).cases:
        alone = run(scenario_from_dict(c.scenario, c.base_dir)).metrics
        assert json.loads((tmp_path / "out" / "cases" / f"{c.id}.json").read_text())["metrics"] == to_jsonable(alone)


def test_compute_metrics_is_the_typed_metrics_as_a_dict():
    r = run(scenario_from_dict(_short(kind="ctc"), BASE.parent))
    assert compute_metrics(r.result, r.setup.steady_from) == Metrics.of(r.result, r.setup.steady_from).to_dict()


def test_a_study_whose_every_run_failed_still_gets_a_complete_report(tmp_path):
    import re
    import warnings

    from ppgeneric.api import run_study

    st = study_from_dict({"name": "allfail", "base": "paper_2dof.toml", "horizon": 2.2, "controllers": ["ppftc"],
                          "fault_cases": [{"name": "none", "faults": []}], "comparison": {"q": [-3.0, 0.7], "fault_case": "none"},
                          "T_d_sweep": {"values": [1.0], "controllers": ["ppftc"]}}, SCENARIOS, "allfail.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # matplotlib on empty axes
        out = run_study(st, out=tmp_path / "report", workers=1, progress=False)
    text = (out / "report.md").read_text()
    assert "FAILED: ScenarioError" in text and "funnel" in text  # the funnel refusal names the joint (a ScenarioError, a ValueError)
    summary = json.loads((out / "study.json").read_text())
    assert summary["failed"] == summary["runs"] == 2
    for rel in {x for x in re.findall(r"\]\(([^)\s]+)\)", text) if not re.match(r"^[a-z]+://", x)}:
        assert (out / rel).is_file(), rel


def test_the_feasibility_verdict_is_shared_by_the_controllers_of_one_task(tmp_path):
    """Issue 17: the verdict depends on the plant and the task, not on the controller; it is computed once per task."""
    from ppgeneric.campaigns import assessors
    from ppgeneric.scenario.assembly import build
    from ppgeneric.scenario.schema import load_scenario

    sc = load_scenario(BASE)
    sc = sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"horizon": 0.3, "T_d": 0.1})})
    sc = sc.model_copy(update={"controller": type(sc.controller)(kind="ctc")})  # ctc and pdg: the same task envelope
    a = build(sc)
    b = build(sc.model_copy(update={"controller": type(sc.controller)(kind="pdg")}))
    c = build(sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"horizon": 0.4, "T_d": 0.1})}))
    env = assessors.task_envelope(a)
    assert assessors.task_key(a, env) == assessors.task_key(b, env) != assessors.task_key(c, env)
    assert assessors.task_key(a, env) != assessors.task_key(a, env * 2)
    assessors._VERDICTS.clear()
    first = assessors.feasibility(a, None, None)
    assert len(assessors._VERDICTS) == 1 and assessors.feasibility(b, None, None) == first and len(assessors._VERDICTS) == 1
