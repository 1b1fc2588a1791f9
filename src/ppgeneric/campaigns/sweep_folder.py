"""A sweep's output folder: where its case records and case files are, and reading them back.

Reading a folder runs nothing: the report (:mod:`ppgeneric.report.sweep`) formats what is here.

Output folder ``OUT/`` (everything is written inside it, atomically)::

    sweep.json            the sweep as expanded: every case id and its axis values
    cases/<id>.json       one finished case (a :class:`~.engine.CaseRecord`): status, error and
                          traceback, metrics, summary, assessments, the scenario, version, timings
    cases/<id>.toml       the same scenario as a file: ``ppgeneric run cases/<id>.toml`` reruns it alone
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

from ..storage import atomic_write_text
from .engine import RecordStore, is_case_id, urdf_of


def case_dir(out: Path) -> Path:
    return Path(out) / "cases"


def _rel_source(scenario: dict, base_dir: str, to_dir: Path) -> dict:
    """Return the scenario with a file robot's path made relative to ``to_dir`` (so the TOML runs from where it is)."""
    path, _ = urdf_of(scenario, base_dir)
    if path is None:
        return scenario
    s = copy.deepcopy(scenario)
    a, b = path.resolve(), to_dir.resolve()
    shared = os.path.commonpath([a, b]) != os.path.sep  # one tree (a repository): a relative path still works when moved
    s["robot"]["source"] = os.path.relpath(a, b) if shared else str(a)
    return s


def write_case_toml(path: Path, scenario: dict, base_dir: str, header: str = "") -> None:
    """Write the case's scenario as a TOML file that ``ppgeneric run`` reads."""
    from ..scenario.toml import dumps

    atomic_write_text(path, dumps(_rel_source(scenario, base_dir, path.parent), header))


def store_of(out: Path) -> RecordStore:
    """The case records of the sweep in ``out``."""
    return RecordStore(case_dir(out))


def read_case(path: Path) -> dict | None:
    """The record dict of ``cases/<id>.json`` (``None`` if absent, unreadable or not named by a case id)."""
    path = Path(path)
    return RecordStore(path.parent).read_dict(path.stem) if is_case_id(path.stem) else None


def finished_ids(out: Path, retry_failed: bool = False) -> dict[str, str]:
    """``{id: status}`` of the cases already finished in ``out`` (what a rerun skips)."""
    return store_of(out).finished(retry_failed)
