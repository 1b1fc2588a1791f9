"""What ppgeneric knows about each actuator fault mode, in one place.

Every module that must know a mode's meaning asks here: the plant's fault
model (:mod:`ppgeneric.sim.faults`), the scenario schema (one ``[[faults]]`` entry is
a :class:`FaultSpec`), the labelled ORACLE controller that is told the faults,
the feasibility oracle, the diagnosis evaluation, the plots (colours) and the
sweep files (default parameters). Adding a mode means adding one
:class:`FaultMode` here and its effect in :mod:`ppgeneric.sim.faults` (and, for a
lock, in the plant).

This is a description of the modes, not a fault schedule: controllers may
import it (they still never see the plant's schedule).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pydantic import field_validator, model_validator

from .fields import FiniteFloat, StrictModel


@dataclass(frozen=True)
class FaultMode:
    """One mode of paper Table I (plus ``jammed``).

    Attributes:
        name: the mode's name in scenario files.
        total_loss: no command reaches the joint (TLOE): the joint is *dead*.
        locks: the joint itself is held (a constraint in the plant, not a torque).
        colour: its colour in plots and animations.
        sweep_params: the parameters a sweep uses when its file names none.
        description: one line for documentation and errors.
    """

    name: str
    total_loss: bool
    locks: bool
    colour: str
    sweep_params: dict = field(default_factory=dict)
    description: str = ""


#: Every mode, in the order of its code (the recorded ``fault_mode`` series holds the index).
FAULT_MODES: dict[str, FaultMode] = {m.name: m for m in (
    FaultMode("normal", False, False, "#ffffff", {}, "no fault: tau = u"),
    FaultMode("bias", False, False, "#f5c542", {"value": 2.0}, "tau = u + value + amplitude sin(omega t) (PLOE)"),
    FaultMode("stuck", True, False, "#e05050", {}, "tau = value, or the command held at the start (TLOE)"),
    FaultMode("outage", True, False, "#808080", {}, "tau = 0 (TLOE)"),
    FaultMode("loe", False, False, "#f08a3c", {"effectiveness": 0.7}, "tau = effectiveness u (PLOE)"),
    FaultMode("jammed", True, True, "#7a3cc0", {}, "the joint is locked where it is (a seized gearbox; TLOE)"),
)}

MODES = tuple(FAULT_MODES)
MODE_CODE = {m: i for i, m in enumerate(MODES)}
#: modes in which no command reaches the joint (dead joints)
TOTAL_LOSS = tuple(m for m, f in FAULT_MODES.items() if f.total_loss)
#: modes that lock the joint itself (a constraint in the plant, not a torque)
LOCKING = tuple(m for m, f in FAULT_MODES.items() if f.locks)
#: dead joints that still move (passive: driven by the dynamics and a stuck torque)
PASSIVE = tuple(m for m, f in FAULT_MODES.items() if f.total_loss and not f.locks)
#: the modes a scenario may ask for
FAULT_KINDS = tuple(m for m in MODES if m != "normal")


def check_mode(v: str) -> str:
    """``v`` if it names a fault mode (``normal`` excluded), else a ValueError listing the valid ones."""
    if v not in FAULT_KINDS:
        raise ValueError(f"unknown fault mode {v!r}; valid: {', '.join(FAULT_KINDS)}")
    return v


class FaultSpec(StrictModel):
    """One fault as a scenario states it: a ``[[faults]]`` entry (joint by name, times [s], torques [N m])."""

    joint: str
    mode: str
    start: FiniteFloat
    end: FiniteFloat | None = None
    effectiveness: FiniteFloat = 1.0
    value: FiniteFloat | None = None
    amplitude: FiniteFloat = 0.0
    omega: FiniteFloat = 0.0

    @field_validator("mode")
    @classmethod
    def _mode(cls, v: str) -> str:
        return check_mode(v)

    @model_validator(mode="after")
    def _check(self):
        if self.start < 0:
            raise ValueError(f"fault start must be >= 0 s, got {self.start}")
        if self.end is not None and self.end <= self.start:
            raise ValueError(f"fault end ({self.end} s) must be after its start ({self.start} s)")
        if self.mode == "loe" and not 0 < self.effectiveness < 1:
            raise ValueError(f"loe effectiveness must be in (0, 1), got {self.effectiveness}")
        if self.mode == "bias" and self.value is None and self.amplitude == 0:
            raise ValueError("a bias fault needs 'value' or 'amplitude' [N m]")
        return self


__all__ = ["FAULT_KINDS", "FAULT_MODES", "LOCKING", "MODES", "MODE_CODE", "PASSIVE", "TOTAL_LOSS", "FaultMode", "FaultSpec",
           "check_mode"]
