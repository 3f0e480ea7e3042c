"""Fault injection: a stage's output write killed (SIGKILL) at every filesystem step of
``stage_output`` — file writes, the manifest, the swap's renames, the clean-up — leaves either the
old output or the new one whole, and the next run recovers and succeeds.

The kill comes from a Python audit hook in a child process: every mutating filesystem call (open for
writing, mkdir, rename/replace, remove, rmdir, rmtree, the renameat2 call through ctypes) is counted,
and the process SIGKILLs itself just before call number N, for every N up to the total. No hook lives
in the library: the code under test is the shipped code, killed where a power cut or ``kill -9`` could
strike.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from edgeflow.core.artifacts import clean_stale_tmp, read_json, stage_output, verify_manifest

CHILD = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    kill_at, out, exchange = int(sys.argv[1]), Path(sys.argv[2]), sys.argv[3] == "1"
    import edgeflow.core.artifacts as art
    art.USE_RENAME_EXCHANGE = exchange
    count = 0
    WRITE = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND
    def mutating(event, args):
        if event == "open":
            mode, flags = args[1], args[2]
            if isinstance(mode, str):
                return any(c in mode for c in "wax+")
            return bool(flags & WRITE)
        return event in ("os.rename", "os.remove", "os.rmdir", "os.mkdir", "shutil.rmtree",
                         "ctypes.call_function", "os.truncate")
    armed = False
    def hook(event, args):
        global count
        if armed and mutating(event, args):
            count += 1
            if count == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
    sys.addaudithook(hook)
    armed = True
    with art.stage_output(out, stage="s", params={"version": "new"}) as tmp:
        (tmp / "version.txt").write_text("new")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "data.bin").write_bytes(b"n" * 4096)
    armed = False
    print(count)
    """
)


def write_old(out: Path) -> None:
    with stage_output(out, stage="s", params={"version": "old"}) as tmp:
        (tmp / "version.txt").write_text("old")
        (tmp / "old-only.txt").write_text("only in the old output")


def whole_version(out: Path) -> str | None:
    """'old' or 'new' when ``out`` is one of them, complete and matching its manifest; else None."""
    if not (out / "manifest.json").is_file():
        return None
    if verify_manifest(out):
        return None
    version = read_json(out / "manifest.json")["params"]["version"]
    files = set(read_json(out / "manifest.json")["files"])
    expected = {"old": {"version.txt", "old-only.txt"}, "new": {"version.txt", "sub/data.bin"}}[version]
    assert files == expected
    assert (out / "version.txt").read_text() == version
    return version


def run_child(kill_at: int, out: Path, exchange: bool) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", CHILD, str(kill_at), str(out), "1" if exchange else "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2-exchange", "two-rename-fallback"])
def test_a_kill_at_every_step_of_the_output_write_leaves_old_or_new_whole(tmp_path, exchange):
    # How many mutating steps a complete write takes (no kill).
    probe = tmp_path / "probe" / "stage"
    write_old(probe)
    done = run_child(0, probe, exchange)
    assert done.returncode == 0, done.stderr
    total = int(done.stdout.strip())
    assert whole_version(probe) == "new"
    assert total >= 8  # files, manifest, mkdirs, renames, the old output's removal
    seen = {"old": 0, "new": 0}
    for n in range(1, total + 1):
        out = tmp_path / f"k{n}" / "stage"
        write_old(out)
        proc = run_child(n, out, exchange)
        assert proc.returncode == -signal.SIGKILL, f"step {n}/{total} was not reached: {proc.stderr}"
        now = whole_version(out)
        if exchange:
            # renameat2(RENAME_EXCHANGE): at every instant the output folder is one whole version.
            assert now in ("old", "new"), f"killed at step {n}/{total}: output not whole"
        # The next run's clean-up (every stage write starts with it) restores or keeps a whole one …
        clean_stale_tmp(out)
        after = whole_version(out)
        assert after in ("old", "new"), f"killed at step {n}/{total}: nothing whole after recovery"
        if now is not None:
            assert after == now
        seen[after] += 1
        assert sorted(p.name for p in out.parent.iterdir()) == ["stage"], json.dumps(
            sorted(p.name for p in out.parent.iterdir())
        )
        # … and the next write succeeds.
        with stage_output(out, stage="s", params={"version": "new"}) as tmp:
            (tmp / "version.txt").write_text("new")
            (tmp / "sub").mkdir()
            (tmp / "sub" / "data.bin").write_bytes(b"n")
        assert whole_version(out) == "new"
    # Early kills keep the old output, late ones the new: both outcomes were exercised.
    assert seen["old"] > 0 and seen["new"] > 0


def test_fallback_swap_killed_between_renames_is_restored_not_deleted(tmp_path):
    """The bug this replaces: the old output set aside as .tmp-… was deleted by the next run's
    stale-tmp clean-up, losing it. Now the set-aside copy is named .old-… and restored."""
    out = tmp_path / "stage"
    write_old(out)
    aside = tmp_path / ".old-stage-12345"
    out.rename(aside)  # exactly the state after the first rename of the fallback swap
    clean_stale_tmp(out)
    assert whole_version(out) == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stage"]


ATOMIC_CHILD = textwrap.dedent(
    """
    import os, signal, sys
    kill_at, path = int(sys.argv[1]), sys.argv[2]
    from edgeflow.core.artifacts import write_bytes_atomic
    count = 0
    def hook(event, args):
        global count
        if event in ("open", "os.rename", "os.remove") and (event != "open" or "w" in str(args[1])):
            count += 1
            if count == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
    sys.addaudithook(hook)
    write_bytes_atomic(path, b"new" * 100000)
    print(count)
    """
)


def test_a_cache_written_atomically_is_old_or_new_after_a_kill_at_any_step(tmp_path):
    """TensorRT's timing and calibration caches go through write_bytes_atomic: shared between runs,
    a torn cache would poison every later build."""
    cache = tmp_path / "timing.cache"
    cache.write_bytes(b"old")
    done = subprocess.run(
        [sys.executable, "-c", ATOMIC_CHILD, "0", str(cache)], capture_output=True, text=True
    )
    total = int(done.stdout)
    assert total >= 2 and cache.read_bytes() == b"new" * 100000
    for n in range(1, total + 1):
        cache.write_bytes(b"old")
        proc = subprocess.run([sys.executable, "-c", ATOMIC_CHILD, str(n), str(cache)])
        assert proc.returncode == -signal.SIGKILL
        assert cache.read_bytes() in (b"old", b"new" * 100000)
