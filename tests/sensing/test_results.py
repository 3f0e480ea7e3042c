"""runs.json as a typed result: an exact round trip, the older metrics-only layout, one-line errors."""

from __future__ import annotations

import copy
import json

import pytest

from edgeflow.core.errors import DataError
from edgeflow.sensing.bench import across_runs
from edgeflow.sensing.results import CameraBenchResult

RUNS = [
    {
        "frames_attempted": 100.0,
        "drop_rate_pct": 0.0,
        "handoff_ms.p95": 0.06,
        "cpu_single_core_pct.peak": 80.0,
    },
    {
        "frames_attempted": 100.0,
        "drop_rate_pct": 1.0,
        "handoff_ms.p95": 0.07,
        "cpu_single_core_pct.peak": 90.0,
    },
]


def _runs_json() -> dict:
    """runs.json as the camera-bench stage writes it."""
    return {
        "backend": "legacy",
        "setup": {
            "backend": "legacy",
            "cameras": 3,
            "fps": 10,
            "runs": 2,
            "load_avg_at_end": [1.0, 1.0, 1.0],
        },
        "runs": RUNS,
        "summary": across_runs(RUNS),
    }


def _nested(flat: dict) -> dict:
    """The summary as metrics.json nests it (``handoff_ms.p95`` → ``handoff_ms: {p95: …}``)."""
    out: dict = {}
    for key, stat in flat.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = stat
    return out


def test_runs_json_round_trips_exactly() -> None:
    data = _runs_json()
    res = CameraBenchResult.from_json(copy.deepcopy(data))
    assert json.dumps(res.to_json(), sort_keys=True) == json.dumps(data, sort_keys=True)
    st = res.stat("cpu_single_core_pct.peak")
    assert (
        st is not None
        and st["mean"] == 85.0
        and res.stat("runs") == {"mean": 2.0, "std": 0.0, "min": 2.0, "max": 2.0}
    )


def test_an_older_run_reads_from_its_nested_metrics() -> None:
    summary = across_runs(RUNS)
    old = CameraBenchResult.from_metrics({"camera_bench": _nested(summary)})
    assert dict(old.summary) == summary and old.runs is None and old.setup is None
    with pytest.raises(ValueError):
        old.to_json()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("summary"), "r.json: no 'summary'"),
        (
            lambda d: d["summary"].update(drop_rate_pct=1.0),
            "r.json: 'summary.drop_rate_pct' is not an object",
        ),
        (lambda d: d.update(runs=[1.0]), "r.json: 'runs' must be one object of metrics per run"),
        (lambda d: d.pop("backend"), "r.json: no 'backend'"),
    ],
)
def test_bad_runs_json_is_one_line_naming_file_and_key(edit, message) -> None:
    data = _runs_json()
    edit(data)
    with pytest.raises(DataError) as exc:
        CameraBenchResult.from_json(data, "r.json")
    assert message in str(exc.value) and "\n" not in str(exc.value)
