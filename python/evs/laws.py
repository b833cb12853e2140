"""The choices of a stack's law besides its inversion (docs/stacks.md, "Laws"): where the
interaction matrix is evaluated (`INTERACTIONS`) and the adaptive gain (`AdaptiveGain`), as
ViSP's ``vpServo`` and ``vpAdaptiveGain`` offer them. Validated by the core
(``evs_core::stack::law``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from . import _core
from ._validate import as_float, check_keys
from .errors import InvalidParameterError

#: Where the law evaluates J: at the current features (the paper's eq. 15), at the goal pose
#: (a constant J*), or their mean ½ (J + J*) (ViSP's CURRENT / DESIRED / MEAN).
INTERACTIONS = ("current", "desired", "mean")

#: The stack laws: "evs" (the proportional law, eq. 16) and "barrier" (the proportional law
#: corrected as little as possible to keep every camera's view and every landmark's range).
STACK_LAWS = ("evs", "barrier")


@dataclass(frozen=True)
class AdaptiveGain:
    """The gain ``λ(‖e‖) = (λ₀ − λ∞) exp(−λ̇₀ ‖e‖ / (λ₀ − λ∞)) + λ∞`` (ViSP's
    ``vpAdaptiveGain``), used as ``K = λ(‖s − s*‖₂) I``: ``lambda_0`` at the goal,
    ``lambda_inf`` far from it, ``slope_0`` = −λ'(0). Needs ``lambda_0 >= lambda_inf > 0``
    (equal: a constant gain) and ``slope_0 > 0``, checked by the core.

    ``gain=evs.AdaptiveGain(lambda_0=4, lambda_inf=0.4, slope_0=30)`` on a `StackScenario`
    (or an `evs.Scenario`, which then runs as its stack). An adaptive gain is fixed per sweep:
    `evs.sweep` refuses gain rows for it, and its ``gain`` column is NaN.
    """

    lambda_0: float
    lambda_inf: float
    slope_0: float
    _core_gain: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("lambda_0", "lambda_inf", "slope_0"):
            object.__setattr__(self, name, as_float(f"gain.{name}", getattr(self, name)))
        gain = _core.AdaptiveGain(self.lambda_0, self.lambda_inf, self.slope_0)
        object.__setattr__(self, "_core_gain", gain)

    def __call__(self, error_norm: float) -> float:
        """λ at ‖e‖ = ``error_norm`` (≥ 0)."""
        return float(self._core_gain.value(as_float("error_norm", error_norm)))

    def __getstate__(self) -> dict[str, float]:
        return self.to_dict()

    def __setstate__(self, state: dict[str, float]) -> None:
        for k, v in state.items():
            object.__setattr__(self, k, v)
        self.__post_init__()

    def to_dict(self) -> dict[str, float]:
        return {"lambda_0": self.lambda_0, "lambda_inf": self.lambda_inf, "slope_0": self.slope_0}

    @classmethod
    def from_dict(cls, d: Any, where: str = "gain") -> AdaptiveGain:
        """From ``{"lambda_0": ..., "lambda_inf": ..., "slope_0": ...}`` (a TOML inline table)."""
        if isinstance(d, AdaptiveGain):
            return d
        if not isinstance(d, dict):
            raise InvalidParameterError(
                f"invalid {where} = {d!r}: must be a table of lambda_0, lambda_inf, slope_0"
            )
        keys = ["lambda_0", "lambda_inf", "slope_0"]
        check_keys(where, d, keys, " for an adaptive gain")
        missing = [k for k in keys if k not in d]
        if missing:
            names = ", ".join(f"{where}.{k}" for k in missing)
            raise InvalidParameterError(
                f"{names} missing: an adaptive gain needs lambda_0, lambda_inf and slope_0"
            )
        return cls(**d)


__all__ = ["INTERACTIONS", "STACK_LAWS", "AdaptiveGain"]
