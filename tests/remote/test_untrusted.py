"""Property tests of what the host believes from the device: the output listing, the file frames and
the remote manifest. Random and adversarial input (hypothesis) never writes outside the staging
folder and always ends in one clear line (an EdgeflowError) or a verified output.

The device here is an in-memory peer speaking the agent's frame format into the host's real parser
(:func:`edgeflow.remote.session.receive_files`) and the real fetch path
(:func:`edgeflow.remote.dispatch._fetch_verified`); the same paths over a real sshd with a hostile
agent are in test_hostile_device.py.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from edgeflow.core.artifacts import MANIFEST, verify_manifest
from edgeflow.core.errors import EdgeflowError
from edgeflow.remote.dispatch import StageSpec, _fetch_verified
from edgeflow.remote.session import ProtocolError, receive_files
from edgeflow.remote.ssh import TransientSshError
from edgeflow.remote.untrusted import check_listing, check_name, safe_member

HOST = "fuzz-device"
OUT = "artifacts/stage"
SETTINGS = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

# Names a hostile device would try, mixed with ordinary ones.
ADVERSARIAL_NAMES = [
    "../x",
    "../../etc/passwd",
    "/etc/passwd",
    "/tmp/evil",
    "a/../../b",
    "a/./b",
    "./a",
    "a//b",
    "",
    ".",
    "..",
    "a/",
    "a\0b",
    "a\\..\\b",
    "\n",
    "x" * 2000,
    "sub/../../../escape",
    "~/x",
    "ok.txt",
    "sub/ok.bin",
    "manifest.json",
]
name_strategy = st.one_of(
    st.sampled_from(ADVERSARIAL_NAMES),
    st.text(alphabet=st.sampled_from(list("ab./\\\0~ -_")), min_size=0, max_size=12),
    st.lists(st.sampled_from(["a", "b", "..", ".", "", "sub"]), min_size=1, max_size=4).map("/".join),
)
size_strategy = st.one_of(
    st.integers(min_value=0, max_value=64),
    st.sampled_from([-1, 2**70, True, None, "10", 1.5]),
)


def one_line(exc: BaseException) -> None:
    assert str(exc) and "\n" not in str(exc), repr(exc)


def tree_snapshot(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*")}


# ------------------------------------------------------------------------------------------ names


@SETTINGS
@given(name=name_strategy)
def test_a_name_is_refused_or_stays_inside_staging(tmp_path, name):
    staging = tmp_path / "artifacts" / ".tmp-stage-remote-1"
    try:
        dest = safe_member(staging, name, HOST)
    except ProtocolError as exc:
        one_line(exc)
        return
    real = os.path.realpath(dest)
    assert real.startswith(os.path.realpath(staging) + os.sep)
    assert ".." not in name.split("/") and not name.startswith("/")


def test_names_a_hostile_device_would_try_are_all_refused():
    for name in ADVERSARIAL_NAMES:
        if name in ("ok.txt", "sub/ok.bin", "manifest.json", "~/x"):
            assert check_name(name, HOST) == name  # "~/x" is a plain folder named "~" here
            continue
        with pytest.raises(ProtocolError) as info:
            check_name(name, HOST)
        one_line(info.value)
        assert "nothing was written to artifacts/" in str(info.value)


# ---------------------------------------------------------------------------------------- listing


listing_strategy = st.one_of(
    st.none(),
    st.integers(),
    st.lists(st.integers(), max_size=2),
    st.dictionaries(
        st.sampled_from([OUT, "artifacts/other", "../x"]),
        st.one_of(
            st.none(),
            st.fixed_dictionaries(
                {
                    "exists": st.sampled_from([True, False, 1, "yes"]),
                    "files": st.one_of(
                        st.dictionaries(name_strategy, size_strategy, max_size=5),
                        st.lists(st.integers(), max_size=2),
                    ),
                },
                optional={
                    "manifest_sha256": st.one_of(
                        st.just("0" * 64), st.text(max_size=5), st.integers(), st.just("A" * 64)
                    )
                },
            ),
        ),
        max_size=2,
    ),
)


@SETTINGS
@given(listing=listing_strategy)
def test_any_listing_is_refused_in_one_line_or_fully_checked(tmp_path, listing):
    try:
        checked = check_listing(listing, [OUT], HOST)
    except EdgeflowError as exc:
        one_line(exc)
        return
    entry = checked[OUT]
    assert MANIFEST in entry["files"]
    for name, size in entry["files"].items():
        assert isinstance(size, int) and not isinstance(size, bool) and size >= 0
        safe_member(tmp_path / "staging", name, HOST)


# ----------------------------------------------------------------------------------------- frames


class BytesStream:
    """What AgentStream offers receive_files, over bytes a device would send."""

    def __init__(self, data: bytes) -> None:
        self.buf = io.BytesIO(data)

    def readline(self) -> bytes:
        line = self.buf.readline()
        if not line:
            self.fail()
        return line

    def read1(self, n: int) -> bytes:
        return self.buf.read(n)

    def fail(self) -> None:
        raise TransientSshError("stream ended")


frame_strategy = st.lists(
    st.tuples(
        st.sampled_from(["F", "X", "R", "?"]),
        st.one_of(
            st.fixed_dictionaries({"path": name_strategy, "offset": size_strategy, "size": size_strategy}),
            st.just("not json {"),
            st.just([1, 2]),
        ),
        st.binary(max_size=80),
    ),
    max_size=4,
)


@SETTINGS
@given(frames=frame_strategy, sizes=st.lists(st.integers(0, 40), min_size=1, max_size=3))
def test_hostile_frames_end_in_one_error_or_exactly_the_files_asked_for(tmp_path, frames, sizes):
    root = Path(tempfile.mkdtemp(dir=tmp_path))
    staging = root / "staging"
    files = {f"{OUT}/f{i}.bin": (size, staging / f"f{i}.bin") for i, size in enumerate(sizes)}
    want = [[rel, 0] for rel in sorted(files)]
    data = b""
    for tag, head, payload in frames:
        body = head if isinstance(head, str) else json.dumps(head)
        data += tag.encode() + body.encode() + b"\n" + payload
    before = tree_snapshot(tmp_path)
    try:
        receive_files(BytesStream(data), want, files, HOST)
    except (EdgeflowError, TransientSshError) as exc:
        one_line(exc)
    else:
        for _, (size, dest) in files.items():
            assert dest.stat().st_size == size
    # Nothing anywhere but the asked-for files inside staging.
    created = tree_snapshot(tmp_path) - before
    allowed = {p.relative_to(tmp_path).as_posix() for _, p in files.values()}
    allowed |= {staging.relative_to(tmp_path).as_posix()}
    assert created <= allowed, created - allowed
    shutil.rmtree(root)


def test_a_frame_naming_another_file_or_offset_or_size_is_refused(tmp_path):
    files = {f"{OUT}/a.bin": (3, tmp_path / "s" / "a.bin")}
    for head in (
        {"path": f"{OUT}/../../../evil", "offset": 0, "size": 3},
        {"path": f"{OUT}/a.bin", "offset": 2, "size": 3},
        {"path": f"{OUT}/a.bin", "offset": 0, "size": 10**12},
    ):
        with pytest.raises(ProtocolError, match="was asked for") as info:
            receive_files(
                BytesStream(b"F" + json.dumps(head).encode() + b"\nabc"), [[f"{OUT}/a.bin", 0]], files, HOST
            )
        one_line(info.value)
    assert not (tmp_path / "evil").exists() and not list(tmp_path.rglob("evil"))


# ------------------------------------------------------------------------------------ fetch path


@dataclass
class _Device:
    host: str = HOST


class InMemoryDevice:
    """A device holding ``files`` (name → bytes) under the out, answering ``pull`` with frames in the
    agent's format; ``lie`` rewrites its answers the way a hostile one would."""

    def __init__(self, files: dict[str, bytes], lie: dict[str, Any]) -> None:
        self.files = files
        self.lie = lie
        self.device = _Device()

    def pull(self, run_dir: str, files: dict[str, tuple[int, Path]]) -> None:
        from edgeflow.remote.session import wanted

        want = wanted(files)
        data = b""
        for rel, offset in want:
            name = rel[len(OUT) + 1 :]
            content = self.files.get(name, b"")
            head = {"path": self.lie.get("path", rel), "offset": offset, "size": len(content)}
            head.update({k: v for k, v in self.lie.items() if k in ("offset", "size")})
            data += b"F" + json.dumps(head).encode() + b"\n" + content[offset:]
        receive_files(BytesStream(data), want, files, HOST)


