"""``ppgeneric study STUDYFILE``: the paper's comparative study (or any study file) and its report."""

from __future__ import annotations

import json
from pathlib import Path

from ..api import run_study
from ..campaigns.study import load_study
from ..scenario.locate import find_scenario


def _find_study(name: str) -> Path:
    return find_scenario(name)


def kept_after_disk_full(args) -> str:
    """What a study that hit a full disk kept (for :func:`ppgeneric.cli.main.disk_full_message`)."""
    out = Path(args.out) if args.out else Path("results") / load_study(_find_study(args.studyfile)).name
    return (f"0 runs kept: a study holds its runs in memory until its report is written, so {out} is incomplete; "
            "a study does not resume yet: running the same command again runs it again")


def cmd_study(args) -> int:
    path = _find_study(args.studyfile)
    study = load_study(path)
    out = Path(args.out) if args.out else Path("results") / study.name
    cmd = "ppgeneric study " + " ".join(
        [args.studyfile] + (["--out", args.out] if args.out else []) + (["--horizon", f"{args.horizon:g}"] if args.horizon else [])
        + (["--workers", str(args.workers)] if args.workers else []) + (["--quick"] if args.quick else []))
    print(f"study: {path}")
    folder = run_study(study, out=out, horizon=args.horizon, workers=args.workers, quick=args.quick, progress=not args.no_progress, command=cmd)
    summary = json.loads((folder / "study.json").read_text())
    print(f"runs: {summary['runs']} ({summary['failed']} failed, {summary['diverged']} diverged), wall time {summary['wall_s']:.0f} s")
    print(f"report: {folder / 'report.md'}")
    return 3 if summary["failed"] else 0


def add_subparser(subparsers) -> None:
    """Add ``ppgeneric study STUDYFILE [--out DIR] [--horizon H] [--workers N] [--quick]``."""
    p = subparsers.add_parser("study", help="run a comparative study (study file) and write a report folder")
    p.add_argument("studyfile", help="study TOML (as given, or looked up in scenarios/)")
    p.add_argument("--out", help="report folder (default: results/<study name>)")
    p.add_argument("--horizon", type=float, help="override the simulated time of every run [s]")
    p.add_argument("--workers", type=int, help="parallel processes (default: the study file's, capped by the CPU count)")
    p.add_argument("--quick", action="store_true", help="smoke run: horizon at most 3 s, at most two entries per group")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_study)
