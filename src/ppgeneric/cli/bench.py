"""``ppgeneric bench``: the benchmark suite (its measuring code lives in :mod:`ppgeneric.bench`)."""

from ..bench import add_subparser, cmd_bench

__all__ = ["add_subparser", "cmd_bench"]