def honest_manifest(files: dict[str, bytes]) -> bytes:
    return json.dumps({"files": {n: hashlib.sha256(b).hexdigest() for n, b in files.items()}}).encode()


good_name = st.lists(st.text(alphabet="abc", min_size=1, max_size=3), min_size=1, max_size=3).map("/".join)
# Each way of lying is drawn about half the time or less, so honest devices are well represented too.
device_strategy = st.fixed_dictionaries(
    {
        "files": st.dictionaries(
            st.one_of(good_name, good_name, good_name, name_strategy),
            st.binary(max_size=32),
            min_size=1,
            max_size=4,
        ),
        # How the device lies: none, in the listing, in the manifest, or in its frames.
        "extra_listed": st.one_of(
            st.just({}), st.dictionaries(name_strategy, st.integers(0, 50), max_size=2)
        ),
        "drop_listed": st.sampled_from([False, False, True]),
        "manifest": st.sampled_from(["honest"] * 4 + ["garbage", "not-object", "extra-file", "wrong-sha"]),
        "lie": st.one_of(
            st.just({}),
            st.just({}),
            st.fixed_dictionaries({"path": name_strategy}),
            st.fixed_dictionaries({"size": size_strategy}),
        ),
        "corrupt": st.sampled_from([False, False, True]),
    }
)


