"""Both backends on a real live paced MJPEG source: what they hand out, latest-frame semantics, and
disconnect (SIGKILL the source) and stall (SIGSTOP it) detected within bounded time, never a hang."""

from __future__ import annotations

import time

import pytest

from edgeflow.sensing import CameraConfig, CameraError, CameraStatus, make_camera
from edgeflow.sensing.camera import CameraNotConnectedError
from edgeflow.sensing.source import PacedSource, decode_frame_index, red_marker_rgb
from tests.sensing.conftest import backend_params

# Short timeouts so the fault tests finish in seconds; every bound below derives from them.
FAST = dict(
    stale_after_ms=250.0,
    stall_timeout_ms=500.0,
    connect_timeout_ms=1500.0,
    reconnect_attempts=6,
    reconnect_interval_ms=200.0,
    reconnect_after_stall_ms=0.0,
)


def _camera(backend: str, url: str, **overrides):
    return make_camera(
        CameraConfig(backend=backend, **{**FAST, **overrides}), name=f"test-{backend}", device=url
    )


def _wait_for(pred, timeout_s: float, step_s: float = 0.02) -> float | None:
    """Seconds until pred() held, or None if it did not within timeout_s."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return time.monotonic() - t0
        time.sleep(step_s)
    return None


def _true_age_ms(src: PacedSource, image) -> float:
    now = time.monotonic()
    return (now - src.info.capture_time_s(decode_frame_index(image), now)) * 1000


@pytest.mark.parametrize("backend", backend_params())
def test_hands_out_fresh_rgb_frames_at_the_configured_size(backend, shared_source):
    with _camera(backend, shared_source.url) as cam:
        assert cam.status == CameraStatus.STREAMING
        f = cam.async_read_frame()
        assert f.image.shape == (480, 640, 3) and f.image.dtype.name == "uint8"
        r, g, b = red_marker_rgb(f.image)
        assert r > 200 and g < 60 and b < 60, f"channel order is not RGB: marker {r:.0f},{g:.0f},{b:.0f}"
        # The capture timestamp agrees with the source's schedule, and the frame is fresh.
        assert not f.stale and 0 <= f.age_ms < 250
        assert _true_age_ms(shared_source, f.image) < 250
        # LeRobot's blocking read and async_read give successive new frames.
        codes = [decode_frame_index(cam.read()) for _ in range(3)]
        assert len(set(codes)) == 3
        img = cam.async_read(timeout_ms=500)
        assert img.shape == (480, 640, 3)


@pytest.mark.parametrize("backend", backend_params())
def test_latest_frame_hand_off_never_serves_a_queue_of_old_frames(backend, shared_source):
    with _camera(backend, shared_source.url) as cam:
        first = cam.async_read_frame()
        time.sleep(1.2)  # 12 frames arrive while nobody reads
        f = cam.async_read_frame()
        # The newest frame, not the one after `first`: at most ~one period (plus decode) old.
        assert _true_age_ms(shared_source, f.image) < 200
        assert f.index - first.index >= 9
        # Hand-off is immediate when a frame exists (generous bound: a loaded 2-core machine).
        t0 = time.monotonic()
        for _ in range(20):
            cam.async_read_frame()
        assert (time.monotonic() - t0) / 20 < 0.02
        # async_read (LeRobot semantics) does not return the same frame twice.
        a = cam.async_read(timeout_ms=500)
        b = cam.async_read(timeout_ms=500)
        assert decode_frame_index(a) != decode_frame_index(b)


@pytest.mark.parametrize("backend", backend_params())
def test_killed_source_is_detected_and_the_camera_reconnects(backend, own_source):
    # A reconnect budget (~15 s) that outlasts restarting the helper on a loaded machine.
    cam = _camera(backend, own_source.url, reconnect_attempts=60, reconnect_interval_ms=250.0)
    cam.connect()
    try:
        own_source.kill()
        # Detected: frames flagged stale and the reader reports the disconnect, within ~1 s.
        assert _wait_for(lambda: cam.async_read_frame().stale, 1.5) is not None
        assert _wait_for(lambda: cam.status != CameraStatus.STREAMING, 1.5) is not None
        assert cam.disconnects >= 1
        # LeRobot's async_read times out instead of hanging.
        t0 = time.monotonic()
        with pytest.raises((TimeoutError, CameraError)):
            cam.async_read(timeout_ms=300)
        assert time.monotonic() - t0 < 1.0
        # The camera comes back once the source does (same port), within its reconnect budget.
        own_source.start()
        assert _wait_for(lambda: cam.status == CameraStatus.STREAMING, 15.0) is not None, cam.error
        assert cam.reconnects >= 1
        assert _wait_for(lambda: not cam.async_read_frame().stale, 2.0) is not None
    finally:
        t0 = time.monotonic()
        cam.disconnect()
        assert time.monotonic() - t0 < 6.0


@pytest.mark.parametrize("backend", backend_params())
def test_stalled_source_is_flagged_stale_and_recovers(backend, own_source):
    cam = _camera(backend, own_source.url)
    cam.connect()
    try:
        own_source.pause()  # SIGSTOP: the connection stays open, bytes stop
        t_stale = _wait_for(lambda: cam.async_read_frame().stale, 1.5)
        assert t_stale is not None and t_stale < 1.0
        # The reader reports it (stalled, or reconnecting for OpenCV whose read timed out).
        assert _wait_for(lambda: cam.status != CameraStatus.STREAMING, 2.0) is not None
        assert cam.stalls >= 1
        time.sleep(0.5)
        own_source.resume()
        assert _wait_for(lambda: not cam.async_read_frame().stale, 8.0) is not None, cam.error
        assert cam.status == CameraStatus.STREAMING
    finally:
        own_source.resume()
        t0 = time.monotonic()
        cam.disconnect()
        assert time.monotonic() - t0 < 6.0


@pytest.mark.parametrize("backend", backend_params())
def test_a_source_that_never_returns_ends_in_failed_with_bounded_attempts(backend, own_source):
    cam = _camera(backend, own_source.url, reconnect_attempts=2, connect_timeout_ms=500.0)
    cam.connect()
    try:
        own_source.kill()
        # 2 attempts x (200 ms pause + <= 500 ms open) after detection: well inside 5 s.
        assert _wait_for(lambda: cam.status == CameraStatus.FAILED, 5.0) is not None
        assert "gave up after 2 reconnect attempts" in cam.error
        with pytest.raises(CameraNotConnectedError, match="not connected"):
            cam.async_read_frame()
    finally:
        cam.disconnect()


@pytest.mark.parametrize("backend", backend_params())
def test_connect_to_nothing_is_a_one_line_error_within_the_connect_timeout(backend):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cam = _camera(backend, f"http://127.0.0.1:{port}/stream.mjpg")
    t0 = time.monotonic()
    with pytest.raises(CameraError) as exc:
        cam.connect()
    assert time.monotonic() - t0 < 4.0
    assert "\n" not in str(exc.value) and f"127.0.0.1:{port}" in str(exc.value)
    assert not cam.is_connected
