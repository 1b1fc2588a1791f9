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
    p.set_defaults(func=cmd_bench)
