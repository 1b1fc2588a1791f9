"""A full disk is an expected error (issue 18): ``run``, ``sweep`` and ``study`` name the file they could not write,
say how many cases are kept and how to go on, exit 2, and write no traceback file.

The full disk is simulated at the atomic writer (:func:`ppgeneric.storage.atomic_path`'s rename raises
``OSError(ENOSPC)`` without a file name, as a failed ``write`` does), after a given number of files.
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import pytest

from ppgeneric import storage
from ppgeneric.cli.main import main
from ppgeneric.scenario.toml import dumps

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"
BASE = SCENARIOS / "paper_2dof_nofault.toml"


@pytest.fixture
def disk(monkeypatch, tmp_path):
    """``fill(after, match)``: the disk is full for every file whose name contains ``match`` once ``after`` of them were written."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # where a traceback file would go if the results folder could not take it
    monkeypatch.delenv("PPGENERIC_TRACEBACK", raising=False)
    real = storage._replace
    state = {"after": None, "match": "", "written": 0}

    def replace(src, dst):
        if state["after"] is not None and state["match"] in Path(dst).name:
            if state["written"] >= state["after"]:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            state["written"] += 1
        return real(src, dst)

    monkeypatch.setattr(storage, "_replace", replace)

    def fill(after: int, match: str = "") -> None:
        state.update(after=after, match=match, written=0)

    return fill


def _no_traceback_anywhere(*folders: Path) -> None:
    for f in folders:
        assert not list(f.rglob("traceback-*.txt")) if f.exists() else True
    assert not [p for f in folders if f.exists() for p in f.rglob(".*.tmp")], "a temporary file was left behind"


def test_run_on_a_full_disk_names_the_file_and_exits_2(tmp_path, disk, capsys):
    out = tmp_path / "out"
    disk(0, "timeseries.csv")
    assert main(["run", str(BASE), "--out", str(out), "--horizon", "0.2", "--no-progress", "--no-plots", "--no-html"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "internal error" not in err and "traceback" not in err
    assert f"could not write {out / 'timeseries.csv'}" in err and "disk is full" in err
    assert "0 of 1 run kept" in err and "run the same command again" in err
    assert not (out / "metrics.json").exists()
    _no_traceback_anywhere(out, tmp_path / "cache")


def _sweep_file(tmp_path: Path) -> Path:
    text = f"""
name = "full_disk"
base = "{BASE}"

[override]
simulation.horizon = 0.15
simulation.T_d = 0.05
metrics.steady_from = 0.05

[grid]
controllers = ["ctc", "pdg"]

[grid.faults]
modes = ["normal", "loe"]
joints = ["joint2"]
starts = [0.1]
"""
    path = tmp_path / "sweep.toml"
    path.write_text(text)
    return path


def test_sweep_on_a_full_disk_keeps_the_finished_cases_and_a_rerun_resumes(tmp_path, disk, capsys):
    path, out = _sweep_file(tmp_path), tmp_path / "sweep"
    disk(2, ".json")  # sweep.json and one case record get through, then the disk is full
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "internal error" not in err and "could not write " + str(out / "cases") in err and ".json" in err
    kept = [p for p in (out / "cases").glob("*.json")]
    assert len(kept) == 1 and "1 of 4 case(s) kept" in err and "resumes" in err
    _no_traceback_anywhere(out, tmp_path / "cache")
    disk(None)  # space again: the same command resumes
    capsys.readouterr()
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    said = capsys.readouterr().out
    assert "1 already done" in said and "3 to run" in said
    records = [json.loads(p.read_text()) for p in (out / "cases").glob("*.json")]
    assert len(records) == 4 and len({r["id"] for r in records}) == 4 and all(r["status"] == "ok" for r in records)


def test_study_on_a_full_disk_names_the_file_and_exits_2(tmp_path, disk, capsys):
    study = {"name": "tiny", "base": str(SCENARIOS / "paper_2dof.toml"), "horizon": 2.2, "controllers": ["pdg", "ctc"],
             "fault_cases": [{"name": "none", "faults": []}], "comparison": {"q": [-1.3, 0.7], "fault_case": "none"}}
    path, out = tmp_path / "tiny.toml", tmp_path / "study"
    path.write_text(dumps(study))
    disk(1)  # the first file of the report gets through, then the disk is full
    assert main(["study", str(path), "--out", str(out), "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "internal error" not in err and f"could not write {out}" in err and "0 runs kept" in err
    assert "run the same command again" in err
    _no_traceback_anywhere(out, tmp_path / "cache")
