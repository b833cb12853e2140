"""`evs.compare`: the same starts under several laws or stacks, side by side."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._schema import STATUSES
from ..errors import EvsError, InvalidParameterError
from ..realism import LAWS
from ..result import STATUS_COLORS, SweepResult
from ..samplers import check_seed
from ..scenario import Scenario
from ._common import (
    OUTCOMES,
    Account,
    AnyScenario,
    check_confidence,
    check_int,
    check_scenario,
    save_outputs,
    wilson,
)

if TYPE_CHECKING:
    import pyarrow
    from matplotlib.figure import Figure


@dataclass
class CompareResult:
    """The outcome of `evs.compare`: one `SweepResult` per variant, on the same starts.

    Attributes
    ----------
    results : dict of SweepResult
        Per variant, in the order given.
    confidence : float
        Level of the Wilson intervals of the table.
    config, timing : dict
    """

    results: dict[str, SweepResult]
    confidence: float = 0.95
    config: dict[str, Any] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)

    def rows(self) -> list[dict[str, Any]]:
        """The `table` as dicts."""
        out = []
        for name, res in self.results.items():
            conv = np.asarray(res.columns["converged"], dtype=bool)
            lo, hi = wilson(conv.sum(), len(res), self.confidence)
            t = res.columns["convergence_time"][conv]
            row: dict[str, Any] = {
                "variant": name,
                "n": len(res),
                "convergence_rate": float(conv.mean()),
                "convergence_rate_low": float(lo),
                "convergence_rate_high": float(hi),
            }
            counts = np.bincount(res.columns["status_code"], minlength=len(STATUSES))
            row.update({s: int(c) for s, c in zip(STATUSES, counts, strict=True)})
            row["median_convergence_time"] = float(np.median(t)) if len(t) else float("nan")
            for outcome in ("final_error", "peak_input", "path_length"):
                v = OUTCOMES[outcome](res)
                v = v[np.isfinite(v)]
                row[f"median_{outcome}"] = float(np.median(v)) if len(v) else float("nan")
            out.append(row)
        return out

    @property
    def table(self) -> pyarrow.Table:
        """One row per variant: ``variant``, ``n``, ``convergence_rate`` (``_low``, ``_high``:
        Wilson), the count of each status, ``median_convergence_time`` (of the converged
        runs), ``median_final_error`` (‖s − s*‖), ``median_peak_input`` and
        ``median_path_length``."""
        import pyarrow as pa

        rows = self.rows()
        return pa.table({k: [r[k] for r in rows] for k in rows[0]})

    def table_text(self) -> str:
        """The `table` as aligned text, for printing."""
        rows = self.rows()
        width = max(7, *(len(r["variant"]) for r in rows))
        head = (
            f"{'variant':<{width}} {'rate':>7} {'interval':>17} "
            + " ".join(f"{s[:13]:>13}" for s in STATUSES[1:])
            + f" {'median t (s)':>12} {'median |e|':>10}"
        )
        lines = [head]
        for r in rows:
            lines.append(
                f"{r['variant']:<{width}} {r['convergence_rate']:7.4f} "
                f"[{r['convergence_rate_low']:.4f}, {r['convergence_rate_high']:.4f}] "
                + " ".join(f"{r[s]:>13}" for s in STATUSES[1:])
                + f" {r['median_convergence_time']:12.3g} {r['median_final_error']:10.3g}"
            )
        return "\n".join(lines)

    def save(self, out: str | os.PathLike[str]) -> list[Path]:
        """Writes ``compare.parquet`` (`table`), ``compare.json`` (config, table, timing),
        ``compare.png`` (`plot`) and each variant's trajectories as ``VARIANT.parquet``."""
        meta = {"analysis": "compare", "config": self.config, "table": self.rows()}
        meta["timing"] = self.timing
        meta["scenarios"] = {k: r.scenario.to_dict() for k, r in self.results.items()}
        return save_outputs(out, "compare", self.table, meta, self.plot(), self.results)

    def plot(self) -> Figure:
        """Side by side: the share of each status per variant (with the interval of the
        convergence rate) and the distribution of the convergence time."""
        import matplotlib.pyplot as plt

        names = list(self.results)
        fig, (ax, ax_t) = plt.subplots(1, 2, figsize=(12, 4.8), layout="constrained")
        rows = self.rows()
        bottom = np.zeros(len(names))
        for s in STATUSES:
            share = np.array([r[s] / max(r["n"], 1) for r in rows])
            if share.any():
                ax.bar(names, share, bottom=bottom, color=STATUS_COLORS[s], label=s)
            bottom += share
        rate = np.array([r["convergence_rate"] for r in rows])
        err = np.array(
            [
                rate - [r["convergence_rate_low"] for r in rows],
                [r["convergence_rate_high"] for r in rows] - rate,
            ]
        )
        ax.errorbar(names, rate, yerr=np.maximum(err, 0), fmt="none", ecolor="k", capsize=6)
        ax.set(ylim=(0, 1.02), ylabel="share of the runs",
               title=f"Outcome on the same {rows[0]['n']} starts")  # fmt: skip
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=3, fontsize="small")
        data = [
            r.columns["convergence_time"][r.columns["converged"]] for r in self.results.values()
        ]
        if any(len(d) for d in data):
            ax_t.boxplot([d if len(d) else [np.nan] for d in data], tick_labels=names)
        ax_t.set(ylabel="convergence time (s), converged runs", title="Convergence time")
        ax_t.grid(True, axis="y", alpha=0.3)
        return fig


