"""The one error type a user sees: a single line that names the problem and the fix."""

from __future__ import annotations


class EdgeflowError(Exception):
    """An error caused by the user's input or environment; printed as one line, exit code 2."""


class ConfigError(EdgeflowError):
    """A bad key, value or group choice in the configuration."""


class DataError(EdgeflowError):
    """A dataset, recording or artifact that fails validation."""


class MissingDependencyError(EdgeflowError):
    """An optional package is missing; the message names the extra to install."""


class DiskFullError(EdgeflowError):
    """A disk filled up while edgeflow was writing; the previous output is kept."""


def disk_full_error(path: object, exc: OSError | None = None, need_bytes: int | None = None) -> DiskFullError:
    """The one line for ENOSPC: which filesystem, which file, how much to free.

    Args:
        path: the file being written.
        exc: the OSError (ENOSPC / EDQUOT), for nothing but its kind.
        need_bytes: how much the write still needed, when known.
    """
    import os
    import shutil

    where = os.path.dirname(os.path.abspath(os.fspath(path))) or "/"
    while where != "/" and not os.path.isdir(where):
        where = os.path.dirname(where)
    try:
        free = shutil.disk_usage(where).free
    except OSError:
        free = 0
    mount = where
    while mount != "/" and not os.path.ismount(mount):
        mount = os.path.dirname(mount)
    need = f"free at least {max(need_bytes - free, 1) / 1e6:.0f} MB" if need_bytes else "free some space"
    return DiskFullError(
        f"no space left on {mount} while writing {path} ({free / 1e6:.0f} MB free); {need} and rerun "
        "(the previous output is kept)"
    )
