"""Curves and samples the plots draw, read from the stages' small CSV/JSON outputs.

Each reader looks for the series by its columns (``step`` + a ``loss`` column; one CPU column per
core), not by a fixed file name, or in the stage's typed result (a benchmark's latencies), and returns
None when the stage wrote none: a plot is then reported missing with the reason, never drawn from
something else.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from edgeflow.report.sources import StageOutput, as_float, benchmark_result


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
    """Per-call latencies (ms) of the engine a ``benchmark@<precision>`` output benchmarks, every
    repeat (``benchmark.json``'s ``results.engine_<precision>.latencies_ms``, picked by name: the run
    also times the fp32 comparison engine); None when the output has no benchmark.json."""
    rep = benchmark_result(o)
    if rep is None or not rep.engine.latencies_ms:
        return None
    x = _floats(v for run in rep.engine.latencies_ms for v in run)
    return x[np.isfinite(x)]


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
