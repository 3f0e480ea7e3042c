"""The device-side promise (Python 3.10, no torch/lerobot/mlflow at import) and the LeRobot plug-in."""

from __future__ import annotations

import subprocess

import pytest

from edgeflow.core.optional import is_available
from tests.conftest import REPO

DEVICE_PY = REPO / ".venv-device/venv/bin/python"


@pytest.mark.skipif(not DEVICE_PY.exists(), reason="no Python 3.10 device env (make device-env)")
def test_sensing_runs_on_the_device_python_without_heavy_imports():
    code = (
        "import sys\n"
        "import edgeflow.sensing, edgeflow.sensing.bench, edgeflow.sensing.cli, edgeflow.sensing.monitor\n"
        "from edgeflow.sensing import CameraConfig, make_camera\n"
        "from edgeflow.sensing.source import PacedSource\n"
        "assert sys.version_info[:2] == (3, 10), sys.version\n"
        "heavy = [m for m in ('torch', 'lerobot', 'mlflow', 'hydra') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "with PacedSource(320, 240, 10, cycle=10) as s:\n"
        "    with make_camera(CameraConfig(backend='legacy', width_px=320, height_px=240), device=s.url) as cam:\n"
        "        assert cam.async_read_frame().image.shape == (240, 320, 3)\n"
        "print('ok')\n"
    )
    proc = subprocess.run(
        [str(DEVICE_PY), "-c", code],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        env={"PYTHONPATH": str(REPO / "src"), "PATH": "/usr/bin:/bin"},
    )
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]


@pytest.mark.skipif(
    not is_available("lerobot") or not is_available("gi"), reason="needs lerobot and PyGObject"
)
def test_lerobot_builds_edgeflow_cameras_from_its_own_config_factory(shared_source):
    from lerobot.cameras import Camera, make_cameras_from_configs

    import edgeflow.sensing.lerobot_camera as lc

    cams = make_cameras_from_configs(
        {
            "top": lc.EdgeflowGStreamerCameraConfig(
                device=shared_source.url, source="http_mjpeg", fps=10, width=640, height=480
            ),
            "left": lc.EdgeflowLegacyCameraConfig(
                device=shared_source.url, source="http_mjpeg", fps=10, width=640, height=480
            ),
        }
    )
    assert {k: c.config.type for k, c in cams.items()} == {
        "top": "edgeflow_gstreamer",
        "left": "edgeflow_legacy",
    }
    for cam in cams.values():
        assert isinstance(cam, Camera)
        with cam:
            assert cam.is_connected
            assert cam.async_read(timeout_ms=1000).shape == (480, 640, 3)
            assert not cam.async_read_frame().stale
        assert not cam.is_connected
