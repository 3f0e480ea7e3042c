"""The tidy CSV series the report stage writes for ``dvc plots``: the curves the report draws, from the
same rows its tables use (:mod:`edgeflow.report.sections`) and the samples :mod:`edgeflow.report.series`
reads.
"""

from __future__ import annotations

import csv
from typing import Any

import numpy as np

from edgeflow.core.stats import two_sided_z, wilson_interval
from edgeflow.report.sections.feasibility import feasibility
from edgeflow.report.sections.fidelity import fidelity_rows
from edgeflow.report.sections.trials import conditions
from edgeflow.report.series import latency_samples

CDF_POINTS = 200


def plot_series(outs: Any, alpha: float = 0.05) -> dict[str, list[dict[str, Any]]]:
    """CSV rows (file name → rows) of the curves the report draws, for ``dvc plots diff``.

    ``duty_cycle.csv`` (n_action_steps × precision), ``latency_cdf_<engine>.csv`` (at most
    :data:`CDF_POINTS` quantiles), ``success.csv`` (condition, rate, Wilson bounds) and
    ``deviation.csv`` (action dimension × engine, max % of range). Loss curves are the training
    stage's own ``loss.csv`` and are not copied.
    """
    out: dict[str, list[dict[str, Any]]] = {}
    _, feas = feasibility(outs)
    if feas is not None and feas.rows:
        by_n: dict[int, dict[str, Any]] = {}
        for r in feas.rows:
            by_n.setdefault(r.n_action_steps, {"n_action_steps": r.n_action_steps})[r.precision] = round(
                float(r.duty_cycle), 6
            )
        out["duty_cycle.csv"] = [by_n[n] for n in sorted(by_n)]
    for name, o in outs.items("benchmark").items():
        x = latency_samples(o)
        if x is not None and x.size:
            q = np.linspace(0.0, 1.0, min(CDF_POINTS, x.size))
            out[f"latency_cdf_{name}.csv"] = [
                {"latency_ms": round(float(v), 4), "fraction": round(float(f), 4)}
                for v, f in zip(np.quantile(x, q), q, strict=True)
            ]
    succ = []
    for name, c in conditions(outs).items():
        if c.trials:
            lo, hi = wilson_interval(c.successes or 0, c.trials, two_sided_z(alpha))
            succ.append(
                {
                    "condition": name,
                    "success_pct": round(100 * (c.rate or 0.0), 2),
                    "wilson_lo_pct": round(100 * lo, 2),
                    "wilson_hi_pct": round(100 * hi, 2),
                    "trials": c.trials,
                }
            )
    if succ:
        out["success.csv"] = succ
    fid = {n: r.per_dim_max_pct for n, (_, r) in fidelity_rows(outs).items() if r.per_dim_max_pct is not None}
    if fid:
        dims = max(len(v) for v in fid.values())
        out["deviation.csv"] = [
            {"dim": d, **{n: round(float(v[d]), 6) for n, v in fid.items() if d < len(v)}}
            for d in range(dims)
        ]
    return out


def write_csv(path: Any, rows: list[dict[str, Any]]) -> None:
    """Rows (dicts) as CSV with the union of their keys as header, in first-seen order."""
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    with open(path, "w", encoding="utf-8", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
