"""summary.json and trials.csv as typed results: exact round trips, the older key, one-line errors."""

from __future__ import annotations

import copy
import json

import pytest

from edgeflow.control.config import ControlConfig
from edgeflow.control.results import ConditionSummary, EvalSummary, LoopSetting, TrialRecord
from edgeflow.control.trials import ConditionConfig, EvalConfig, summarize, write_outputs
from edgeflow.core.artifacts import read_json
from edgeflow.core.errors import DataError


def _records(outcomes: dict[str, list[bool]]) -> list[dict]:
    """Trial records in edgeflow.control.trials' format, interleaved."""
    out, order = [], 0
    for i in range(max(len(v) for v in outcomes.values())):
        for c, v in outcomes.items():
            out.append(
                {
                    "order": order,
                    "condition": c,
                    "trial": i,
                    "seed": 100_000 + i,
                    "success": v[i],
                    "steps": 400,
                    "stop_reason": "done",
                    "overruns": i % 2,
                    "worst_lateness_ms": 0.5 * i,
                    "achieved_rate_hz": 49.8,
                    "inferences": 40,
                    "inference_ms_p50": 20.0 + i,
                    "inference_ms_max": 30.0,
                    "late_chunks": 0,
                    "held_steps": i % 3,
                    "clamped_steps": 0,
                    "rate_limited_steps": 0,
                    "wall_s": 8.0,
                    "video": None,
                    "n_action_steps": 10,
                    "ensemble": False,
                    "duty_cycle": 0.1,
                    "outcome": "success" if v[i] else "dropped",
                    "max_reward": 4.0,
                    "final_lift_m": 0.0,
                }
            )
            order += 1
    return out


OUTCOMES = {"act_torch_fp32": [True, True, False, True], "engine_int8": [True, False, False, True]}


def _summary() -> tuple[EvalSummary, list[dict]]:
    cfg = EvalConfig(
        conditions={c: ConditionConfig(policy=f"p/{c}", trials=len(v)) for c, v in OUTCOMES.items()}
    )
    records = _records(OUTCOMES)
    from dataclasses import replace

    s = replace(
        summarize(records, cfg),
        schedule=[[r["condition"], r["trial"]] for r in records],
        control=LoopSetting(
            rate_hz=50.0, n_action_steps=None, temporal_ensemble_coeff=None, on_late="continue"
        ),
    )
    return s, records


def test_summary_json_round_trips_exactly_and_per_condition(tmp_path) -> None:
    s, records = _summary()
    write_outputs(tmp_path, records, s, ControlConfig())
    data = read_json(tmp_path / "summary.json")
    again = EvalSummary.from_json(copy.deepcopy(data))
    assert again == s and json.dumps(again.to_json(), sort_keys=True) == json.dumps(data, sort_keys=True)
    c = again.conditions["engine_int8"]
    assert (c.trials, c.successes, c.held_steps, c.n_action_steps) == (4, 2, 3, 10)
    assert c.extra["seeds"] == [100_000 + i for i in range(4)] and c.outcomes == {
        **c.outcomes,
        "success": 2,
        "dropped": 2,
    }
    assert ConditionSummary.from_json(read_json(tmp_path / "engine_int8" / "summary.json")) == c
    assert again.control is not None and again.control.rate_hz == 50.0


def test_trials_csv_rows_read_as_records(tmp_path) -> None:
    import csv

    s, records = _summary()
    write_outputs(tmp_path, records, s, ControlConfig())
    with open(tmp_path / "trials.csv", encoding="utf-8", newline="") as f:
        rows = [TrialRecord.from_row(r) for r in csv.DictReader(f)]
    assert [(r.condition, r.seed, r.success) for r in rows] == [
        (r["condition"], r["seed"], r["success"]) for r in records
    ]
    assert rows[0].extra["stop_reason"] == "done"
    assert TrialRecord.from_row({"seed": "nan", "success": "no"}).seed is None
    with pytest.raises(DataError, match="^t.csv: a trial without 'success'"):
        TrialRecord.from_row({"seed": "1"}, "t.csv")


def test_older_achieved_rate_key_is_read() -> None:
    data = _summary()[0].conditions["act_torch_fp32"].to_json()
    data["achieved_rate_hz"] = data.pop("achieved_rate_hz_mean")
    assert ConditionSummary.from_json(data).achieved_rate_hz_mean == 49.8


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("conditions"), "s.json: no 'conditions'"),
        (
            lambda d: d["conditions"]["engine_int8"].pop("successes"),
            "s.json: conditions.engine_int8: no 'successes'",
        ),
        (
            lambda d: d["conditions"]["engine_int8"].update(trials="4"),
            "s.json: conditions.engine_int8: 'trials' is str, not int",
        ),
        (lambda d: d["control"].pop("rate_hz"), "s.json: control: no 'rate_hz'"),
    ],
)
def test_bad_summary_json_is_one_line_naming_file_and_key(edit, message) -> None:
    data = _summary()[0].to_json()
    edit(data)
    with pytest.raises(DataError) as exc:
        EvalSummary.from_json(data, "s.json")
    assert message in str(exc.value) and "\n" not in str(exc.value)
