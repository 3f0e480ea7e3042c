"""Split a folder into size-capped parts with a sha256 manifest, and join the parts back, verified.

``python -m edgeflow.reference.slices split DIR OUT --part-mib 15 [--only 0-3]`` writes
``OUT/<name>.partNNN`` and ``OUT/<name>.slices.json``; ``join PARTS_DIR DEST`` rebuilds DIR exactly
(every file's sha256 checked) and refuses a partial set.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import re
import shutil
import sys
import tarfile
from pathlib import Path

from edgeflow.core.errors import DataError


def _tar_bytes(src: Path) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for p in sorted(src.rglob("*")):
            if p.is_file():
                info = tar.gettarinfo(str(p), arcname=p.relative_to(src).as_posix())
                info.mtime = 0
                with open(p, "rb") as f:
                    tar.addfile(info, f)
    return buf.getvalue()


def split(
    src: str | os.PathLike[str],
    out: str | os.PathLike[str],
    part_mib: float = 15.0,
    only: range | None = None,
    step: int | None = None,
) -> dict:
    """Tar ``src`` and write parts of at most ``part_mib`` MiB (those in ``only``) plus the manifest
    (with ``step``, the training step the folder holds, when given: the newest of several wins)."""
    src, out = Path(src), Path(out)
    blob = _tar_bytes(src)
    size = int(part_mib * 2**20)
    n = (len(blob) + size - 1) // size
    manifest = {
        "name": src.name,
        "parts": n,
        "bytes": len(blob),
        "sha256": hashlib.sha256(blob).hexdigest(),
        "part_sha256": [hashlib.sha256(blob[i * size : (i + 1) * size]).hexdigest() for i in range(n)],
    }
    if step is not None:
        manifest["step"] = int(step)
    out.mkdir(parents=True, exist_ok=True)
    for i in only if only is not None else range(n):
        if i < n:
            (out / f"{src.name}.part{i:03d}").write_bytes(blob[i * size : (i + 1) * size])
    (out / f"{src.name}.slices.json").write_text(json.dumps(manifest, indent=1))
    return manifest


_HEX64 = re.compile(r"[0-9a-f]{64}")
# More parts than any folder here needs (15 MiB each: 150 GiB).
MAX_PARTS = 10000


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _natural_key(path: Path) -> list:
    """Path order with digit runs compared as numbers (``lease-9000`` before ``lease-10000``)."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.as_posix())]


def read_manifest(path: Path, name: str | None = None) -> dict:
    """A ``*.slices.json`` checked field by field (parts come back from another machine)."""
    try:
        m = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise DataError(f"{path}: not readable JSON ({exc}); fetch the manifest again") from exc

    def bad(what: str) -> DataError:
        return DataError(f"{path}: {what}; not a slices manifest (fetch it again)")

    if not isinstance(m, dict):
        raise bad(f"a JSON {type(m).__name__}, expected an object")
    n = m.get("name")
    if not isinstance(n, str) or not n or n in (".", "..") or "/" in n or "\\" in n or "\0" in n:
        raise bad(f"name {n!r:.80} is not a plain folder name")
    if name is not None and n != name:
        raise bad(f"name {n!r:.80} is not {name!r}")
    parts = m.get("parts")
    if not (_is_int(parts) and 1 <= parts <= MAX_PARTS):
        raise bad(f"parts {parts!r:.40} is not a count in 1..{MAX_PARTS}")
    if not (_is_int(m.get("bytes")) and m["bytes"] >= 0):
        raise bad(f"bytes {m.get('bytes')!r:.40} is not a size")
    if not (isinstance(m.get("sha256"), str) and _HEX64.fullmatch(m["sha256"])):
        raise bad("sha256 is not 64 hex digits")
    hashes = m.get("part_sha256")
    if not (
        isinstance(hashes, list)
        and len(hashes) == parts
        and all(isinstance(h, str) and _HEX64.fullmatch(h) for h in hashes)
    ):
        raise bad(f"part_sha256 is not a list of {parts} sha256 digests")
    if m.get("step") is not None and not (_is_int(m["step"]) and m["step"] >= 0):
        raise bad(f"step {m.get('step')!r:.40} is not a step number")
    return m


def join(parts_dir: str | os.PathLike[str], dest: str | os.PathLike[str], name: str | None = None) -> Path:
    """Rebuild the folder from its parts (searched recursively under ``parts_dir``), verified, atomically.

    With several manifests of ``name`` (two leases' parts side by side) the newest wins: the highest
    ``step`` a manifest records, else the path's order with numbers compared as numbers.
    """
    parts_dir, dest = Path(parts_dir), Path(dest)
    found = sorted(parts_dir.rglob(f"{name or '*'}.slices.json"))
    if not found:
        raise DataError(f"{parts_dir}: no *.slices.json manifest; copy the parts and their manifest there")
    manifests = [(read_manifest(p, name), p) for p in found]
    manifest, _ = max(
        manifests,
        key=lambda mp: (mp[0].get("step") if mp[0].get("step") is not None else -1, _natural_key(mp[1])),
    )
    chunks = []
    for i in range(manifest["parts"]):
        found = sorted(parts_dir.rglob(f"{manifest['name']}.part{i:03d}"))
        good = [p for p in found if hashlib.sha256(p.read_bytes()).hexdigest() == manifest["part_sha256"][i]]
        if not good:
            raise DataError(
                f"part {i} of {manifest['parts']} of {manifest['name']} is missing or corrupt; fetch it again"
            )
        chunks.append(good[0].read_bytes())
    blob = b"".join(chunks)
    if hashlib.sha256(blob).hexdigest() != manifest["sha256"]:
        raise DataError(f"{manifest['name']}: joined bytes do not match the manifest's sha256")
    tmp = dest.with_name(f".{dest.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
            tar.extractall(tmp, filter="data")
    except (tarfile.TarError, OSError) as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise DataError(
            f"{manifest['name']}: the joined archive is refused ({exc}); nothing written"
        ) from exc
    if dest.exists():
        shutil.rmtree(dest)
    os.replace(tmp, dest)
    return dest


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m edgeflow.reference.slices", description=__doc__.splitlines()[0]
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("split")
    s.add_argument("src")
    s.add_argument("out")
    s.add_argument("--part-mib", type=float, default=15.0)
    s.add_argument("--only", default="", help="part range to write, e.g. 0-3 (default: all)")
    j = sub.add_parser("join")
    j.add_argument("parts_dir")
    j.add_argument("dest")
    j.add_argument("--name", default=None)
    a = p.parse_args(argv)
    try:
        if a.cmd == "split":
            only = None
            if a.only:
                lo, hi = (int(x) for x in a.only.split("-"))
                only = range(lo, hi + 1)
            m = split(a.src, a.out, a.part_mib, only)
            print(json.dumps({k: m[k] for k in ("name", "parts", "bytes")}))
        else:
            print(join(a.parts_dir, a.dest, a.name))
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
