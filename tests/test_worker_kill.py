"""A worker killed with SIGKILL mid-campaign (issue 18): every case is recorded exactly once, the killed one is rerun and says so.

For each executor the engine accepts (a local process pool, a Dask local cluster), one
case of the campaign kills its own worker process with SIGKILL the first time it runs
(after its simulation, i.e. mid-case); a marker file makes it survive the rerun.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from ppgeneric.campaigns import engine
from ppgeneric.campaigns.engine import Case, Job, case_id, open_pool, run_cases
from ppgeneric.scenario.schema import load_scenario, scenario_to_dict

REPO = Path(__file__).resolve().parents[1]
BASE = REPO / "scenarios" / "paper_2dof_nofault.toml"


def _kill_once(case, setup, result, metrics):
    """Kill this worker with SIGKILL the first time the victim case runs (a marker file remembers it)."""
    marker = case.params.get("kill_once")
    if marker and not os.path.exists(marker):
        Path(marker).touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return os.getpid()


def _cases(tmp_path: Path, n: int = 5, victim: int = 1) -> list[Case]:
    out = []
    for i in range(n):
        d = scenario_to_dict(load_scenario(BASE))
        d["simulation"].update(horizon=0.1 + 0.02 * i, T_d=0.05)
        d["metrics"]["steady_from"] = 0.05
        d["controller"] = {"kind": "ctc"}
        params = {"kill_once": str(tmp_path / "killed")} if i == victim else {}
        out.append(Case(case_id(d), d, {"i": i}, str(BASE.parent), params=params))
    return out


@pytest.mark.parametrize("kind", ["process", "dask"])
def test_a_worker_killed_mid_campaign_loses_no_case_and_duplicates_none(tmp_path, kind):
    cases = _cases(tmp_path)
    got = []
    with open_pool(kind, 2) as pool:
        run_cases(cases, Job(analyse=_kill_once), pool, lambda c, r: got.append((c.id, r)))
    assert (tmp_path / "killed").exists()  # the victim really killed its worker
    ids = [cid for cid, _ in got]
    assert sorted(ids) == sorted(c.id for c in cases)  # every case exactly once
    assert all(r.status == "ok" for _, r in got), [(r.status, r.error) for _, r in got]
    victim = dict(got)[cases[1].id]
    assert victim.reruns >= 1 and victim.to_dict()["reruns"] == victim.reruns  # rerun, and its record says so
    assert victim.analysis != os.getpid()  # ran in a worker, not here


def test_a_case_that_kills_every_worker_is_recorded_lost_after_its_reruns_and_the_others_finish(tmp_path):
    cases = _cases(tmp_path, n=4)
    killer = cases[1].id
    job_by_case = Job(analyse=_kill_if_killer)
    got = []
    with open_pool("process", 2) as pool:
        run_cases([Case(c.id, c.scenario, c.labels, c.base_dir, params={"killer": c.id == killer}) for c in cases],
                  job_by_case, pool, lambda c, r: got.append((c.id, r)))
    recs = dict(got)
    assert sorted(recs) == sorted(c.id for c in cases) and len(got) == len(cases)
    assert recs[killer].status == "lost" and recs[killer].reruns >= engine.RERUNS and "attempts)" in recs[killer].error
    assert all(r.status == "ok" for cid, r in recs.items() if cid != killer)


def _kill_if_killer(case, setup, result, metrics):
    if case.params.get("killer"):
        os.kill(os.getpid(), signal.SIGKILL)
