"""``ppgeneric bench``: the benchmark suite (its measuring code lives in :mod:`ppgeneric.bench`)."""

from __future__ import annotations

import argparse


def cmd_bench(args: argparse.Namespace) -> int:
    from ..bench import cmd_bench as run  # imported when asked for: the suite loads every controller

    return run(args)


def add_subparser(sub) -> None:
    p = sub.add_parser("bench", help="benchmark controller, plant and closed-loop steps against the bare Pinocchio calls")
    p.add_argument("--out", default=None, help="write the table as Markdown here (e.g. docs/benchmarks.md)")
    p.add_argument("--quick", action="store_true", help="fewer repetitions and shorter runs")
    p.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                   help="time the closed-loop comparisons on this process's CPU time (default; robust to other jobs) or wall time")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--campaign", metavar="DIR", default=None,
                   help="a finished full arms campaign (ppgeneric sweep scenarios/arms_fault_campaign.toml --out DIR): report its measured time")
    g.add_argument("--full-campaign", metavar="DIR", default=None,
                   help="run the full arms campaign into DIR first (2 workers; needs the machine to itself, about 10 minutes), then report it")
    p.set_defaults(func=cmd_bench)
