"""The report's dvc.yaml block: small-file deps only, each produced by a stage this dvc.yaml defines
(a dep no stage produces makes `dvc repro` fail), and every consumed stage present is depended on."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import yaml

from edgeflow.report.sources import EXPECTED

REPO = Path(__file__).resolve().parents[2]


def _outs() -> tuple[dict, dict[str, list[str]]]:
    """(report stage, stage name → its outs with params and matrix items substituted)."""
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text(encoding="utf-8"))
    params = yaml.safe_load((REPO / "params.yaml").read_text(encoding="utf-8"))
    art = params["paths"]["artifacts"]
    outs: dict[str, list[str]] = {}
    for name, st in dvc["stages"].items():
        if name == "report":
            continue
        matrix = st.get("matrix") or {}
        combos = [dict(zip(matrix, vals, strict=True)) for vals in itertools.product(*matrix.values())] or [
            {}
        ]
        for combo in combos:
            for o in st.get("outs", []):
                path = next(iter(o)) if isinstance(o, dict) else o
                path = path.replace("${paths.artifacts}", art)
                path = re.sub(r"\$\{item\.(\w+)\}", lambda m, c=combo: str(c[m.group(1)]), path)
                outs.setdefault(name, []).append(path)
    return dvc["stages"]["report"], outs


def test_report_deps_are_small_files_that_a_stage_produces() -> None:
    report, outs = _outs()
    art = yaml.safe_load((REPO / "params.yaml").read_text(encoding="utf-8"))["paths"]["artifacts"]
    data_deps = [
        d.replace("${paths.artifacts}", art) for d in report["deps"] if d.startswith("${paths.artifacts}")
    ]
    assert data_deps, "report depends on no stage output"
    all_outs = [o for os_ in outs.values() for o in os_]
    for dep in data_deps:
        assert dep.endswith("/manifest.json"), f"{dep}: the report depends on each output's manifest only"
        assert any(dep.startswith(o.rstrip("/") + "/") for o in all_outs), (
            f"{dep}: no stage in dvc.yaml produces it"
        )
    assert report["params"] == ["base", "paths", "report"]
    assert report["outs"] == ["${paths.artifacts}/report"]


def test_every_consumed_stage_in_dvc_yaml_is_a_dep() -> None:
    report, outs = _outs()
    deps = {d.replace("${paths.artifacts}", "artifacts") for d in report["deps"]}
    for stage, stage_outs in outs.items():
        if stage not in EXPECTED or stage == "fidelity-golden":
            continue
        for o in stage_outs:
            assert any(d.startswith(o + "/") for d in deps), f"report reads {o} but does not depend on it"
