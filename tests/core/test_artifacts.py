"""Atomic stage outputs: all or nothing, with a verifiable manifest."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import pytest

from edgeflow.core.artifacts import read_json, sha256_file, stage_output, verify_manifest


def test_success_renames_into_place_with_manifest(tmp_path):
    src = tmp_path / "input.txt"
    src.write_text("data")
    out = tmp_path / "artifacts" / "collect"
    with stage_output(out, stage="collect", inputs={"src": src}, params={"a": 1}) as tmp:
        assert tmp != out and not out.exists()
        (tmp / "sub").mkdir()
        (tmp / "sub" / "x.bin").write_bytes(b"\x00\x01")
    manifest = read_json(out / "manifest.json")
    assert manifest["stage"] == "collect"
    assert manifest["files"] == {"sub/x.bin": sha256_file(out / "sub" / "x.bin")}
    assert manifest["inputs"]["src"] == sha256_file(src)
    assert manifest["params"] == {"a": 1} and "numpy" in manifest["versions"]
    assert verify_manifest(out) == []
    (out / "sub" / "x.bin").write_bytes(b"tampered")
    assert verify_manifest(out) == ["sub/x.bin"]


def test_failure_leaves_previous_output_untouched(tmp_path):
    out = tmp_path / "stage"
    with stage_output(out, stage="s") as tmp:
        (tmp / "v").write_text("1")
    with pytest.raises(RuntimeError), stage_output(out, stage="s") as tmp:
        (tmp / "v").write_text("2")
        raise RuntimeError("boom")
    assert (out / "v").read_text() == "1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stage"]


def test_kill_9_midway_leaves_no_output_and_next_run_cleans_up(tmp_path):
    out = tmp_path / "stage"
    script = textwrap.dedent(f"""
        import os, signal
        from edgeflow.core.artifacts import stage_output
        with stage_output({str(out)!r}, stage="s") as tmp:
            (tmp / "half").write_text("half")
            os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script])
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()
    leftovers = [p.name for p in tmp_path.iterdir()]
    assert len(leftovers) == 1 and leftovers[0].startswith(".tmp-stage-")
    with stage_output(out, stage="s") as tmp:
        (tmp / "ok").write_text("ok")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stage"]
