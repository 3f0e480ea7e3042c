"""Artifacts shared across machines: a real DVC SSH remote (the dvc-ssh plugin) on the loopback sshd.

One clone runs collect → dataset and pushes; a teammate's fresh clone pulls and has every artifact,
so `dvc repro` runs nothing and `dvc status` is clean. The SSH box is reached the way a user's is:
a `Host` entry in ~/.ssh/config (here a throwaway HOME), key auth, host key checked against
known_hosts (asyncssh, under dvc-ssh, reads both).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from edgeflow.remote.testing import LoopbackSshd
from tests.conftest import run_cmd
from tests.data.test_pipeline import _smoke_project

pytestmark = [pytest.mark.slow, pytest.mark.sim, pytest.mark.sshd]

GIT_ENV = {
    "GIT_AUTHOR_NAME": "t",
    "GIT_AUTHOR_EMAIL": "t@t",
    "GIT_COMMITTER_NAME": "t",
    "GIT_COMMITTER_EMAIL": "t@t",
}


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_push_from_one_clone_pull_in_a_fresh_clone_then_repro_is_a_no_op(
    project: Path, tmp_path: Path, sshd: LoopbackSshd
):
    home = tmp_path / "home"
    (home / ".ssh").mkdir(parents=True)
    (home / ".ssh").chmod(0o700)
    # The user's ~/.ssh/config: alias, address, port, user, key and known_hosts of the box.
    (home / ".ssh" / "config").write_text(sshd.ssh_config.read_text())
    env = {**GIT_ENV, "HOME": str(home)}
    store = tmp_path / "box" / "dvc-store"  # a folder on the SSH box

    _smoke_project(project)
    run_cmd(["dvc", "remote", "add", "-d", "shared", f"ssh://{sshd.alias}{store}"], cwd=project, env=env)
    run_cmd(["git", "commit", "-qam", "shared DVC remote"], cwd=project, env=env)
    run_cmd(["dvc", "repro", "dataset"], cwd=project, env=env, timeout=900)
    run_cmd(["git", "add", "dvc.lock"], cwd=project, env=env)
    run_cmd(["git", "commit", "-qm", "collect + dataset"], cwd=project, env=env)
    pushed = run_cmd(["dvc", "push", "--with-deps", "dataset"], cwd=project, env=env, timeout=600)
    assert "pushed" in pushed.stdout, pushed.stdout
    assert any(store.rglob("*")), "nothing arrived on the box"

    clone = tmp_path / "teammate"
    run_cmd(["git", "clone", "-q", str(project), str(clone)], cwd=tmp_path, env=env)
    assert not (clone / "artifacts").exists()
    pulled = run_cmd(["dvc", "pull", "--with-deps", "dataset"], cwd=clone, env=env, timeout=600)
    assert "added" in pulled.stdout or "fetched" in pulled.stdout, pulled.stdout
    for out in ("collect", "dataset"):
        assert _tree_digest(clone / "artifacts" / out) == _tree_digest(project / "artifacts" / out), out

    repro = run_cmd(["dvc", "repro", "dataset"], cwd=clone, env=env, timeout=600)
    assert "Running stage" not in repro.stdout, repro.stdout
    assert "didn't change, skipping" in repro.stdout or "up to date" in repro.stdout, repro.stdout
    status = run_cmd(["dvc", "status", "dataset"], cwd=clone, env=env)
    assert "Data and pipelines are up to date" in status.stdout, status.stdout
    cloud = run_cmd(["dvc", "status", "--cloud", "--with-deps", "dataset"], cwd=clone, env=env)
    assert "Cache and remote 'shared' are in sync" in cloud.stdout, cloud.stdout


@pytest.mark.xfail(
    strict=True,
    reason="dvc-ssh 4.3.0 does not check host keys: sshfs 2026.8.0 passes known_hosts=None to asyncssh "
    "(sshfs/spec.py) and dvc-ssh has no option to change it; strict, so a fixed release turns this red",
)
def test_an_unknown_host_key_is_refused(project: Path, tmp_path: Path, sshd: LoopbackSshd):
    """dvc-ssh checks the box's host key: with an empty known_hosts the push fails, nothing lands."""
    home = tmp_path / "home"
    (home / ".ssh").mkdir(parents=True)
    empty = tmp_path / "empty_known_hosts"
    empty.write_text("")
    config = sshd.ssh_config.read_text().replace(str(sshd.known_hosts), str(empty))
    (home / ".ssh" / "config").write_text(config)
    env = {**GIT_ENV, "HOME": str(home)}
    store = tmp_path / "box" / "dvc-store"
    (project / "data.txt").write_text("x" * 1000)
    run_cmd(["dvc", "add", "data.txt"], cwd=project, env=env)
    run_cmd(["dvc", "remote", "add", "-d", "shared", f"ssh://{sshd.alias}{store}"], cwd=project, env=env)
    proc = run_cmd(["dvc", "push"], cwd=project, env=env, check=False, timeout=300)
    assert proc.returncode != 0
    assert "host key" in (proc.stdout + proc.stderr).lower(), proc.stdout + proc.stderr
    assert not store.exists() or not any(store.rglob("*"))
