"""A full disk during a stage's write: one line naming the file and how much to free, the previous
output kept, and the stage's MLflow run marked FAILED (a real ENOSPC on a small tmpfs, real MLflow)."""

from __future__ import annotations

import errno
import re
import subprocess
from pathlib import Path

import pytest

from edgeflow.core.errors import DiskFullError
from edgeflow.stage import run_stage


@pytest.fixture
def tiny_disk(tmp_path):
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    proc = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(path: Path) -> None:
    """Write until the disk is full, and leave it full (what a big video or checkpoint does)."""
    with open(path, "wb") as f:
        try:
            while True:
                f.write(b"\0" * (1 << 16))
                f.flush()
        except OSError as exc:
            assert exc.errno == errno.ENOSPC


def runs(mlflow_uri: str, stage: str) -> list:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(mlflow_uri)
    exp = client.get_experiment_by_name("disk-full")
    return client.search_runs([exp.experiment_id], f"tags.stage_item = '{stage}'") if exp else []


@pytest.mark.parametrize("where", ["body", "manifest"])
def test_a_full_disk_is_one_line_keeps_the_old_output_and_fails_the_mlflow_run(tiny_disk, mlflow_uri, where):
    out = tiny_disk / "artifacts" / "collect"
    stage = f"collect-{where}"

    def ok_body(cfg, ctx):
        (ctx.out_dir / "data.bin").write_bytes(b"old")

    run_stage(stage, {}, ok_body, out_dir=out, experiment="disk-full")
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def full_body(cfg, ctx):
        if where == "body":  # the stage's own write fails
            (ctx.out_dir / "big.bin").write_bytes(b"\0" * (8 << 20))
        else:  # the stage's writes fit exactly; the frame's metrics/manifest writes do not
            fill(ctx.out_dir / "big.bin")

    with pytest.raises(DiskFullError) as info:
        run_stage(stage, {}, full_body, out_dir=out, experiment="disk-full")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"no space left on {tiny_disk} while writing ")
    # How much to free: what the stage had staged when the 4 MB disk filled (about 4 MB), not "some space".
    if where == "body":  # the file as the user knows it, not the staging folder
        assert f" while writing {out / 'big.bin'} (" in msg, msg
    need = re.search(r"; free at least (\d+) MB and rerun", msg)
    assert need and 3 <= int(need.group(1)) <= 5, msg
    assert "the previous output is kept" in msg
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in out.parent.iterdir()) == ["collect"]  # no temporary folder left
    statuses = sorted(r.info.status for r in runs(mlflow_uri, stage))
    assert statuses == ["FAILED", "FINISHED"], statuses
