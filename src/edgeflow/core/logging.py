"""Logging setup for stage entry points and the CLI (the library only calls ``logging.getLogger``)."""

from __future__ import annotations

import logging
import os


def setup_logging(level: str | None = None) -> None:
    """Configure root logging once: ``EDGEFLOW_LOG_LEVEL`` or ``level`` (default INFO)."""
    level = (level or os.environ.get("EDGEFLOW_LOG_LEVEL") or "INFO").upper()
    logging.basicConfig(
        level=level, format="%(asctime)s %(levelname).1s %(name)s: %(message)s", datefmt="%H:%M:%S"
    )
    for noisy in ("urllib3", "matplotlib", "PIL", "alembic", "git", "filelock", "numba", "httpx", "fsspec"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
