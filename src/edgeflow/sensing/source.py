"""A live, paced MJPEG camera stand-in: one helper process per camera serving
``multipart/x-mixed-replace`` JPEG over HTTP on 127.0.0.1, at a fixed size and rate.

Why this shape: no camera is attached to the build machine, and a fair comparison of capture
backends needs both to do the same work a USB camera makes them do — pull JPEG bytes off a
live source that does not wait for them, decode, convert colour, hand off. An MJPEG-over-HTTP
stream is read by OpenCV through FFmpeg (``mpjpeg`` demuxer, ``mjpeg`` decoder) and by
GStreamer through ``souphttpsrc ! multipartdemux ! jpegdec``; both get byte-identical frames.

A cycle of frames (default 100, 10 s at 10 fps) is pre-encoded once at start, so the helper
costs almost no CPU while the bench measures, and frames are sent on an absolute schedule: frame
``k`` leaves at ``t0 + k / fps`` on ``CLOCK_MONOTONIC``, the clock the readers use too. A client
that falls behind, or a helper that was paused, skips frames instead of bursting, as a real camera
does. Each frame carries ``k mod cycle`` as a 16-bit code in its top rows
(:func:`decode_frame_index`), so a reader computes the true capture-to-hand-off age of whatever
frame it got (:meth:`SourceInfo.capture_time_s`, exact for ages below one cycle), independently
of the backend's own timestamps.

Run as ``python -m edgeflow.sensing.source --port 0`` (prints one JSON line: port, t0, fps).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from edgeflow.core.errors import EdgeflowError

log = logging.getLogger(__name__)

BOUNDARY = "edgeflowframe"
STREAM_PATH = "/stream.mjpg"
# Rows 0..CODE_ROWS-1 hold the frame index: CODE_BITS blocks, white = 1, most significant first.
CODE_BITS = 16
CODE_ROWS = 24
# A pure-red block below the code (rows 24..47, columns 0..39): lets tests check channel order.
MARKER_ROWS = (24, 48)
MARKER_COLS = (0, 40)


class SourceError(EdgeflowError):
    """The paced source could not start or died."""


def _scene(width_px: int, height_px: int, camera: int) -> np.ndarray:
    """The static part of a camera's scene (float32 RGB): smooth shading plus fixed sensor-like noise."""
    rng = np.random.default_rng(1234 + camera)
    y, x = np.mgrid[0:height_px, 0:width_px].astype(np.float32)
    base = 110 + 60 * np.sin(x / 57.0 + camera) * np.cos(y / 43.0)
    img = np.stack([base, base * 0.8 + 40, 200 - base * 0.5], axis=-1)
    img += rng.normal(0, 7, size=(height_px, width_px, 1)).astype(np.float32)
    return img


def render_frame(
    index: int, width_px: int, height_px: int, camera: int = 0, scene: np.ndarray | None = None
) -> np.ndarray:
    """One synthetic RGB frame: a textured scene with a moving blob, the index code and a red marker.

    The texture gives JPEG sizes like a real 640x480 webcam's MJPEG (~54 kB at quality 80), so the
    decode cost is realistic rather than that of a flat test card.
    """
    if width_px < CODE_BITS * 8 or height_px < MARKER_ROWS[1] + 8:
        raise ValueError(
            f"frame {width_px}x{height_px} too small for the index code (min {CODE_BITS * 8}x{MARKER_ROWS[1] + 8})"
        )
    img = (_scene(width_px, height_px, camera) if scene is None else scene).copy()
    phase = 2 * math.pi * index / 50.0
    sigma = height_px / 16
    cx = width_px * (0.5 + 0.35 * math.cos(phase))
    cy = height_px * (0.5 + 0.3 * math.sin(phase))
    x0, x1 = max(0, int(cx - 4 * sigma)), min(width_px, int(cx + 4 * sigma))
    y0, y1 = max(0, int(cy - 4 * sigma)), min(height_px, int(cy + 4 * sigma))
    y, x = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    blob = 90 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sigma**2))
    img[y0:y1, x0:x1, 0] += blob
    img[y0:y1, x0:x1, 2] += blob * 0.3
    img = np.clip(img, 0, 255).astype(np.uint8)
    block = width_px // CODE_BITS
    code = index % (1 << CODE_BITS)
    for bit in range(CODE_BITS):
        on = (code >> (CODE_BITS - 1 - bit)) & 1
        img[:CODE_ROWS, bit * block : (bit + 1) * block] = 255 if on else 0
    img[MARKER_ROWS[0] : MARKER_ROWS[1], MARKER_COLS[0] : MARKER_COLS[1]] = (255, 0, 0)
    return img


