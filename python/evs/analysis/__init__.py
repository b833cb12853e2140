"""The researcher's workbench (docs/analyses.md): basins of attraction (`basin`), global
sensitivity (`sensitivity`), gain design (`tune`) and law comparison (`compare`), each a few
`evs.sweep` batches, seeded and reproducible. SALib, Optuna and scipy are the ``analysis``
extra (``pip install 'evs[analysis]'``), imported when an analysis needs them."""

from __future__ import annotations

from ._common import OUTCOMES, wilson
from .basin import BasinResult, basin
from .compare import CompareResult, compare
from .sensitivity import SensitivityResult, sensitivity
from .tune import GAINS, OBJECTIVES, TuneResult, default_starts, tune

__all__ = [
    "GAINS",
    "OBJECTIVES",
    "OUTCOMES",
    "BasinResult",
    "CompareResult",
    "SensitivityResult",
    "TuneResult",
    "basin",
    "compare",
    "default_starts",
    "sensitivity",
    "tune",
    "wilson",
]
