"""Episode videos: frames to an H.264 mp4 (imageio's ffmpeg, imported when a video is written).

One home for the evaluation harness, the eval stage's trials and ``edgeflow deploy``'s recordings.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def write_video(path: str | os.PathLike[str], frames: Sequence[np.ndarray], fps: int) -> Path:
    """Write frames as an H.264 mp4 through imageio's ffmpeg (imageio-ffmpeg)."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    # Even sizes for yuv420p; macro_block_size=2 pads by at most one pixel instead of resizing to 16s.
    with imageio.get_writer(
        tmp,
        fps=fps,
        codec="libx264",
        quality=7,
        macro_block_size=2,
        ffmpeg_log_level="error",
        pixelformat="yuv420p",
    ) as w:
        for f in frames:
            w.append_data(f)
    os.replace(tmp, path)
    return path
