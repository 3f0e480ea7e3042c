"""Curves and samples the plots draw, read from the stages' small CSV/JSON outputs.

Each reader looks for the series by its columns (``step`` + a ``loss`` column; a latency column; one
CPU column per core), not by a fixed file name, and returns None when the stage wrote none: a plot
is then reported missing with the reason, never drawn from something else.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from edgeflow.report.sources import StageOutput, as_float, benchmark_result, lookup


def _floats(values: Iterable[Any]) -> np.ndarray:
    out = [as_float(v) for v in values]
    return np.asarray([np.nan if v is None else v for v in out], dtype=np.float64)


def _json_series(o: StageOutput, names: Iterable[str]) -> Any:
    for fname, data in o.json.items():
        for n in names:
            if fname.startswith(n):
                return data
    return None


def loss_curve(o: StageOutput) -> tuple[np.ndarray, np.ndarray] | None:
    """(steps, loss) of a training run: a CSV with a ``step`` column and a ``loss`` column."""
    for rows in o.csv.values():
        if not rows:
            continue
        cols = list(rows[0])
        loss_cols = [c for c in cols if c == "loss" or c.endswith("loss") or c.startswith("loss")]
        if "step" in cols and loss_cols:
            col = (
                "loss"
                if "loss" in loss_cols
                else ("train/loss" if "train/loss" in loss_cols else loss_cols[0])
            )
            steps, loss = _floats(r["step"] for r in rows), _floats(r[col] for r in rows)
            keep = np.isfinite(steps) & np.isfinite(loss)
            return steps[keep], loss[keep]
    data = _json_series(o, ("loss",))
    if isinstance(data, Mapping) and "step" in data and "loss" in data:
        return _floats(data["step"]), _floats(data["loss"])
    return None


def latency_samples(o: StageOutput) -> np.ndarray | None:
    """Per-call latencies (ms) of a benchmark: a CSV with a ``latency_ms`` column, or a JSON list
    (or ``{"latencies_ms": […]}``) in a file whose name starts with ``latenc``."""
    rep = benchmark_result(o)
    if rep is not None:  # benchmark.json: results.<engine>.latencies_ms = [[run 1], …]
        engines = [r for n, r in rep.results.items() if n != rep.baseline]
        if engines and engines[0].latencies_ms:
            x = _floats(v for run in engines[0].latencies_ms for v in run)
            return x[np.isfinite(x)]
    for rows in o.csv.values():
        if rows and "latency_ms" in rows[0]:
            x = _floats(r["latency_ms"] for r in rows)
            return x[np.isfinite(x)]
    data = _json_series(o, ("latenc",))
    if isinstance(data, Mapping):
        data = lookup(data, "latencies_ms", "latency_ms", "samples_ms")
    if isinstance(data, list) and data:
        if isinstance(data[0], list):  # one list per repeated run
            data = [v for run in data for v in run]
        x = _floats(data)
        return x[np.isfinite(x)]
    return None


def cpu_per_core(o: StageOutput) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    """(time_s, {core: percent}) of a camera bench: a CSV with a time column and one column per core
    (``cpu0``, ``cpu_0``, ``core0`` … or ``cpu0_pct``)."""
    import re

    core_re = re.compile(r"^(?:cpu|core)_?(\d+)(?:_pct)?$")
    for rows in o.csv.values():
        if not rows:
            continue
        cols = list(rows[0])
        cores = [c for c in cols if core_re.match(c)]
        tcol = next((c for c in ("t_s", "time_s", "elapsed_s", "t") if c in cols), None)
        if cores and tcol:
            t = _floats(r[tcol] for r in rows)
            if "run" in cols:  # several runs in one file: plot the first
                first = rows[0]["run"]
                idx = [i for i, r in enumerate(rows) if r["run"] == first]
                t = t[idx]
                return t - np.nanmin(t), {c: _floats(rows[i][c] for i in idx) for c in cores}
            return t - np.nanmin(t), {c: _floats(r[c] for r in rows) for c in cores}
    return None


def trial_records(o: StageOutput) -> list[dict[str, Any]]:
    """Per-trial records (``seed``, ``success``, optionally ``condition``) from a CSV or JSON list."""
    for rows in o.csv.values():
        if rows and "success" in rows[0]:
            return [dict(r, success=str(r["success"]).strip().lower() in ("1", "true", "yes")) for r in rows]
    for data in o.json.values():
        recs = data.get("trials") if isinstance(data, Mapping) else data
        if isinstance(recs, list) and recs and isinstance(recs[0], Mapping) and "success" in recs[0]:
            return [dict(r, success=bool(r["success"])) for r in recs]
    return []
