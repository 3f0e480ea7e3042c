"""Atomic stage outputs with a manifest.

A stage writes into a temporary sibling of its output folder and renames it into place only when
everything, manifest included, is written. A stage killed midway leaves a ``.tmp-*`` folder that
no ``dvc.yaml`` out names (and the next run of the stage removes), never a half-written output.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import platform
import shutil
import socket
import sys
import time
from collections.abc import Iterable, Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
_CHUNK = 1 << 20

# Packages whose versions every manifest records (those installed).
_TRACKED_PACKAGES = (
    "edgeflow",
    "numpy",
    "torch",
    "lerobot",
    "onnx",
    "onnxruntime",
    "tensorrt",
    "gym-aloha",
    "mujoco",
    "opencv-python-headless",
    "dvc",
    "mlflow",
    "hydra-core",
)


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()


def sha256_tree(path: str | os.PathLike[str]) -> str:
    """A content hash of a file or a folder (relative paths and file hashes, sorted)."""
    path = Path(path)
    if path.is_file():
        return sha256_file(path)
    h = hashlib.sha256()
    for rel, digest in sorted(file_hashes(path).items()):
        h.update(f"{rel}\0{digest}\n".encode())
    return h.hexdigest()


def file_hashes(root: str | os.PathLike[str], exclude: Iterable[str] = ()) -> dict[str, str]:
    """sha256 of every file below ``root``, keyed by POSIX path relative to it."""
    root = Path(root)
    skip = set(exclude)
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            rel = p.relative_to(root).as_posix()
            if rel not in skip:
                out[rel] = sha256_file(p)
    return out


def package_versions() -> dict[str, str]:
    """Versions of the packages that shape an artifact (only those installed)."""
    out = {"python": platform.python_version()}
    for name in _TRACKED_PACKAGES:
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[name] = metadata.version(name)
    return out


def host_info() -> dict[str, Any]:
    """Where an artifact was made."""
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "python_executable": sys.executable,
    }


def write_json(path: str | os.PathLike[str], data: Any) -> None:
    """Write JSON atomically (temp file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2, sort_keys=True, default=_json_default)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist"):  # numpy scalars and arrays
        return obj.tolist()
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def read_json(path: str | os.PathLike[str]) -> Any:
    """Read a JSON file."""
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def _tmp_prefix(out_dir: Path) -> str:
    return f".tmp-{out_dir.name}-"


def clean_stale_tmp(out_dir: Path) -> None:
    """Remove temporary siblings left by a killed earlier run of this output."""
    for p in out_dir.parent.glob(_tmp_prefix(out_dir) + "*"):
        shutil.rmtree(p, ignore_errors=True)


@contextlib.contextmanager
def stage_output(
    out_dir: str | os.PathLike[str],
    *,
    stage: str,
    inputs: dict[str, str | os.PathLike[str]] | None = None,
    params: dict[str, Any] | None = None,
) -> Iterator[Path]:
    """Yield a temporary folder to fill; on success, write its manifest and rename it to ``out_dir``.

    Args:
        out_dir: the stage's output folder (``artifacts/<stage>`` or ``artifacts/<stage>/<item>``).
        stage: the stage name, recorded in the manifest.
        inputs: name → path of each input, hashed into the manifest.
        params: the resolved config sections the stage ran with.

    On an exception the temporary folder is removed and ``out_dir`` is left as it was.
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_tmp(out_dir)
    tmp = out_dir.parent / f"{_tmp_prefix(out_dir)}{os.getpid()}"
    tmp.mkdir()
    started = time.time()
    try:
        yield tmp
        input_hashes = {name: sha256_tree(p) for name, p in (inputs or {}).items() if Path(p).exists()}
        manifest = {
            "stage": stage,
            "created_unix_s": time.time(),
            "duration_s": time.time() - started,
            "files": file_hashes(tmp, exclude=[MANIFEST]),
            "inputs": input_hashes,
            "params": params or {},
            "versions": package_versions(),
            "host": host_info(),
        }
        write_json(tmp / MANIFEST, manifest)
        swap_into_place(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def swap_into_place(tmp: Path, out_dir: Path, note: str = "") -> None:
    """Rename a complete folder ``tmp`` to ``out_dir`` (the old one, if any, goes aside first and is
    removed after): readers see the old output or the new one, never a mix."""
    old = None
    if out_dir.exists():
        old = out_dir.parent / f"{_tmp_prefix(out_dir)}old-{os.getpid()}"
        os.replace(out_dir, old)
    os.replace(tmp, out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    log.info("wrote %s%s", out_dir, f" ({note})" if note else "")


def verify_manifest(out_dir: str | os.PathLike[str]) -> list[str]:
    """Paths whose sha256 differs from the manifest (missing files included); empty when intact."""
    out_dir = Path(out_dir)
    manifest = read_json(out_dir / MANIFEST)
    bad = []
    for rel, digest in manifest["files"].items():
        p = out_dir / rel
        if not p.is_file() or sha256_file(p) != digest:
            bad.append(rel)
    return bad
