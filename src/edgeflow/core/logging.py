"""Logging setup for stage entry points and the CLI (the library only calls ``logging.getLogger``)."""

from __future__ import annotations

import importlib.util
import logging
import os

# Native libraries that print to the terminal themselves, and the variable each reads, set to errors
# only unless the user set it: SVT-AV1, LeRobot's video encoder ("Svt[info]/Svt[warn]" lines per
# episode), and Hugging Face datasets' "Map:" bars inside LeRobot's dataset code. The project's own
# progress bars (tqdm) and warnings are untouched.
QUIET_ENV = {"SVT_LOG": "1", "HF_DATASETS_DISABLE_PROGRESS_BARS": "1"}
# Set to keep FFmpeg's own (PyAV) messages at FFmpeg's default level.
FFMPEG_LOG_ENV = "EDGEFLOW_FFMPEG_LOG"


def quiet_native_output() -> list[str]:
    """Errors only from the native encoders (see :data:`QUIET_ENV`) and from FFmpeg through PyAV (the
    mov muxer's "moving the moov atom" line per concatenated video); returns what was quieted."""
    done = []
    for key, value in QUIET_ENV.items():
        if key not in os.environ:
            os.environ[key] = value
            done.append(key)
    if FFMPEG_LOG_ENV not in os.environ and importlib.util.find_spec("av") is not None:
        import av.logging

        av.logging.set_libav_level(av.logging.ERROR)
        done.append("ffmpeg")
    return done


def setup_logging(level: str | None = None) -> None:
    """Configure root logging once: ``EDGEFLOW_LOG_LEVEL`` or ``level`` (default INFO)."""
    level = (level or os.environ.get("EDGEFLOW_LOG_LEVEL") or "INFO").upper()
    logging.basicConfig(
        level=level, format="%(asctime)s %(levelname).1s %(name)s: %(message)s", datefmt="%H:%M:%S"
    )
    for noisy in ("urllib3", "matplotlib", "PIL", "alembic", "git", "filelock", "numba", "httpx", "fsspec"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    quiet_native_output()
