"""Atomic writes: a file is either complete or absent, never half-written."""

from __future__ import annotations

import errno
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np


#: errno values of a full disk or quota: an expected error, reported with the file that could not be written
DISK_FULL = (errno.ENOSPC, errno.EDQUOT)

_replace = os.replace  # the atomic rename (a seam for tests that simulate a full disk)


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    A full disk (:data:`DISK_FULL`) raises ``OSError`` whose ``filename`` is ``path``
    (not the temporary file, and not ``None`` as a failed ``write`` leaves it).
    """
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; results are for everyone to read
        yield Path(tmp)
        _replace(tmp, path)
    except BaseException as e:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
        if isinstance(e, OSError) and e.errno in DISK_FULL and e.filename != str(path):
            raise OSError(e.errno, e.strerror or os.strerror(e.errno), str(path)) from e
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def to_jsonable(obj: Any) -> Any:
    """Plain-Python copy of ``obj``; non-finite floats become the strings "NaN", "Infinity", "-Infinity"."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        x = float(obj)
        if np.isnan(x):
            return "NaN"
        if np.isinf(x):
            return "Infinity" if x > 0 else "-Infinity"
        return x
    if isinstance(obj, Path):
        return str(obj)
    return obj


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    """Strict JSON (no bare NaN), written atomically."""
    atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n")


def atomic_savez(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """``arrays`` as an ``.npz`` archive (``numpy.load`` reads it), written atomically.

    Not compressed: a run's float series compress to about 70 % of their size (a 20 s two-link run: 5.4 MB
    instead of 7.9 MB), for 15 times the CPU (0.5 s instead of 0.03 s, a quarter of the run's simulation).
    """
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def load_timeseries(out_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of ``timeseries.npz`` in a results folder."""
    with np.load(Path(out_dir) / "timeseries.npz") as z:
        return {k: z[k] for k in z.files}
