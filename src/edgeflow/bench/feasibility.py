"""Control-loop feasibility of a measured latency distribution (pure numpy).

The policy runs at ``control_rate_hz``; one inference yields a chunk of which ``n_action_steps``
actions are executed before the next inference. Two execution models:

- ``blocking`` (LeRobot's ``select_action``): when the action queue is empty, the control step that
  needs it runs the inference itself, so that step's deadline (one period ``T``) is missed when the
  latency ``L > T``. One inference per ``n`` steps: the fraction of control steps missed is
  ``P(L > T) / n``; the worst overrun is ``max(L) - T``.
- ``pipelined`` (asynchronous inference): the next chunk is computed while the current one executes,
  so a chunk is late when ``L > n T``; each late chunk stalls ``ceil((L - n T) / T)`` steps.

Either way the inference duty cycle is ``mean(L) / (n T)`` (the share of wall time and of one
core-set spent inferring), and a point is sustainable when the duty cycle is ≤ 1 and the missed
fraction is ≤ ``max_miss_fraction``. Verdicts per (precision, ``n``): ``feasible`` when that
precision is sustainable; ``needs quantization`` when it is not but a lower precision that was
measured is; ``infeasible`` when no measured precision is.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np

Execution = Literal["blocking", "pipelined"]
EXECUTIONS: tuple[str, ...] = ("blocking", "pipelined")
# Lower index = higher precision; "needs quantization" means a later entry is sustainable.
PRECISION_ORDER: tuple[str, ...] = ("fp32", "fp16", "int8")
VERDICTS: tuple[str, ...] = ("feasible", "needs quantization", "infeasible")


def _latencies(latencies_ms: Sequence[float] | np.ndarray) -> np.ndarray:
    x = np.asarray(latencies_ms, dtype=np.float64)
    if x.ndim != 1 or x.size == 0 or not np.all(np.isfinite(x)) or np.any(x <= 0):
        raise ValueError("latencies_ms must be a non-empty 1-D array of finite values > 0")
    return x


def missed_fraction(x_ms: np.ndarray, period_ms: float, n_action_steps: int, execution: Execution) -> float:
    """Fraction of control steps whose deadline is missed (see the module docstring)."""
    if execution == "blocking":
        return float(np.mean(x_ms > period_ms)) / n_action_steps
    late_steps = np.ceil(np.maximum(0.0, x_ms - n_action_steps * period_ms) / period_ms)
    # Every chunk executes n steps, plus the stalled ones it caused.
    return float(late_steps.mean() / (n_action_steps + late_steps.mean()))


def max_sustainable_rate_hz(
    x_ms: np.ndarray, n_action_steps: int, execution: Execution, max_miss_fraction: float
) -> float:
    """The highest control rate at which the duty cycle is ≤ 1 and the missed fraction ≤ the bound.

    Searched exactly over the candidate periods at which a constraint changes (every sample, and
    every sample divided by ``n`` or by ``n + k``), so the answer is the supremum, not a grid value.
    """
    n = n_action_steps
    duty_bound_hz = 1000.0 * n / x_ms.mean()
    if execution == "blocking":
        # P(L > T) ≤ m n: T must be ≥ the (1 - m n) quantile; with m n ≥ 1 only the duty cycle binds.
        allowed = max_miss_fraction * n
        if allowed >= 1.0:
            return duty_bound_hz
        xs = np.sort(x_ms)
        # Smallest T with (#samples > T) / N ≤ allowed: T = xs[k-1], k = ceil(N (1 - allowed)).
        k = max(1, math.ceil(xs.size * (1.0 - allowed) - 1e-12))
        return min(duty_bound_hz, 1000.0 / xs[k - 1])
    # Pipelined: missed fraction is non-increasing in T; bisect on T between 0 and max(L)/n.
    lo, hi = 0.0, float(x_ms.max()) / n  # at hi nothing is late
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if mid > 0 and missed_fraction(x_ms, mid, n, "pipelined") <= max_miss_fraction:
            hi = mid
        else:
            lo = mid
    return min(duty_bound_hz, 1000.0 / hi)


def feasibility_point(
    latencies_ms: Sequence[float] | np.ndarray,
    *,
    control_rate_hz: float,
    n_action_steps: int,
    execution: Execution = "blocking",
    max_miss_fraction: float = 0.01,
) -> dict[str, float | bool]:
    """Duty cycle, missed fraction, worst overrun and highest sustainable rate of one (engine, n)."""
    if control_rate_hz <= 0 or n_action_steps < 1:
        raise ValueError("control_rate_hz must be > 0 and n_action_steps >= 1")
    if execution not in EXECUTIONS:
        raise ValueError(f"execution={execution!r} is not valid; valid: {', '.join(EXECUTIONS)}")
    x = _latencies(latencies_ms)
    period_ms = 1000.0 / control_rate_hz
    deadline_ms = period_ms if execution == "blocking" else n_action_steps * period_ms
    duty = float(x.mean() / (n_action_steps * period_ms))
    missed = missed_fraction(x, period_ms, n_action_steps, execution)
    return {
        "duty_cycle": duty,
        "missed_fraction": missed,
        "deadline_ms": deadline_ms,
        # Positive: how late the slowest inference was past its deadline; negative: its headroom.
        "worst_overrun_ms": float(x.max() - deadline_ms),
        "max_rate_hz": max_sustainable_rate_hz(x, n_action_steps, execution, max_miss_fraction),
        "sustainable": bool(duty <= 1.0 and missed <= max_miss_fraction),
    }


def feasibility_table(
    latencies_by_precision: Mapping[str, Sequence[float] | np.ndarray],
    *,
    control_rate_hz: float,
    n_action_steps_grid: Sequence[int],
    execution: Execution = "blocking",
    max_miss_fraction: float = 0.01,
) -> list[dict]:
    """One row per (precision, n_action_steps), with its verdict.

    Args:
        latencies_by_precision: precision name (``fp32``/``fp16``/``int8``) → measured latencies (ms).
        control_rate_hz: the control (and recording) rate.
        n_action_steps_grid: the n_action_steps values to assess.
        execution: ``blocking`` or ``pipelined`` (module docstring).
        max_miss_fraction: the tolerated fraction of missed control steps.
    """
    unknown = sorted(set(latencies_by_precision) - set(PRECISION_ORDER))
    if unknown:
        raise ValueError(f"unknown precision {unknown[0]!r}; valid: {', '.join(PRECISION_ORDER)}")
    rows = []
    for n in n_action_steps_grid:
        points = {
            p: feasibility_point(
                lat,
                control_rate_hz=control_rate_hz,
                n_action_steps=n,
                execution=execution,
                max_miss_fraction=max_miss_fraction,
            )
            for p, lat in latencies_by_precision.items()
        }
        for p in sorted(points, key=PRECISION_ORDER.index):
            pt = points[p]
            lower = [q for q in points if PRECISION_ORDER.index(q) > PRECISION_ORDER.index(p)]
            if pt["sustainable"]:
                verdict = "feasible"
            elif any(points[q]["sustainable"] for q in lower):
                verdict = "needs quantization"
            else:
                verdict = "infeasible"
            rows.append({"precision": p, "n_action_steps": int(n), **pt, "verdict": verdict})
    return rows


def temporal_ensembling_precisions(rows: Sequence[Mapping]) -> list[str]:
    """Precisions sustainable at n_action_steps = 1 (temporal ensembling needs an inference per step)."""
    return [r["precision"] for r in rows if r["n_action_steps"] == 1 and r["sustainable"]]


def markdown_table(rows: Sequence[Mapping], control_rate_hz: float, execution: str) -> str:
    """The feasibility table as Markdown."""
    lines = [
        f"Control rate {control_rate_hz:g} Hz (period {1000.0 / control_rate_hz:g} ms), execution: {execution}.",
        "",
        "| precision | n_action_steps | duty cycle | missed steps | worst overrun (ms) | max rate (Hz) | verdict |",
        "| --- | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['precision']} | {r['n_action_steps']} | {r['duty_cycle']:.3f} | {100 * r['missed_fraction']:.2f} % "
            f"| {r['worst_overrun_ms']:.1f} | {r['max_rate_hz']:.2f} | {r['verdict']} |"
        )
    te = temporal_ensembling_precisions(rows)
    lines += [
        "",
        "Temporal ensembling (n_action_steps = 1) is affordable with: "
        + (", ".join(te) if te else "no measured precision")
        + ".",
    ]
    return "\n".join(lines) + "\n"
