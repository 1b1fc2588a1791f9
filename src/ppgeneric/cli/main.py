"""The ``ppgeneric`` command.

``ppgeneric run [SCENARIO] [--out DIR]`` runs a scenario (default: the paper's
main case, ``scenarios/paper_2dof.toml``) with a progress bar and writes a
results folder. ``ppgeneric run --robot ARM [--controller KIND]`` does the
same for an arm nobody wrote a scenario for (a URDF path or an
example-robot-data name): the scenario is derived by :mod:`ppgeneric.scenario.derive`
and what it assumed is printed and saved as ``assumptions.json``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

from ..errors import PPGenericError
from ..storage import DISK_FULL
from ..scenario.locate import PAPER_SCENARIO, _repo_scenarios, find_scenario  # noqa: F401

#: Modules that each add one subcommand through ``add_subparser(subparsers)``
#: (a subcommand's ``func(args) -> int`` is set with ``set_defaults``).
SUBCOMMAND_MODULES: tuple[str, ...] = ("run", "sweep", "bench", "study", "replay")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ppgeneric", description="RL-PPFTC and baselines on any URDF arm")
    sub = p.add_subparsers(dest="command")
    for module in SUBCOMMAND_MODULES:
        importlib.import_module(f"ppgeneric.cli.{module}").add_subparser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        argv = ["run"]
    args = build_parser().parse_args(argv)
    if not hasattr(args, "func"):
        build_parser().print_help()
        return 2
    try:
        return args.func(args)
    except PPGenericError as e:  # bad input: one line, exit 2
        print(f"ppgeneric: error: {one_line(str(e))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ppgeneric: interrupted", file=sys.stderr)
        return 130
    except OSError as e:
        if e.errno in DISK_FULL:  # expected, not a bug: say what was not written and what is kept, exit 2
            print(disk_full_message(e, args), file=sys.stderr)
            return 2
        return internal_error(e, args)
    except Exception as e:  # a bug, not bad input: a short message, the traceback in a file
        return internal_error(e, args)


def internal_error(e: Exception, args: argparse.Namespace) -> int:
    """A bug, not bad input: a short message, the traceback in a file; exit 1."""
    if os.environ.get("PPGENERIC_TRACEBACK"):
        raise e
    where = write_traceback(e, getattr(args, "out", None))
    print(f"ppgeneric: internal error: {type(e).__name__}: {one_line(str(e))[:300]} "
          f"(a bug, please report it); full traceback: {where}", file=sys.stderr)
    return 1


def disk_full_message(e: OSError, args: argparse.Namespace) -> str:
    """What a full disk stopped: the file not written, what the command kept (its module's ``kept_after_disk_full``), how to go on."""
    what = e.filename or "(a file whose name the system did not give)"
    module = sys.modules.get(f"ppgeneric.cli.{getattr(args, 'command', '')}")
    kept_of = getattr(module, "kept_after_disk_full", None)
    try:
        kept = kept_of(args) if kept_of else "what was written before it is kept"
    except Exception as k:  # noqa: BLE001 - the message matters more than the count
        kept = f"what was written before it is kept (not counted: {type(k).__name__}: {k})"
    return (f"ppgeneric: error: the disk is full ({e.strerror or 'no space left on device'}): could not write {what}; {kept}. "
            "Free some space (or give --out on another disk) and run the same command again")


def one_line(message: str) -> str:
    """A possibly multi-line error message as one line (its lines joined by '; ')."""
    parts = [p.strip() for p in message.splitlines() if p.strip()]
    if len(parts) > 1 and parts[0].endswith(":"):
        return parts[0] + " " + "; ".join(parts[1:])
    return "; ".join(parts)


def traceback_dir(out: str | os.PathLike | None = None) -> Path:
    """Where a traceback is written: the results folder if it exists, else ``$XDG_CACHE_HOME/ppgeneric`` (``~/.cache``)."""
    if out and Path(out).is_dir():
        return Path(out)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ppgeneric"


def write_traceback(exc: BaseException, out: str | os.PathLike | None = None) -> str:
    """Write the traceback of ``exc`` to a new file (mode 0600) and return its path (or why it could not be written)."""
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    header = f"ppgeneric {' '.join(sys.argv[1:])}\n{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}\n\n"
    for folder in (traceback_dir(out), Path(tempfile.gettempdir())):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd, path = tempfile.mkstemp(prefix="traceback-", suffix=".txt", dir=folder)
            with os.fdopen(fd, "w") as f:
                f.write(header + text)
            return path
        except OSError:
            continue
    return "(not written: no writable folder)"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
