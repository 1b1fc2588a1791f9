"""The bench's campaign record and issue 18's target table (pure functions on given figures; no timing here)."""

from __future__ import annotations

import json
from datetime import datetime, timedelta, timezone

import pytest

from ppgeneric.bench import campaign_record, fdi_parts_lines, issue18_targets


def _case(folder, i, pid, start, seconds, sim, status="ok"):
    t0 = datetime(2026, 12, 24, 10, 0, tzinfo=timezone.utc) + timedelta(seconds=start)
    rec = {"id": f"{i:016x}", "status": status, "host": "vm", "pid": pid, "started_at": t0.isoformat(),
           "finished_at": (t0 + timedelta(seconds=seconds)).isoformat(), "wall_time_s": seconds, "simulate_s": sim,
           "sweep": "arms_fault_campaign", "source_revision": "abc1234"}
    (folder / "cases" / f"{i:016x}.json").write_text(json.dumps(rec))


def test_campaign_record_reads_the_span_workers_and_share(tmp_path):
    (tmp_path / "cases").mkdir()
    # two workers, each runs two 10 s cases back to back from t = 5 s: the campaign spans 5 .. 25 s
    _case(tmp_path, 0, 11, 5.0, 10.0, 4.0)
    _case(tmp_path, 1, 11, 15.0, 10.0, 4.0)
    _case(tmp_path, 2, 12, 5.0, 10.0, 6.0)
    _case(tmp_path, 3, 12, 15.0, 10.0, 6.0, status="diverged")
    r = campaign_record(tmp_path)
    assert r["cases"] == 4 and r["workers"] == 2
    assert r["wall"] == pytest.approx(20.0)
    assert r["share"] == pytest.approx(20.0 / (2 * 20.0))
    assert r["statuses"] == {"ok": 3, "diverged": 1}
    assert r["revisions"] == ["abc1234"]


def test_campaign_record_refuses_an_empty_folder(tmp_path):
    with pytest.raises(ValueError, match="no case records"):
        campaign_record(tmp_path)
    (tmp_path / "cases").mkdir()
    (tmp_path / "cases" / "x.json").write_text("{not json")
    with pytest.raises(ValueError, match="unreadable case record x.json"):
        campaign_record(tmp_path)


def _loops(fdi_step, fdi_loop_us):
    return {"hand": 30.0, "runs": {"rl_ppftc": {"us_per_step": 30.0}, "rl_ppftc_fdi": {"us_per_step": fdi_loop_us}},
            "steps": [{"name": "rl_ppftc", "step": 10.0}, {"name": "rl_ppftc_fdi", "step": fdi_step}]}


def _cold(cold, warm, compile_s):
    return {"paper_2dof.toml": {"cold_best": cold, "warm": warm, "compile": compile_s},
            "panda_nofault.toml": {"cold_best": 5.0, "warm": 1.0, "compile": compile_s}}


def test_issue18_targets_judge_each_figure():
    met = "\n".join(issue18_targets(_cold(0.7, 0.4, 9.0), _loops(13.0, 37.5),
                                    {"cases": 832, "workers": 2, "wall": 590.0}))
    assert "missed" not in met and met.count("| met |") == 6
    missed = "\n".join(issue18_targets(_cold(3.0, 0.5, 12.0), _loops(30.0, 60.0),
                                       {"cases": 832, "workers": 2, "wall": 1200.0}))
    assert missed.count("**missed**") == 5
    assert "by 2.31x" in missed  # the step: 3.0x against 1.3x
    assert "by 1.600x" in missed  # the recommended loop: 0.5x against 0.8x
    assert "by 2.00 s" in missed  # compiling 12 s against 10 s
    assert "by 2.00x" in missed  # the campaign: 20 min against 10
    # a part of a campaign, or one on more workers, is not judged as the full one
    part = "\n".join(issue18_targets(_cold(0.7, 0.4, 9.0), _loops(13.0, 37.5), {"cases": 100, "workers": 2, "wall": 60.0}))
    assert "not judged" in part
    none = "\n".join(issue18_targets(_cold(0.7, 0.4, 9.0), _loops(13.0, 37.5), None))
    assert "not measured in this run" in none


def test_the_cli_takes_the_campaign_options():
    """``ppgeneric bench --campaign DIR`` / ``--full-campaign DIR`` reach the bench (one or the other)."""
    from ppgeneric.cli.main import build_parser

    p = build_parser()
    a = p.parse_args(["bench", "--campaign", "results/arms_full", "--clock", "wall"])
    assert a.campaign == "results/arms_full" and a.full_campaign is None and a.clock == "wall"
    assert p.parse_args(["bench", "--full-campaign", "x"]).full_campaign == "x"
    with pytest.raises(SystemExit):
        p.parse_args(["bench", "--campaign", "a", "--full-campaign", "b"])


def _parts(coriolis, tanh, kernel, python):
    parts = {"fast_step": kernel, "command": 0.4, "coriolis": coriolis, "tanh": tanh}
    extra = sum(parts.values()) + python
    return {"steps": {"rl_ppftc": 10.0, "rl_ppftc_fdi": 10.0 + extra}, "parts": parts, "extra": extra, "python": python,
            "floor": coriolis + tanh + kernel, "budget": 3.0}


def test_the_fdi_step_breakdown_sums_to_the_measured_difference_and_says_whether_the_floor_fits():
    over = "\n".join(fdi_parts_lines(_parts(1.6, 0.8, 1.7, 2.0)))
    assert "6.5 us more" in over and "(1.65x)" in over
    assert "| the wrapper's Python (the rest) | 2.00 | 31 % |" in over
    assert "4.1 us" in over and "1.37x the budget" in over  # 1.6 + 0.8 + 1.7 against 0.3 x 10 us
    within = "\n".join(fdi_parts_lines(_parts(1.0, 0.5, 1.0, 0.2)))
    assert "within it" in within and "the budget before" not in within
