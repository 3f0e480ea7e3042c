"""Checks on what the device says before the host acts on it.

The device is an untrusted peer, like the sender of a tar file: a buggy or compromised Jetson must
never make the host write outside a stage's staging folder, write more than it announced, or crash
with a traceback. Every file name the device lists is checked here (relative, no ``..``, no empty or
``.`` part, no NUL or backslash, not both a file and a folder, resolving inside the staging folder);
sizes are bounded integers; the output's manifest must list exactly the files the listing names.
Anything else is a one-line :class:`~edgeflow.remote.session.ProtocolError`; the host then removes
the staging folder, so nothing reaches ``artifacts/``.

Pure functions of their arguments (no SSH, no files but the one manifest read by the caller), so the
property tests (``tests/remote/test_untrusted.py``) drive them with random and adversarial input.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from edgeflow.remote.session import ProtocolError

# Largest single output file the host accepts from a device (a TensorRT plan of the paper-size model
# is ~100 MB; a calibration cache or a video far less).
MAX_FILE_BYTES = 64 << 30
# Most files one output may hold, and the longest name.
MAX_FILES = 100_000
MAX_NAME_CHARS = 1024
_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_NOTHING_WRITTEN = "nothing was written to artifacts/"


def _bad(host: str, what: str) -> ProtocolError:
    return ProtocolError(f"device '{host}' sent {what}; {_NOTHING_WRITTEN} (is it running this edgeflow?)")


def check_name(rel: Any, host: str) -> str:
    """``rel`` if it is a safe relative POSIX file name, else a ProtocolError naming it."""
    if not isinstance(rel, str) or not rel:
        raise _bad(host, f"a file name that is not a non-empty string ({str(rel)[:80]!r})")
    shown = repr(rel[:80])
    if len(rel) > MAX_NAME_CHARS:
        raise _bad(host, f"a file name longer than {MAX_NAME_CHARS} characters ({shown}…)")
    if "\0" in rel or "\\" in rel or any(ord(c) < 32 for c in rel):
        raise _bad(host, f"a file name with a NUL, backslash or control character ({shown})")
    if rel.startswith("/"):
        raise _bad(host, f"an absolute file name ({shown})")
    parts = rel.split("/")
    if any(p in ("", ".", "..") for p in parts):
        raise _bad(host, f"a file name with an empty, '.' or '..' part ({shown})")
    return rel


def safe_member(root: Path, rel: str, host: str) -> Path:
    """``root / rel`` after :func:`check_name`, checked to resolve inside ``root`` (symlinks included)."""
    check_name(rel, host)
    dest = root / rel
    real_root = os.path.realpath(root)
    if os.path.commonpath([real_root, os.path.realpath(dest)]) != real_root:
        raise _bad(host, f"a file name that resolves outside the staging folder ({rel[:80]!r})")
    return dest


def check_size(size: Any, rel: str, host: str) -> int:
    if isinstance(size, bool) or not isinstance(size, int) or not 0 <= size <= MAX_FILE_BYTES:
        raise _bad(host, f"an impossible size for {rel[:80]!r} ({str(size)[:40]})")
    return size


def _no_file_folder_clash(names: Iterable[str], host: str) -> None:
    names = set(names)
    for n in names:
        parts = n.split("/")
        for i in range(1, len(parts)):
            parent = "/".join(parts[:i])
            if parent in names:
                raise _bad(host, f"{parent!r} as both a file and a folder")


def check_listing(listing: Any, outs: Iterable[str], host: str) -> dict[str, dict[str, Any]]:
    """The device's output listing for ``outs`` (dvc.yaml's), validated; one line otherwise.

    Returns ``{out: {"files": {name: size}, "manifest_sha256": hex}}``. A missing out and an out
    without a manifest are reported as such (the stage did not write with the stage frame).
    """
    from edgeflow.core.artifacts import MANIFEST
    from edgeflow.core.errors import DataError
    from edgeflow.remote.ssh import RemoteStageError

    outs = list(outs)
    if not isinstance(listing, Mapping):
        raise _bad(host, f"an output listing that is not a mapping ({type(listing).__name__})")
    extra = sorted(str(k)[:80] for k in listing if k not in outs)
    if extra:
        raise _bad(host, f"a listing of outputs the host did not ask for ({extra[0]!r})")
    checked: dict[str, dict[str, Any]] = {}
    for out in outs:
        entry = listing.get(out)
        if not isinstance(entry, Mapping):
            raise _bad(host, f"no listing entry for {out}")
        if entry.get("exists") is not True:
            raise RemoteStageError(f"the stage ran on device '{host}' but wrote no {out}")
        files = entry.get("files")
        if not isinstance(files, Mapping) or len(files) > MAX_FILES:
            raise _bad(host, f"a file list for {out} that is not a mapping of at most {MAX_FILES} names")
        clean = {check_name(rel, host): check_size(size, str(rel), host) for rel, size in files.items()}
        _no_file_folder_clash(clean, host)
        if "manifest_sha256" not in entry:
            raise DataError(
                f"{out} on the device has no {MANIFEST}: is the stage written with the stage frame?"
            )
        sha = entry["manifest_sha256"]
        if not isinstance(sha, str) or not _SHA256.match(sha) or MANIFEST not in clean:
            raise _bad(host, f"a malformed manifest entry for {out}")
        checked[out] = {"files": clean, "manifest_sha256": sha}
    return checked


def check_remote_manifest(manifest: Any, files: Mapping[str, int], out: str, host: str) -> dict[str, str]:
    """The output's manifest (already sha256-checked against the listing): its ``files`` must map
    safe names to sha256 hex and name exactly the listed files (manifest.json aside)."""
    from edgeflow.core.artifacts import MANIFEST

    if not isinstance(manifest, Mapping) or not isinstance(manifest.get("files"), Mapping):
        raise _bad(host, f"a {MANIFEST} for {out} without a files mapping")
    listed = {}
    for rel, sha in manifest["files"].items():
        check_name(rel, host)
        if not isinstance(sha, str) or not _SHA256.match(sha):
            raise _bad(host, f"a malformed sha256 for {out}/{rel[:80]} in its {MANIFEST}")
        listed[rel] = sha
    extra = sorted(set(files) - set(listed) - {MANIFEST})
    if extra:
        raise _bad(host, f"{out} holding files its manifest does not list ({extra[0][:80]!r} …)")
    missing = sorted(set(listed) - set(files))
    if missing:
        raise _bad(host, f"{out} without files its manifest lists ({missing[0][:80]!r} …)")
    return listed
