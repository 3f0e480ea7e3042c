"""A clone is movable and copyable: after `cp -a` (or `mv`, or `git clone`) its stage runs write their
MLflow artifacts into its own mlartifacts/, and its readers (`edgeflow model list/fetch`, the report,
`make ui`) read from there, never the original clone's (real MLflow, real SQLite store)."""

from __future__ import annotations

import hashlib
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


REGISTER = """
import shutil, sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from tests.tracking.test_models import _engine_folder
from edgeflow.stage import run_stage
from edgeflow.tracking.models import register_engine
import mlflow
src = _engine_folder(Path("built"))
folder = Path("artifacts/build-engine/int8")
run_stage("build-engine@int8", {}, lambda cfg, ctx: [shutil.copy2(p, ctx.out_dir / p.name) for p in src.iterdir()],
          out_dir=folder, experiment="movable")
exp_id = mlflow.MlflowClient().get_experiment_by_name("movable").experiment_id
register_engine(folder, registered_name="eng", alias="recommended", tags={}, run_id=None, experiment_id=exp_id)
"""

REPO = Path(__file__).resolve().parents[2]


def own_store_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}  # the clone's own store
    env["GIT_PYTHON_REFRESH"] = "quiet"
    env["PATH"] = f"{Path(sys.executable).parent}:{env.get('PATH', '')}"
    return env


def tree_digest(folder: Path) -> dict[str, str]:
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def locations(db: Path) -> list[str]:
    """Every location the store holds: experiments (Default included), runs, logged models, model versions."""
    con = sqlite3.connect(db)
    try:
        return [
            loc
            for q in (
                "SELECT artifact_location FROM experiments",
                "SELECT artifact_uri FROM runs",
                "SELECT artifact_location FROM logged_models",
                "SELECT source FROM model_versions",
                "SELECT storage_location FROM model_versions",
            )
            for (loc,) in con.execute(q)
        ]
    finally:
        con.close()


def test_a_copied_clone_fetches_its_registered_engine_from_its_own_folder(tmp_path):
    a = tmp_path / "clone-a"
    a.mkdir()
    (a / "dvc.yaml").write_text("stages: {}\n")
    env = own_store_env()
    proc = subprocess.run(
        [sys.executable, "-c", REGISTER, str(REPO)],
        cwd=a,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    before = tree_digest(a)
    b = tmp_path / "clone-b"
    shutil.copytree(a, b, symlinks=True)  # cp -a
    gone = tmp_path / "original-elsewhere"
    a.rename(gone)  # nothing in b may still point at a: reading a's files would fail now
    try:
        printed = []
        for args in (
            ["edgeflow", "model", "fetch", "models:/eng@recommended", "--cache-dir", str(b / "cache")],
            ["edgeflow", "model", "list"],
        ):
            proc = subprocess.run(args, cwd=b, env=env, capture_output=True, text=True, timeout=300)
            assert proc.returncode == 0, proc.stderr[-3000:]
            printed.append(proc.stdout)
        # fetch prints the cached folder: <cache>/<store and digest key>/<name>/<version>
        got = Path(printed[0].strip().splitlines()[-1])
        assert got.parent.parent.parent == b / "cache" and got.parts[-2:] == ("eng", "1")
        assert (got / "model.onnx").read_bytes() == (b / "built" / "model.onnx").read_bytes()
        # Every location in b's store is under b: the Default experiment's plain mlruns path and the
        # model version's source and storage location included (models:/m-… names no folder).
        locs = locations(b / "mlflow.db")
        assert len(locs) >= 6
        bad = [u for u in locs if not u.startswith(("models:/", str(b.resolve()), b.resolve().as_uri()))]
        assert not bad, bad
    finally:
        gone.rename(a)
    assert tree_digest(a) == before, "the copy changed the original clone's folder"
    assert all(str(b.resolve()) not in u and "clone-b" not in u for u in locations(a / "mlflow.db"))


def test_a_git_clone_writes_its_runs_into_its_own_folder(tmp_path):
    a = tmp_path / "repo-a"
    a.mkdir()
    (a / "dvc.yaml").write_text("stages: {}\n")
    (a / ".gitignore").write_text("mlflow.db\nmlartifacts/\nnote.txt\n")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q", "-b", "main"], cwd=a, check=True)
    subprocess.run([*git, "add", "-A"], cwd=a, check=True)
    subprocess.run([*git, "commit", "-q", "-m", "init"], cwd=a, check=True)
    first = run_stage_in(a, "from a")
    before = tree_digest(a / "mlartifacts")
    b = tmp_path / "repo-b"
    subprocess.run(["git", "clone", "-q", str(a), str(b)], check=True)
    second = run_stage_in(b, "from b")
    assert {p.parent.parent.name for p in (b / "mlartifacts").rglob("note.txt")} == {second}
    assert tree_digest(a / "mlartifacts") == before and first


def test_a_clone_under_a_folder_named_mlruns_or_mlartifacts_keeps_its_store(tmp_path):
    """The old clone is read from the end of a location (``<clone>/mlartifacts``): a clone under a folder
    itself named ``mlruns`` is not taken for a clone at that folder's parent, moved on every command."""
    from edgeflow.tracking.run import relocate_store

    a = tmp_path / "mlruns" / "proj"
    a.mkdir(parents=True)
    (a / "dvc.yaml").write_text("stages: {}\n")
    first = run_stage_in(a, "one")
    before = locations(a / "mlflow.db")
    second = run_stage_in(a, "two")
    assert relocate_store(a / "mlflow.db", a) == 0
    after = locations(a / "mlflow.db")
    assert after[: len(before)] == before, "a command moved the clone's own store"
    assert all(u.startswith((str(a.resolve()), a.resolve().as_uri())) for u in after), after
    assert {p.parent.parent.name for p in (a / "mlartifacts").rglob("note.txt")} == {first, second}
    # Copied under a folder named mlartifacts: its store follows it once, then stays.
    b = tmp_path / "mlartifacts" / "copy"
    b.parent.mkdir()
    shutil.copytree(a, b, symlinks=True)
    third = run_stage_in(b, "three")
    assert relocate_store(b / "mlflow.db", b) == 0
    locs = locations(b / "mlflow.db")
    assert all(u.startswith((str(b.resolve()), b.resolve().as_uri())) for u in locs), locs
    assert third in {p.parent.parent.name for p in (b / "mlartifacts").rglob("note.txt")}
