"""Pure math of the bench package on inputs whose answers are known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edgeflow.core.errors import DataError
from edgeflow.measure.feasibility import (
    feasibility_point,
    feasibility_table,
    markdown_table,
    temporal_ensembling_precisions,
)
from edgeflow.measure.fidelity import deviation_report
from edgeflow.measure.stats import interval95, latency_summary, ratio_interval95


def test_deviation_is_normalized_per_dimension_by_the_dataset_range():
    ref = np.zeros((2, 3, 2), dtype=np.float32)
    cand = ref.copy()
    cand[0, 1, 0] = 0.5  # dim 0, range 10 → 5 %
    cand[1, 2, 1] = -0.5  # dim 1, range 1 → 50 %
    rep = deviation_report(ref, cand, action_min=[-5.0, 0.0], action_max=[5.0, 1.0])
    assert rep["max_abs_diff"] == pytest.approx(0.5)
    assert rep["mean_abs_diff"] == pytest.approx(1.0 / 12)
    assert rep["per_dim_max_pct"] == pytest.approx([5.0, 50.0])
    assert rep["per_dim_mean_pct"] == pytest.approx([5.0 / 6, 50.0 / 6])
    assert rep["avg_dim_max_pct"] == pytest.approx(27.5)
    assert rep["worst_dim"] == 1 and rep["worst_dim_max_pct"] == pytest.approx(50.0)
    assert rep["output_shape"] == [3, 2] and rep["frames"] == 2


def test_deviation_guards_shape_nan_and_constant_dims():
    ref = np.zeros((1, 2, 2))
    with pytest.raises(DataError, match="differs from the reference"):
        deviation_report(ref, np.zeros((1, 3, 2)), [0, 0], [1, 1])
    with pytest.raises(DataError, match="NaN"):
        deviation_report(ref, np.full((1, 2, 2), np.nan), [0, 0], [1, 1])
    rep = deviation_report(ref, np.full((1, 2, 2), 0.1), [0, 2.0], [1, 2.0])  # dim 1 constant
    assert rep["constant_dims"] == [1] and rep["per_dim_max_pct"] == pytest.approx([10.0, 10.0])


def test_latency_summary_percentiles_and_throughput():
    s = latency_summary(np.arange(1, 101, dtype=float))
    assert s["p50_ms"] == pytest.approx(50.5) and s["p99_ms"] == pytest.approx(99.01)
    assert s["max_ms"] == 100 and s["mean_ms"] == pytest.approx(50.5)
    assert s["throughput_per_s"] == pytest.approx(1000 / 50.5)
    with pytest.raises(ValueError):
        latency_summary([])


def test_interval95_uses_student_t_and_single_run_has_none():
    iv = interval95([10.0, 12.0, 14.0])  # mean 12, sd 2, t(2)=4.303
    assert iv["mean"] == 12 and iv["half_width"] == pytest.approx(4.303 * 2 / math.sqrt(3))
    assert iv["lo"] < 12 < iv["hi"]
    one = interval95([5.0])
    assert one["runs"] == 1 and math.isnan(one["half_width"])
    r = ratio_interval95([100.0, 200.0], [50.0, 100.0])  # load doubled both: the paired ratio is exact
    assert r["mean"] == 2.0 and r["half_width"] == 0.0


def test_blocking_feasibility_counts_ticks_stalled_past_the_budget():
    # 10 Hz, budget 0.7 of a period: deadline 70 ms. 50 ms: in time; 150 ms: 80 ms late → 1 tick;
    # 300 ms: 230 ms late → 3 ticks. Per 100 inferences of n = 1: 4 stalled ticks over 104 steps.
    lat = np.array([50.0] * 98 + [150.0, 300.0])
    pt = feasibility_point(
        lat,
        control_rate_hz=10,
        n_action_steps=1,
        execution="blocking",
        max_miss_fraction=0.01,
        budget_fraction=0.7,
    )
    assert pt["deadline_ms"] == pytest.approx(70.0) and pt["late_inference_fraction"] == pytest.approx(0.02)
    assert pt["missed_fraction"] == pytest.approx(0.04 / 1.04) and not pt["sustainable"]
    assert pt["worst_overrun_ms"] == pytest.approx(230.0)
    assert pt["duty_cycle"] == pytest.approx(lat.mean() / 100)
    # n = 10: 0.04 stalled ticks per 10 steps → 0.4 %: sustainable.
    pt10 = feasibility_point(
        lat,
        control_rate_hz=10,
        n_action_steps=10,
        execution="blocking",
        max_miss_fraction=0.01,
        budget_fraction=0.7,
    )
    assert pt10["missed_fraction"] == pytest.approx(0.04 / 10.04) and pt10["sustainable"]
    # Highest rate at n = 1 with ≤ 1 % missed: once 150 ms fits in 0.7 T (T = 214 ms) only the
    # 300 ms inference is late, by less than a period: 1 stalled tick in 101 steps (0.99 %); any
    # faster and the 150 ms one stalls a tick too (2 in 102).
    assert pt["max_rate_hz"] == pytest.approx(0.7 * 1000 / 150, rel=1e-6)


def test_pipelined_feasibility_counts_stalled_steps():
    lat = np.array([250.0, 250.0, 50.0, 50.0])  # n=2, T=100: deadline 200; two chunks stall 1 step each
    pt = feasibility_point(
        lat, control_rate_hz=10, n_action_steps=2, execution="pipelined", max_miss_fraction=0.0
    )
    assert pt["missed_fraction"] == pytest.approx(0.5 / 2.5)
    assert pt["worst_overrun_ms"] == pytest.approx(50.0) and not pt["sustainable"]
    # No stall once n T ≥ 250 ms: 8 Hz.
    assert pt["max_rate_hz"] == pytest.approx(8.0, rel=1e-6)


def test_verdicts_feasible_needs_quantization_infeasible():
    rng = np.random.default_rng(0)
    lat = {
        "fp32": rng.uniform(700, 800, 200),
        "fp16": rng.uniform(650, 750, 200),
        "int8": rng.uniform(60, 90, 200),
    }
    rows = feasibility_table(lat, control_rate_hz=10, n_action_steps_grid=[1, 10], execution="pipelined")
    blocking = feasibility_table(lat, control_rate_hz=10, n_action_steps_grid=[1], budget_fraction=0.7)
    # Blocking at n = 1: int8's 60-90 ms overruns a 70 ms budget by up to a tick now and then.
    assert {r["precision"]: r["verdict"] for r in blocking}["int8"] == "infeasible"
    by = {(r["precision"], r["n_action_steps"]): r["verdict"] for r in rows}
    assert by[("fp32", 1)] == "needs quantization" and by[("fp16", 1)] == "needs quantization"
    assert by[("int8", 1)] == "feasible"
    assert by[("fp32", 10)] == "feasible"
    assert temporal_ensembling_precisions(rows) == ["int8"]
    slow = feasibility_table({"fp32": [900.0], "int8": [500.0]}, control_rate_hz=10, n_action_steps_grid=[1])
    assert [r["verdict"] for r in slow] == ["infeasible", "infeasible"]
    md = markdown_table(rows, 10, "pipelined")
    assert "| int8 | 1 |" in md and "affordable with: int8" in md
    with pytest.raises(ValueError, match="unknown precision"):
        feasibility_table({"int4": [1.0]}, control_rate_hz=10, n_action_steps_grid=[1])
