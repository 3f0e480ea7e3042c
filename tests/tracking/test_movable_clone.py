"""A clone is movable and copyable: after `cp -a` (or `mv`) its stage runs write their MLflow
artifacts into its own mlartifacts/, never the original clone's (real MLflow, real SQLite store)."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

SCRIPT = """
import json, sys
from pathlib import Path
from edgeflow.tracking import stage_run
note = Path("note.txt")
note.write_text(sys.argv[1])
with stage_run("collect", experiment="movable", params={"a": 1}) as run:
    run.log_artifact(note)
    run.log_metrics({"x": 1.0})
print(json.dumps({"run_id": run.run_id}))
"""


def run_stage_in(clone: Path, text: str) -> str:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}  # the clone's own store
    env["GIT_PYTHON_REFRESH"] = "quiet"
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, text], cwd=clone, env=env, capture_output=True, text=True, timeout=180
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])["run_id"]


def uris(db: Path) -> list[str]:
    con = sqlite3.connect(db)
    try:
        rows = [r[0] for r in con.execute("SELECT artifact_location FROM experiments WHERE name='movable'")]
        return rows + [r[0] for r in con.execute("SELECT artifact_uri FROM runs")]
    finally:
        con.close()


def test_a_copied_clone_writes_its_run_artifacts_into_its_own_folder(tmp_path):
    a = tmp_path / "clone-a"
    a.mkdir()
    (a / "dvc.yaml").write_text("stages: {}\n")
    first = run_stage_in(a, "from a")
    b = tmp_path / "clone-b"
    shutil.copytree(a, b, symlinks=True)  # cp -a
    second = run_stage_in(b, "from b")
    assert (b / "mlartifacts").is_dir()
    in_a = {p.parent.parent.name for p in (a / "mlartifacts").rglob("note.txt")}
    in_b = {p.parent.parent.name for p in (b / "mlartifacts").rglob("note.txt")}
    assert second in in_b and second not in in_a, "the copy wrote into the original clone"
    assert in_a == {first}
    # Every location in b's store is b's; a's store is untouched.
    assert all(u.startswith((b / "mlartifacts").resolve().as_uri()) for u in uris(b / "mlflow.db"))
    assert all(u.startswith((a / "mlartifacts").resolve().as_uri()) for u in uris(a / "mlflow.db"))
    # A moved clone the same way.
    c = tmp_path / "moved"
    a.rename(c)
    third = run_stage_in(c, "from moved")
    assert {p.parent.parent.name for p in (c / "mlartifacts").rglob("note.txt")} == {first, third}
