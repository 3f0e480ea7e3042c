"""What both capture backends share: LeRobot's camera API over a background reader thread that
keeps only the newest frame (latest-frame hand-off), reports stalls and disconnects, and reconnects.

The API is LeRobot's ``lerobot.cameras.Camera`` (``connect(warmup)``, ``read()``,
``async_read(timeout_ms)``, ``read_latest(max_age_ms)``, ``disconnect()``, ``is_connected``,
``fps``/``width``/``height``, context manager), matched by duck typing so this module needs no
LeRobot at import. It adds :meth:`ThreadedCamera.async_read_frame`, the control loop's hand-off:
the newest completed frame at once, as a :class:`Frame` with its capture timestamp and a ``stale``
flag, never waiting behind older frames.

Every wait is bounded: the reader's blocking read by ``stall_timeout_ms`` (or the backend's read
timeout), reconnects by ``connect_timeout_ms`` x ``reconnect_attempts``, ``disconnect()`` by a join
timeout. A subclass implements :meth:`_open`, :meth:`_grab` and :meth:`_close`.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from dataclasses import dataclass

import numpy as np

from edgeflow.core.errors import EdgeflowError
from edgeflow.sensing.config import CameraConfig

log = logging.getLogger(__name__)

# How long disconnect() waits for the reader thread (s); the reader's own waits are shorter.
_JOIN_TIMEOUT_S = 5.0


class CameraError(EdgeflowError, ConnectionError):
    """A camera that cannot be opened, or that failed for good (reconnects exhausted)."""


class CameraNotConnectedError(CameraError):
    """A read on a camera that is not connected (LeRobot: DeviceNotConnectedError)."""


class StreamEnded(Exception):
    """Raised by a backend's _grab when the source is gone (EOS, error, connection reset)."""


class CameraStatus(str, enum.Enum):
    """What the reader thread last saw."""

    DISCONNECTED = "disconnected"  # not connected (before connect, after disconnect)
    CONNECTING = "connecting"  # opening, or waiting to retry after a disconnect
    STREAMING = "streaming"  # frames arriving
    STALLED = "stalled"  # open, but no frame for stall_timeout_ms
    FAILED = "failed"  # reconnects exhausted; the reader has stopped


@dataclass(frozen=True)
class RawFrame:
    """What a backend's _grab returns."""

    # HWC uint8 in the configured colour mode.
    image: np.ndarray
    # CLOCK_MONOTONIC time (s) the frame was captured (the backend's best knowledge).
    capture_time_s: float
    # How long the blocking read that produced it took (ms), decode and conversion included.
    read_ms: float


@dataclass(frozen=True)
class Frame:
    """One handed-off frame."""

    # HWC uint8 in the configured colour mode (treat as read-only: it is shared until replaced).
    image: np.ndarray
    # Per-camera sequence number of the frame (1, 2, …; the same number means the same frame).
    index: int
    # CLOCK_MONOTONIC time (s) the frame was captured.
    capture_time_s: float
    # How long the reader's blocking read for this frame took (ms).
    read_ms: float
    # Age at hand-off (ms): now - capture_time_s.
    age_ms: float
    # Older than stale_after_ms, or the camera is not streaming (stalled, reconnecting, failed).
    stale: bool
    # The camera's status at hand-off.
    status: CameraStatus
    # CLOCK_MONOTONIC time (s) the reader made the frame available for hand-off (decoded, converted).
    published_s: float = 0.0