def decode_frame_index(image_rgb: np.ndarray) -> int:
    """The 16-bit schedule index coded in a frame's top rows (any HWC uint8 image of this source)."""
    width = image_rgb.shape[1]
    block = width // CODE_BITS
    # The centre of each block, away from JPEG ringing at the block edges.
    rows = image_rgb[CODE_ROWS // 4 : 3 * CODE_ROWS // 4]
    code = 0
    for bit in range(CODE_BITS):
        patch = rows[:, bit * block + block // 4 : (bit + 1) * block - block // 4, 1]
        code = (code << 1) | int(patch.mean() > 127)
    return code


def red_marker_rgb(image: np.ndarray) -> tuple[float, float, float]:
    """Mean of the red marker block per channel (R, G, B in the image's channel order)."""
    m = image[MARKER_ROWS[0] + 4 : MARKER_ROWS[1] - 4, MARKER_COLS[0] + 4 : MARKER_COLS[1] - 4]
    return tuple(float(v) for v in m.reshape(-1, image.shape[2]).mean(axis=0))


@dataclass(frozen=True)
class SourceInfo:
    """What a reader needs to know about a running paced source."""

    # TCP port on 127.0.0.1.
    port: int
    # CLOCK_MONOTONIC time (s) at which frame 0 was scheduled.
    t0_s: float
    # Frame rate of the schedule.
    fps: float
    # Frame size in pixels.
    width_px: int
    height_px: int
    # Frames in the pre-encoded cycle (the index code is the schedule index modulo this).
    cycle: int
    # Process id of the helper (for stopping, pausing, killing it).
    pid: int

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}{STREAM_PATH}"

    def capture_time_s(self, code: int, now_s: float) -> float:
        """Scheduled send time of the latest frame at or before ``now_s`` whose code is ``code``.

        Exact for frames younger than one cycle (``cycle / fps`` seconds).
        """
        k_now = math.floor((now_s - self.t0_s) * self.fps + 1e-6)
        k = k_now - ((k_now - code) % self.cycle)
        return self.t0_s + k / self.fps


# ----------------------------------------------------------------------------------- the helper


def encode_cycle(width_px: int, height_px: int, cycle: int, quality: int, camera: int = 0) -> list[bytes]:
    """The pre-encoded JPEG frames of one cycle (frame ``i`` carries code ``i``)."""
    import cv2

    out = []
    scene = _scene(width_px, height_px, camera)
    for i in range(cycle):
        bgr = cv2.cvtColor(render_frame(i, width_px, height_px, camera, scene), cv2.COLOR_RGB2BGR)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise SourceError("JPEG encoding failed")
        out.append(buf.tobytes())
    return out


def _read_request(conn: socket.socket) -> bytes:
    conn.settimeout(5.0)
    data = b""
    while b"\r\n\r\n" not in data and len(data) < 65536:
        chunk = conn.recv(4096)
        if not chunk:
            break
        data += chunk
    return data


def _serve_client(
    conn: socket.socket, frames: list[bytes], t0_s: float, fps: float, stop: threading.Event
) -> None:
    """Send frames on the shared absolute schedule until the client goes away."""
    with contextlib.closing(conn):
        try:
            request = _read_request(conn)
            if not request.startswith(b"GET "):
                return
            conn.settimeout(None)
            conn.sendall(
                (
                    "HTTP/1.0 200 OK\r\n"
                    f"Content-Type: multipart/x-mixed-replace; boundary={BOUNDARY}\r\n"
                    "Cache-Control: no-cache\r\nConnection: close\r\n\r\n"
                ).encode()
            )
            period = 1.0 / fps
            k = math.floor((time.monotonic() - t0_s) * fps) + 1
            while not stop.is_set():
                due = t0_s + k * period
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                jpeg = frames[k % len(frames)]
                head = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n".encode()
                conn.sendall(head + jpeg + b"\r\n")
                # Skip what was missed (slow client, paused helper): the schedule, not the backlog.
                k = max(k + 1, math.floor((time.monotonic() - t0_s) * fps) + 1)
        except OSError:
            return  # client closed the connection


def serve(
    port: int, width_px: int, height_px: int, fps: float, quality: int, cycle: int, camera: int
) -> None:
    """Run the helper: bind 127.0.0.1:port, print the ready line (JSON), serve until SIGTERM."""
    frames = encode_cycle(width_px, height_px, cycle, quality, camera)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", port))
    sock.listen(8)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    t0_s = time.monotonic()
    ready = {
        "port": sock.getsockname()[1],
        "t0_s": t0_s,
        "fps": fps,
        "width_px": width_px,
        "height_px": height_px,
        "cycle": cycle,
        "pid": os.getpid(),
        "mean_jpeg_bytes": sum(map(len, frames)) / len(frames),
    }
    sys.stdout.write(json.dumps(ready) + "\n")
    sys.stdout.flush()
    sock.settimeout(0.2)
    while not stop.is_set():
        try:
            conn, _ = sock.accept()
        except TimeoutError:
            continue
        except OSError:
            break
        threading.Thread(target=_serve_client, args=(conn, frames, t0_s, fps, stop), daemon=True).start()
    sock.close()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m edgeflow.sensing.source", description=__doc__.splitlines()[0])
    p.add_argument("--port", type=int, default=0, help="TCP port on 127.0.0.1 (0: any free port)")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fps", type=float, default=10.0)
    p.add_argument("--quality", type=int, default=80, help="JPEG quality")
    p.add_argument("--cycle", type=int, default=100, help="frames in the pre-encoded cycle")
    p.add_argument("--camera", type=int, default=0, help="scene variant (one per camera)")
    a = p.parse_args(argv)
    serve(a.port, a.width, a.height, a.fps, a.quality, a.cycle, a.camera)


# ----------------------------------------------------------------------------------- the client


class PacedSource:
    """A running helper process (start with :meth:`start`, or use as a context manager).

    Args:
        width_px, height_px, fps: stream size and rate.
        camera: scene variant.
        quality: JPEG quality of the pre-encoded frames.
        cycle: pre-encoded frames (the index code's modulus).
        port: 0 for any free port; a fixed port lets a test restart a killed source in place.
        start_timeout_s: how long the helper may take to encode its cycle and print its ready line.
    """

    def __init__(
        self,
        width_px: int = 640,
        height_px: int = 480,
        fps: float = 10.0,
        *,
        camera: int = 0,
        quality: int = 80,
        cycle: int = 100,
        port: int = 0,
        start_timeout_s: float = 60.0,
    ) -> None:
        self.args = dict(
            width=width_px, height=height_px, fps=fps, camera=camera, quality=quality, cycle=cycle
        )
        self.port = port
        self.start_timeout_s = start_timeout_s
        self.proc: subprocess.Popen | None = None
        self.info: SourceInfo | None = None
        self.mean_jpeg_bytes = 0.0

    def start(self) -> SourceInfo:
        """Start the helper and wait (bounded) for its ready line."""
        self.launch()
        return self.wait_ready()

    def launch(self) -> None:
        """Start the helper process without waiting for it (see wait_ready)."""
        cmd = [sys.executable, "-m", "edgeflow.sensing.source", "--port", str(self.port)]
        for k, v in self.args.items():
            cmd += [f"--{k}", str(v)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def wait_ready(self) -> SourceInfo:
        """Wait (bounded by start_timeout_s) for the launched helper's ready line."""
        if self.proc is None:
            raise SourceError("paced source not launched")
        line = _readline_with_timeout(self.proc, self.start_timeout_s)
        if not line:
            err = ""
            if self.proc.poll() is not None:
                err = (self.proc.stderr.read() if self.proc.stderr else "").strip().splitlines()[-1:]
                err = f": {err[0]}" if err else ""
            self.stop()
            raise SourceError(f"paced source did not start within {self.start_timeout_s:.0f} s{err}")
        d = json.loads(line)
        self.port = d["port"]
        self.mean_jpeg_bytes = d["mean_jpeg_bytes"]
        self.info = SourceInfo(
            port=d["port"],
            t0_s=d["t0_s"],
            fps=d["fps"],
            width_px=d["width_px"],
            height_px=d["height_px"],
            cycle=d["cycle"],
            pid=d["pid"],
        )
        log.debug(
            "paced source up: %s (pid %d, %.0f B/frame)", self.info.url, self.info.pid, self.mean_jpeg_bytes
        )
        return self.info

    @property
    def url(self) -> str:
        if self.info is None:
            raise SourceError("paced source not started")
        return self.info.url

    def pause(self) -> None:
        """SIGSTOP the helper: connections stay open, bytes stop (a stalled camera)."""
        if self.proc is not None:
            self.proc.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        if self.proc is not None:
            self.proc.send_signal(signal.SIGCONT)

    def kill(self) -> None:
        """SIGKILL the helper: connections reset (an unplugged camera)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def stop(self) -> None:
        """Stop the helper (SIGTERM, then SIGKILL after 5 s)."""
        if self.proc is None:
            return
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGCONT)
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        for f in (self.proc.stdout, self.proc.stderr):
            if f is not None:
                f.close()
        self.proc = None

    def __enter__(self) -> PacedSource:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _readline_with_timeout(proc: subprocess.Popen, timeout_s: float) -> str:
    out: list[str] = []
    t = threading.Thread(
        target=lambda: out.append(proc.stdout.readline() if proc.stdout else ""), daemon=True
    )
    t.start()
    t.join(timeout_s)
    return out[0].strip() if out else ""


@contextlib.contextmanager
def paced_sources(
    n: int, width_px: int, height_px: int, fps: float, **kwargs: object
) -> Iterator[list[PacedSource]]:
    """Start ``n`` helpers (one per camera, distinct scenes) and stop them all on exit."""
    sources = [PacedSource(width_px, height_px, fps, camera=i, **kwargs) for i in range(n)]  # type: ignore[arg-type]
    try:
        for s in sources:
            s.launch()
        for s in sources:
            s.wait_ready()
        yield sources
    finally:
        for s in sources:
            s.stop()


if __name__ == "__main__":
    main()
