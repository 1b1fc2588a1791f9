"""Deprecated alias of :mod:`ppgeneric.sim.faults` (moved; this alias stays for one release)."""

import importlib as _importlib
import sys as _sys
import warnings as _warnings

_warnings.warn(
    "ppgeneric.sim.faults moved to ppgeneric.sim.faults; the old path goes in the next release",
    DeprecationWarning,
    stacklevel=2,
)
_sys.modules[__name__] = _importlib.import_module("ppgeneric.sim.faults")