@SETTINGS
@given(dev=device_strategy)
def test_the_fetch_path_ends_in_one_error_or_a_verified_output(tmp_path, dev):
    root = Path(tempfile.mkdtemp(dir=tmp_path))
    files = dict(dev["files"])
    files.pop(MANIFEST, None)
    manifest = {
        "honest": honest_manifest(files),
        "garbage": b"{not json",
        "not-object": b"[1, 2]",
        "extra-file": json.dumps(
            {"files": {**json.loads(honest_manifest(files))["files"], "../../x": "0" * 64}}
        ).encode(),
        "wrong-sha": json.dumps({"files": dict.fromkeys(files, "f" * 64)}).encode(),
    }[dev["manifest"]]
    served = {**files, MANIFEST: manifest}
    if dev["corrupt"] and files:
        first = sorted(files)[0]
        served[first] = bytes([b ^ 1 for b in served[first]]) or b"x"
    listed = {n: len(b) for n, b in served.items()}
    listed.update(dev["extra_listed"])
    if dev["drop_listed"] and len(files) > 0:
        listed.pop(sorted(files)[0], None)
    listing = {
        OUT: {"exists": True, "files": listed, "manifest_sha256": hashlib.sha256(manifest).hexdigest()}
    }
    staging_dir = root / "artifacts" / ".tmp-stage-remote-1"
    staging = {Path(OUT): staging_dir}
    spec = StageSpec(address="stage", cmd="", deps=(), outs=(OUT,))
    before = tree_snapshot(tmp_path)
    try:
        _fetch_verified(InMemoryDevice(served, dev["lie"]), "run", spec, listing, staging)
    except (EdgeflowError, TransientSshError) as exc:
        one_line(exc)
        event(f"refused: {type(exc).__name__}")
    else:
        event("verified")
        # Verified: exactly the honest files, each matching the manifest.
        assert verify_manifest(staging_dir) == []
        got = {p.relative_to(staging_dir).as_posix() for p in staging_dir.rglob("*") if p.is_file()}
        assert got == set(files) | {MANIFEST}
        for n, b in files.items():
            assert (staging_dir / n).read_bytes() == b
    created = tree_snapshot(tmp_path) - before
    outside = {c for c in created if not (tmp_path / c).resolve().is_relative_to(staging_dir.resolve())}
    outside -= {
        p.relative_to(tmp_path).as_posix()
        for p in (staging_dir, *staging_dir.parents)
        if p.is_relative_to(tmp_path) and p != tmp_path
    }
    assert not outside, outside
    shutil.rmtree(root)


def test_an_honest_device_gives_a_verified_output(tmp_path):
    files = {"a.txt": b"alpha", "sub/b.bin": b"\x00\x01" * 100, "empty": b""}
    manifest = honest_manifest(files)
    served = {**files, MANIFEST: manifest}
    listing = {
        OUT: {
            "exists": True,
            "files": {n: len(b) for n, b in served.items()},
            "manifest_sha256": hashlib.sha256(manifest).hexdigest(),
        }
    }
    staging = tmp_path / "artifacts" / ".tmp-stage-remote-1"
    spec = StageSpec(address="stage", cmd="", deps=(), outs=(OUT,))
    _fetch_verified(InMemoryDevice(served, {}), "run", spec, listing, {Path(OUT): staging})
    assert verify_manifest(staging) == [] and (staging / "sub/b.bin").read_bytes() == files["sub/b.bin"]
