"""The stage frame (``edgeflow.stage``) at a real stage entry point, as ``dvc repro`` / ``dvc exp run``
start it: ``python -m edgeflow.<area>.stages.<stage>`` in a folder with dvc.yaml and params.yaml."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


def set_artifacts(root: Path, artifacts: str) -> None:
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["paths"]["artifacts"] = artifacts  # what `dvc exp run -S paths.artifacts=…` writes
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


def start_stage(root: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}  # the folder's own store
    return subprocess.run(
        [sys.executable, "-m", "edgeflow.data.stages.dataset"],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture
def root(tmp_path: Path) -> Path:
    shutil.copy2(REPO / "dvc.yaml", tmp_path / "dvc.yaml")
    (tmp_path / "artifacts" / "dataset").mkdir(parents=True)
    (tmp_path / "artifacts" / "dataset" / "split.json").write_text("{}")  # the previous output
    return tmp_path


@pytest.mark.parametrize("artifacts", ["elsewhere", "/tmp/edgeflow-out", "artifacts/dataset"])
def test_a_stage_refuses_paths_artifacts_outside_dvc_yaml_outs_before_any_write(root, artifacts):
    set_artifacts(root, artifacts)
    before = {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}
    proc = start_stage(root)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr[-2000:]
    assert f"paths.artifacts={artifacts.rstrip('/')!r}: dvc.yaml's outputs live under artifacts/" in lines[0]
    assert lines[0].endswith("valid: artifacts")
    # Nothing written: no other output folder, no MLflow store, the previous output as it was.
    after = {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}
    assert after == before and sorted(p.name for p in root.iterdir()) == [
        "artifacts",
        "dvc.yaml",
        "params.yaml",
    ]
    assert not Path("/tmp/edgeflow-out/dataset").exists()


@pytest.mark.parametrize("artifacts", ["./artifacts", "artifacts/", "artifacts/../artifacts"])
def test_a_stage_accepts_other_spellings_of_artifacts(root, artifacts):
    set_artifacts(root, artifacts)
    proc = start_stage(root)
    # It gets past the check to the stage's own work (here: its input, collect's dataset, is missing).
    assert "paths.artifacts" not in proc.stderr, proc.stderr[-2000:]
    assert "collect" in proc.stderr, proc.stderr[-2000:]
