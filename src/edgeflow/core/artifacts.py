"""Atomic stage outputs with a manifest.

A stage writes into a temporary sibling of its output folder and renames it into place only when
everything, manifest included, is written. A stage killed midway leaves a ``.tmp-*`` folder that
no ``dvc.yaml`` out names (and the next run of the stage removes), never a half-written output.
"""

from __future__ import annotations

import contextlib
import errno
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


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write a file atomically (temp file in the same folder, fsync, rename): a reader or a kill
    mid-write sees the previous content or the new one, never a torn file (caches shared between runs)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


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


def _old_prefix(out_dir: Path) -> str:
    return f".old-{out_dir.name}-"


def recover_output(out_dir: str | os.PathLike[str]) -> bool:
    """Finish a swap that was killed half-way (the fallback path of :func:`swap_into_place`).

    The fallback moves the old output aside as ``.old-<name>-<pid>`` before renaming the new one
    in. Killed between the two renames, ``out_dir`` is missing and the set-aside copy is whole: put
    it back. Set-aside copies of an output that exists are leftovers of a finished swap and go.
    Returns True when an old output was restored.
    """
    out_dir = Path(out_dir)
    olds = sorted(out_dir.parent.glob(_old_prefix(out_dir) + "*"), key=lambda p: p.stat().st_mtime)
    restored = False
    if olds and not out_dir.exists():
        newest = olds.pop()
        os.replace(newest, out_dir)
        _fsync_dir(out_dir.parent)
        log.warning("%s: restored the previous output (an earlier write was killed mid-swap)", out_dir)
        restored = True
    for p in olds:
        shutil.rmtree(p, ignore_errors=True)
    return restored


def clean_stale_tmp(out_dir: Path) -> None:
    """Remove temporary siblings left by a killed earlier run of this output (after restoring an old
    output a killed swap had set aside, so a kill never costs the previous output)."""
    recover_output(out_dir)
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
    from edgeflow.core import integrity

    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_tmp(out_dir)
    tmp = out_dir.parent / f"{_tmp_prefix(out_dir)}{os.getpid()}"
    try:
        tmp.mkdir()
    except OSError as exc:
        raise _disk_error(exc, tmp, need_bytes=tree_bytes(out_dir)) from None
    started = time.time()
    loaded_before = len(integrity.loaded_records())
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
            # Engines and checkpoints this stage loaded, as verified at load (what actually ran).
            "loaded": integrity.loaded_records()[loaded_before:],
        }
        write_json(tmp / MANIFEST, manifest)
        swap_into_place(tmp, out_dir)
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            # How much to free, read before the staged output goes: the new output needs at least as
            # much again as it had staged when the disk filled (or as the previous output, if larger).
            need = max(tree_bytes(tmp), tree_bytes(out_dir))
            err = _disk_error(exc, _being_written(exc, tmp, out_dir), need_bytes=need)
            shutil.rmtree(tmp, ignore_errors=True)
            raise err from None
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _being_written(exc: OSError, tmp: Path, out_dir: Path) -> Path:
    """The file a failed write was writing, as the user knows it (under ``out_dir``, not the staging
    folder): the error's file name, else the staged file written last."""
    path = Path(exc.filename) if exc.filename else None
    if path is None:
        with contextlib.suppress(OSError, ValueError):
            files = [p for p in tmp.rglob("*") if p.is_file()]
            path = max(files, key=lambda p: p.stat().st_mtime_ns) if files else None
    if path is None:
        return out_dir
    with contextlib.suppress(ValueError):
        return out_dir / path.relative_to(tmp)
    return path


def tree_bytes(path: str | os.PathLike[str]) -> int:
    """The bytes of the files under ``path`` (a file: its size; missing: 0)."""
    p = Path(path)
    if p.is_file():
        return p.stat().st_size
    total = 0
    for dirpath, _, names in os.walk(p):
        for name in names:
            with contextlib.suppress(OSError):
                total += os.lstat(os.path.join(dirpath, name)).st_size
    return total


def _disk_error(exc: OSError, where: Path, need_bytes: int | None = None) -> Exception:
    """ENOSPC / EDQUOT as the one-line DiskFullError (naming ``where``, the file being written, and,
    when ``need_bytes`` is known, how many MB to free); else ``exc``."""
    from edgeflow.core.errors import disk_full_error

    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return disk_full_error(where, exc, need_bytes=need_bytes or None)
    return exc


def swap_into_place(tmp: Path, out_dir: Path, note: str = "") -> None:
    """Make the complete folder ``tmp`` the output ``out_dir``; a kill at any instant leaves either
    the old output or the new one whole at ``out_dir`` (or, on the fallback path, recoverable by the
    next :func:`clean_stale_tmp`).

    Linux: one ``renameat2(RENAME_EXCHANGE)`` swaps the two folders atomically, then the old one
    (now at ``tmp``) is removed. Elsewhere, or where the filesystem refuses the exchange: the old
    output is renamed aside as ``.old-<name>-<pid>`` (a name the stale-tmp cleanup restores rather
    than deletes), the new one renamed in, the old one removed.
    """
    tmp, out_dir = Path(tmp), Path(out_dir)
    if out_dir.exists() and _exchange(tmp, out_dir):
        _fsync_dir(out_dir.parent)
        shutil.rmtree(tmp, ignore_errors=True)  # the old output, swapped to tmp's name
    elif out_dir.exists():
        old = out_dir.parent / f"{_old_prefix(out_dir)}{os.getpid()}"
        os.replace(out_dir, old)
        os.replace(tmp, out_dir)
        _fsync_dir(out_dir.parent)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out_dir)
        _fsync_dir(out_dir.parent)
    log.info("wrote %s%s", out_dir, f" ({note})" if note else "")


# renameat2's flag (linux/fs.h) and "at the current directory".
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100
# Set to False to force the two-rename fallback (tests, filesystems without RENAME_EXCHANGE).
USE_RENAME_EXCHANGE = sys.platform.startswith("linux")


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux renameat2); False where that is not available."""
    global USE_RENAME_EXCHANGE
    if not USE_RENAME_EXCHANGE:
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):  # no glibc >= 2.28
        USE_RENAME_EXCHANGE = False
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False  # this filesystem cannot exchange: fall back (kept per call: mounts differ)
    raise OSError(err, os.strerror(err), str(b))


def _fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (best effort: not every platform opens folders)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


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
