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
) -> dict:
    """Tar ``src`` and write parts of at most ``part_mib`` MiB (those in ``only``) plus the manifest."""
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
    out.mkdir(parents=True, exist_ok=True)
    for i in only if only is not None else range(n):
        if i < n:
            (out / f"{src.name}.part{i:03d}").write_bytes(blob[i * size : (i + 1) * size])
    (out / f"{src.name}.slices.json").write_text(json.dumps(manifest, indent=1))
    return manifest


def join(parts_dir: str | os.PathLike[str], dest: str | os.PathLike[str], name: str | None = None) -> Path:
    """Rebuild the folder from its parts (searched recursively under ``parts_dir``), verified, atomically."""
    parts_dir, dest = Path(parts_dir), Path(dest)
    manifests = sorted(parts_dir.rglob(f"{name or '*'}.slices.json"))
    if not manifests:
        raise DataError(f"{parts_dir}: no *.slices.json manifest; copy the parts and their manifest there")
    manifest = json.loads(manifests[-1].read_text())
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
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        tar.extractall(tmp, filter="data")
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
    if a.cmd == "split":
        only = None
        if a.only:
            lo, hi = (int(x) for x in a.only.split("-"))
            only = range(lo, hi + 1)
        m = split(a.src, a.out, a.part_mib, only)
        print(json.dumps({k: m[k] for k in ("name", "parts", "bytes")}))
    else:
        print(join(a.parts_dir, a.dest, a.name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
