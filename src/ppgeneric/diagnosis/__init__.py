"""Fault diagnosis on the nominal model (spec section 10): the generalised-momentum residual diagnoser."""

from .residual import (  # noqa: F401
    TOTAL_LOSS_MODES,
    Diagnoser,
    DiagnoserGains,
    Estimate,
    OracleDiagnoser,
)

__all__ = [
    "DiagnoserGains",
    "Estimate",
    "Diagnoser",
    "TOTAL_LOSS_MODES",
    "OracleDiagnoser",
]