class ThreadedCamera:
    """Base of the capture backends (see the module docstring).

    Args:
        config: the camera section.
        name: a label for logs and errors.
        device: the device path or URL (overrides ``config.device``).
    """

    backend = ""

    def __init__(self, config: CameraConfig, name: str = "", device: str | None = None) -> None:
        self.config = config
        self.device = config.device if device is None else device
        self.name = name or self.device or config.source
        # LeRobot's Camera attributes.
        self.fps: int | None = config.fps
        self.width: int | None = config.width_px
        self.height: int | None = config.height_px
        self._lock = threading.Lock()
        self._new_frame = threading.Condition(self._lock)
        self._latest: RawFrame | None = None
        self._latest_index = 0
        self._latest_published_s = 0.0
        self._consumed_index = 0
        self._status = CameraStatus.DISCONNECTED
        self._last_frame_s = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: str = ""
        # Counters the reader keeps (for the bench and for health checks).
        self.stalls = 0
        self.disconnects = 0
        self.reconnects = 0

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"

    # ------------------------------------------------------------------ backend hooks

    def _open(self) -> None:
        """Open the source; raise CameraError (one line) if it cannot be opened."""
        raise NotImplementedError

    def _grab(self, timeout_s: float) -> RawFrame | None:
        """Block for the next frame up to ``timeout_s``; None on timeout; StreamEnded if gone."""
        raise NotImplementedError

    def _close(self) -> None:
        """Release the source (called from the reader thread, or after it ended); idempotent."""
        raise NotImplementedError

    # ------------------------------------------------------------------ LeRobot's API

    @property
    def is_connected(self) -> bool:
        """Connected and the reader thread running (it may be stalled or reconnecting)."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def status(self) -> CameraStatus:
        return self._status

    @property
    def error(self) -> str:
        """The last problem the reader reported (empty when none)."""
        return self._error

    @staticmethod
    def find_cameras() -> list[dict[str, str]]:
        """V4L2 devices on this machine (``/dev/video*``), as LeRobot's find_cameras lists them."""
        from pathlib import Path

        return [{"type": "v4l2", "id": str(p)} for p in sorted(Path("/dev").glob("video*"))]

    def connect(self, warmup: bool = True) -> None:
        """Open the source and start the reader; with ``warmup``, wait (bounded) for the first frame.

        Raises:
            CameraError: the source cannot be opened, or sends nothing within connect_timeout_ms.
        """
        if self.is_connected:
            raise CameraError(f"{self} is already connected")
        self._status = CameraStatus.CONNECTING
        self._error = ""
        try:
            self._open()
        except BaseException:
            self._status = CameraStatus.DISCONNECTED
            raise
        self._stop.clear()
        with self._lock:
            self._latest = None
            self._last_frame_s = time.monotonic()
        self._thread = threading.Thread(target=self._reader, name=f"camera-{self.name}", daemon=True)
        self._thread.start()
        if warmup:
            deadline = time.monotonic() + self.config.connect_timeout_ms / 1000
            with self._new_frame:
                while self._latest is None and self._status != CameraStatus.FAILED:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._new_frame.wait(left)
                got = self._latest is not None
            if not got:
                why = self._error or f"no frame within {self.config.connect_timeout_ms:.0f} ms"
                self.disconnect()
                raise CameraError(f"{self}: cannot capture from {self.device or self.config.source}: {why}")
        log.info("%s connected (%s, %dx%d @ %d fps)", self, self.backend, self.width, self.height, self.fps)

    def read(self) -> np.ndarray:
        """Block for the next new frame (up to connect_timeout_ms) and return it (LeRobot's read)."""
        self._check_connected()
        with self._new_frame:
            self._consumed_index = self._latest_index
        return self.async_read(timeout_ms=self.config.connect_timeout_ms)

    def async_read(self, timeout_ms: float = 200) -> np.ndarray:
        """The newest frame not yet returned, waiting up to ``timeout_ms`` for one (LeRobot's contract).

        Raises:
            TimeoutError: no new frame within ``timeout_ms`` (stalled or disconnected camera).
        """
        self._check_connected()
        deadline = time.monotonic() + timeout_ms / 1000
        with self._new_frame:
            while self._latest_index == self._consumed_index or self._latest is None:
                left = deadline - time.monotonic()
                if left <= 0 or not self.is_connected:
                    raise TimeoutError(
                        f"{self}: no new frame within {timeout_ms:.0f} ms (status {self._status.value})"
                    )
                self._new_frame.wait(left)
            self._consumed_index = self._latest_index
            return self._latest.image

    def async_read_frame(self, timeout_ms: float = 200) -> Frame:
        """The control loop's hand-off: the newest completed frame now, flagged stale if it is old.

        Waits (up to ``timeout_ms``) only while no frame has arrived yet. Never queues: a frame
        that was superseded before this call is gone.

        Raises:
            TimeoutError: no frame has ever arrived within ``timeout_ms``.
        """
        self._check_connected()
        with self._new_frame:
            if self._latest is None:
                deadline = time.monotonic() + timeout_ms / 1000
                while self._latest is None:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise TimeoutError(
                            f"{self}: no frame within {timeout_ms:.0f} ms (status {self._status.value})"
                        )
                    self._new_frame.wait(left)
            raw, index, status, published = (
                self._latest,
                self._latest_index,
                self._status,
                self._latest_published_s,
            )
            self._consumed_index = index
        age_ms = (time.monotonic() - raw.capture_time_s) * 1000
        stale = age_ms > self.config.stale_after_ms or status != CameraStatus.STREAMING
        return Frame(raw.image, index, raw.capture_time_s, raw.read_ms, age_ms, stale, status, published)

    def read_latest(self, max_age_ms: int = 500) -> np.ndarray:
        """The newest frame without waiting (LeRobot's peek).

        Raises:
            RuntimeError: no frame yet.  TimeoutError: the newest frame is older than ``max_age_ms``.
        """
        self._check_connected()
        with self._lock:
            raw = self._latest
        if raw is None:
            raise RuntimeError(f"{self} has not captured any frames yet")
        age_ms = (time.monotonic() - raw.capture_time_s) * 1000
        if age_ms > max_age_ms:
            raise TimeoutError(f"{self}: latest frame is {age_ms:.0f} ms old (max {max_age_ms} ms)")
        return raw.image

    def disconnect(self) -> None:
        """Stop the reader and release the source (bounded: never waits more than a few seconds)."""
        thread = self._thread
        self._stop.set()
        # The reader owns the source and releases it on its way out (releasing an OpenCV capture
        # under a blocked read from another thread is not safe); its waits are all bounded.
        if thread is not None and thread.is_alive():
            thread.join(_JOIN_TIMEOUT_S)
            if thread.is_alive():
                log.warning(
                    "%s: reader thread still blocked after %.0f s; left as a daemon", self, _JOIN_TIMEOUT_S
                )
        else:
            self._safe_close()
        self._thread = None
        self._status = CameraStatus.DISCONNECTED
        with self._new_frame:
            self._new_frame.notify_all()

    def __enter__(self) -> ThreadedCamera:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()

    # ------------------------------------------------------------------ the reader thread

    def _check_connected(self) -> None:
        if not self.is_connected:
            why = f" ({self._error})" if self._error else ""
            raise CameraNotConnectedError(f"{self} is not connected{why}; call connect() first")

    def _set_status(self, status: CameraStatus, why: str = "") -> None:
        if status == self._status:
            return
        if why:
            self._error = why
        level = logging.INFO if status == CameraStatus.STREAMING else logging.WARNING
        log.log(level, "%s: %s%s", self, status.value, f" ({why})" if why else "")
        with self._new_frame:
            self._status = status
            self._new_frame.notify_all()

    def _reader(self) -> None:
        cfg = self.config
        # Poll at least every 200 ms so a stop request and a stall are both noticed quickly.
        poll_s = min(cfg.stall_timeout_ms / 1000, 0.2)
        try:
            self._read_until_stopped(poll_s)
        except Exception as exc:  # a backend bug must not leave a silently dead camera behind
            log.exception("%s: reader thread crashed", self)
            self._set_status(CameraStatus.FAILED, f"reader crashed: {type(exc).__name__}: {exc}")
        finally:
            self._safe_close()
        if self._status != CameraStatus.FAILED:
            self._status = CameraStatus.DISCONNECTED

    def _read_until_stopped(self, poll_s: float) -> None:
        cfg = self.config
        opened = True
        while not self._stop.is_set():
            if not opened:
                opened = self._reconnect()
                if not opened:
                    break
                continue
            try:
                raw = self._grab(poll_s)
            except StreamEnded as exc:
                if self._stop.is_set():
                    break
                self.disconnects += 1
                self._set_status(CameraStatus.CONNECTING, f"disconnected: {exc}")
                self._safe_close()
                opened = False
                continue
            now = time.monotonic()
            if raw is None:
                silent_ms = (now - self._last_frame_s) * 1000
                if silent_ms >= cfg.stall_timeout_ms and self._status == CameraStatus.STREAMING:
                    self.stalls += 1
                    self._set_status(CameraStatus.STALLED, f"no frame for {silent_ms:.0f} ms")
                if cfg.reconnect_after_stall_ms and silent_ms >= cfg.reconnect_after_stall_ms:
                    self.disconnects += 1
                    self._set_status(CameraStatus.CONNECTING, f"stalled {silent_ms:.0f} ms: reconnecting")
                    self._safe_close()
                    opened = False
                continue
            with self._new_frame:
                self._latest = raw
                self._latest_index += 1
                self._latest_published_s = now
                self._last_frame_s = now
                self._new_frame.notify_all()
            if self._status != CameraStatus.STREAMING:
                self._set_status(CameraStatus.STREAMING)

    def _reconnect(self) -> bool:
        cfg = self.config
        for attempt in range(1, cfg.reconnect_attempts + 1):
            if self._stop.wait(cfg.reconnect_interval_ms / 1000):
                return False
            try:
                self._open()
            except CameraError as exc:
                log.warning("%s: reconnect %d/%d failed: %s", self, attempt, cfg.reconnect_attempts, exc)
                self._error = str(exc)
                continue
            self.reconnects += 1
            with self._lock:
                self._last_frame_s = time.monotonic()
            log.info("%s: reconnected (attempt %d)", self, attempt)
            return True
        self._set_status(
            CameraStatus.FAILED, f"gave up after {cfg.reconnect_attempts} reconnect attempts: {self._error}"
        )
        return False

    def _safe_close(self) -> None:
        try:
            self._close()
        except Exception as exc:
            log.warning("%s: error while closing: %s", self, exc)
