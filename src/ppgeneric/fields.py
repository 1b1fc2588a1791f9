"""The strict base model and number types of every input file (scenario, study, sweep).

Every section of a file derives from :class:`StrictModel`: unknown keys are
refused, and no float field anywhere in it (lists and tables included) accepts
NaN or +-inf. The ``Annotated`` types below add *strict* numbers: a float field
takes an integer or a float, never a string (``"1.5"``) or a boolean; an
integer field takes only an integer. Ranges are checked by the bounded types
or by a section's own validator, whose message names the unit.

Also the size caps (:data:`MAX_CONTROL_SAMPLES`, ...), so that a file cannot
ask for a run that exhausts memory or never ends. They are documented in
``docs/input.md`` and quoted in every message that refuses a size.

This module imports nothing from ppgeneric: any module can build on it
(the study and sweep files use it too).
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

#: Control samples of one run, ``horizon x control_rate`` (memory: every signal is recorded per sample).
MAX_CONTROL_SAMPLES = 1_000_000
#: Plant integration steps of one run, ``horizon x control_rate x substeps`` (time).
MAX_PLANT_STEPS = 10_000_000
#: Plant steps per control period.
MAX_SUBSTEPS = 1_000
#: Fault events of one run: listed faults plus the expected number of intermittent onsets
#: ``rate x (horizon - start_after)`` of every ``[[intermittent_faults]]`` table.
MAX_FAULT_EVENTS = 10_000
#: Centres of one RBF network (``r1``, ``r2``): each costs ``n`` multiply-adds per step and per weight set.
MAX_RBF_CENTRES = 1_000
#: Measurement delay [control periods] (a buffer of this many samples is kept).
MAX_DELAY_STEPS = 100_000
#: Largest magnitude of a joint position given in a file [rad or m] (positions beyond it are not a robot's).
MAX_JOINT_POSITION = 1_000.0
#: Cases of one campaign (a sweep's grid x samples, a study's runs) at most.
MAX_CAMPAIGN_CASES = 100_000


class StrictModel(BaseModel):
    """Base of every section of every input file: unknown keys refused, no NaN or inf in any float."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


#: A finite float (an int is accepted and converted; a string or a bool is not).
FiniteFloat = Annotated[float, Field(strict=True, allow_inf_nan=False)]
#: A finite float > 0.
PositiveFloat = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]
#: A finite float >= 0.
NonNegativeFloat = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]
#: An integer (not a bool, not a float).
StrictInt = Annotated[int, Field(strict=True)]
#: An integer >= 0 (seeds, counts).
NonNegativeInt = Annotated[int, Field(strict=True, ge=0)]
#: A list of finite floats.
FloatList = list[FiniteFloat]
#: One finite float for every joint, or one per joint.
FloatOrList = FiniteFloat | list[FiniteFloat]

__all__ = [
    "FiniteFloat",
    "FloatList",
    "FloatOrList",
    "MAX_CONTROL_SAMPLES",
    "MAX_DELAY_STEPS",
    "MAX_FAULT_EVENTS",
    "MAX_JOINT_POSITION",
    "MAX_PLANT_STEPS",
    "MAX_RBF_CENTRES",
    "MAX_SUBSTEPS",
    "NonNegativeFloat",
    "MAX_CAMPAIGN_CASES",
    "NonNegativeInt",
    "PositiveFloat",
    "StrictInt",
    "StrictModel",
]