def compare(
    variants: Mapping[str, AnyScenario] | AnyScenario,
    initial_poses: Any = None,
    gains: Any = None,
    *,
    laws: Sequence[str] | None = None,
    n: int | None = None,
    confidence: float = 0.95,
    seed: int = 0,
    progress: bool = True,
    workers: int | None = None,
) -> CompareResult:
    """Runs the same starts (and gains, and noise streams) under several laws or stacks.

    Parameters
    ----------
    variants : mapping of str to Scenario or StackScenario, or one Scenario
        The loops to compare by name; or one `Scenario` with ``laws``.
    initial_poses, gains : sampler or array, optional
        As `evs.sweep`; drawn from the same ``seed`` for every variant.
    laws : sequence of str, optional
        With one Scenario: the laws to run it under (``"evs"``, ``"ibvs"``, ``"barrier"``).
    n : int, optional
        Trajectories (needed unless an input fixes it).
    confidence : float
        Level of the Wilson intervals.
    seed : int
        Fixes the starts, the gains and the noise of every variant alike.
    progress : bool
        tqdm bars of the sweeps.
    workers : int, optional
        Threads per sweep chunk.

    Returns
    -------
    CompareResult
        ``.table``, ``.table_text()``, ``.plot()``, ``.save(dir)``, ``.results``.

    Examples
    --------
    >>> import evs
    >>> from evs import samplers
    >>> c = evs.compare(evs.Scenario.paper(), samplers.Annulus(radius=(1, 6)),
    ...                 laws=["evs", "barrier"], n=64, progress=False)
    >>> [r["variant"] for r in c.rows()]
    ['evs', 'barrier']
    """
    if isinstance(variants, (Scenario,)) or not isinstance(variants, Mapping):
        sc = check_scenario(variants)
        if laws is None or isinstance(laws, str) or not len(laws):
            raise InvalidParameterError(
                "compare of one scenario needs laws = [...] (e.g. ['evs', 'ibvs', 'barrier'])"
            )
        if not isinstance(sc, Scenario):
            raise InvalidParameterError(
                "laws = [...] applies to an evs.Scenario; pass stacks as a mapping of variants"
            )
        for law in laws:
            if law not in LAWS:
                raise InvalidParameterError(
                    f"unknown law {law!r}: must be one of {', '.join(LAWS)}"
                )
        variants = {str(law): sc.replace(law=law) for law in laws}
    elif laws is not None:
        raise InvalidParameterError("laws = [...] applies to one scenario, not to variants")
    if not variants:
        raise InvalidParameterError("compare needs at least one variant")
    for name, sc in variants.items():
        if not isinstance(sc, (Scenario,)) and not hasattr(sc, "stack"):
            raise InvalidParameterError(
                f"invalid variant {name!r} = {sc!r}: must be an evs.Scenario or StackScenario"
            )
    conf = check_confidence(confidence)
    seed = check_seed(seed)
    if n is not None:
        n = check_int("n", n)
    account = Account()
    results = {}
    for name, sc in variants.items():
        try:
            results[str(name)] = account.sweep(
                sc, initial_poses, gains, n=n, seed=seed, progress=progress, workers=workers
            )
        except EvsError as exc:
            raise type(exc)(f"variant {name!r}: {exc}") from None
    fp = next(iter(results.values())).inputs
    config = {
        "variants": list(results),
        "n": len(next(iter(results.values()))),
        "seed": seed,
        "confidence": conf,
        "inputs": fp,
    }
    return CompareResult(results=results, confidence=conf, config=config, timing=account.report())


__all__ = ["CompareResult", "compare"]
