"""camera-bench: bad configuration fails in one line with nothing written; a short real bench of both
backends; the stage end to end (metrics.json, runs.json, CPU trace, MLflow) and the comparison table."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import yaml

from edgeflow.core.config import from_dict, load_stage_config
from edgeflow.core.errors import ConfigError
from edgeflow.params.compose import compose_params
from edgeflow.sensing import CameraConfig, CameraError, make_camera
from edgeflow.sensing.bench import (
    CameraBenchConfig,
    CameraBenchStageConfig,
    comparison_table,
    run_camera_bench,
)
from edgeflow.sensing.gstreamer import pipeline_description
from edgeflow.sensing.results import CameraBenchResult
from tests.conftest import REPO, run_cmd
from tests.sensing.conftest import needs_gi


@pytest.mark.parametrize(
    ("section", "message"),
    [
        ({"backend": "picamera"}, "backend='picamera' is not valid; valid: gstreamer, legacy"),
        ({"width_px": 0}, "width_px must be > 0, got 0"),
        ({"width_px": 641}, "must be even"),
        ({"height_px": "480"}, "camera.height_px: expected an integer"),
        ({"source": "usb"}, "source='usb' is not valid; valid: http_mjpeg, v4l2"),
        ({"source": "v4l2", "device": "video0"}, "must be a /dev/video* path"),
        ({"fpss": 10}, "camera.fpss: unknown key"),
    ],
)
def test_bad_camera_config_is_a_one_line_error(section, message):
    with pytest.raises(ConfigError) as exc:
        from_dict(CameraConfig, section, prefix="camera")
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_bad_bench_config_is_a_one_line_error():
    with pytest.raises(ConfigError, match="devices lists 1 entries for cameras=3"):
        from_dict(CameraBenchConfig, {"devices": ["/dev/video0"]}, prefix="camera_bench")
    with pytest.raises(ConfigError, match="backends='opencv' is not valid"):
        from_dict(CameraBenchConfig, {"backends": ["opencv"]}, prefix="camera_bench")


def test_legacy_backend_refuses_sources_it_cannot_read():
    with pytest.raises(CameraError, match="legacy cannot read source=test"):
        make_camera(CameraConfig(backend="legacy", source="test"))


def test_pipeline_strings_pin_size_and_rate_and_end_in_a_dropping_appsink():
    v4l2 = pipeline_description(CameraConfig(source="v4l2"), "/dev/video2")
    assert v4l2.startswith("v4l2src device=/dev/video2")
    assert "image/jpeg,width=640,height=480,framerate=10/1 ! jpegdec" in v4l2
    nvmm = pipeline_description(CameraConfig(source="jetson_nvmm"), "/dev/video0")
    assert "nvv4l2camerasrc" in nvmm and "video/x-raw(memory:NVMM)" in nvmm and "nvvidconv" in nvmm
    hw = pipeline_description(CameraConfig(source="jetson_mjpeg"), "/dev/video0")
    assert "nvv4l2decoder mjpeg=1" in hw
    for p in (v4l2, nvmm, hw):
        assert p.endswith("drop=true sync=false emit-signals=false enable-last-sample=false")
        assert "appsink name=sink max-buffers=2" in p


@needs_gi
def test_gstreamer_test_source_pipeline_runs():
    cfg = CameraConfig(source="test", width_px=320, height_px=240, fps=30)
    with make_camera(cfg, name="videotestsrc") as cam:
        f = cam.async_read_frame()
        assert f.image.shape == (240, 320, 3) and not f.stale


def _params(tmp_path: Path, *overrides: str) -> Path:
    params = tmp_path / "params.yaml"
    params.write_text(compose_params(["profile=smoke", *overrides], conf_dir=REPO / "conf"))
    return params


def test_stage_with_unknown_backend_exits_2_with_one_line_and_writes_nothing(tmp_path):
    params = _params(tmp_path)
    proc = run_cmd(
        [sys.executable, "-m", "edgeflow.sensing.stages.camera_bench", "--params", str(params), "picamera"],
        cwd=tmp_path,
        check=False,
        timeout=120,
    )
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert err == ["camera-bench: error: unknown camera backend 'picamera'; known: gstreamer, legacy"]
    assert not (tmp_path / "artifacts").exists()


def test_every_profile_loads_for_the_stage():
    for profile in ("smoke", "default", "paper"):
        cfg = load_stage_config(
            CameraBenchStageConfig,
            yaml.safe_load(compose_params([f"profile={profile}"], conf_dir=REPO / "conf")),
        )
        assert cfg.camera.width_px == 640 and cfg.camera.fps == 10 and cfg.camera_bench.cameras == 3
    paper = load_stage_config(
        CameraBenchStageConfig, yaml.safe_load(compose_params(["profile=paper"], conf_dir=REPO / "conf"))
    )
    assert (paper.camera_bench.frames_per_run, paper.camera_bench.runs) == (1800, 5)


@needs_gi
def test_stage_end_to_end_and_the_comparison_table(tmp_path):
    """gstreamer through the real stage script, legacy through the library; both on live paced
    sources; then the seed-layout table from the two. (MLflow is off here: a fresh SQLite store
    costs ~40 s on this machine; run_stage's MLflow side is tests/tracking's.)"""
    params = _params(
        tmp_path,
        "camera_bench.cameras=2",
        "camera_bench.frames_per_run=12",
        "camera_bench.runs=2",
        "camera_bench.warmup_frames=2",
        "camera_bench.sample_interval_ms=250",
    )
    run_cmd(
        [sys.executable, "-m", "edgeflow.sensing.stages.camera_bench", "--params", str(params), "gstreamer"],
        cwd=tmp_path,
        timeout=180,
        env={"EDGEFLOW_TRACKING": "0"},
    )
    out = tmp_path / "artifacts/camera-bench/gstreamer"
    assert sorted(p.name for p in out.iterdir()) == [
        "cpu_per_core.csv",
        "headline.json",
        "manifest.json",
        "metrics.json",
        "runs.json",
    ]
    metrics = json.loads((out / "metrics.json").read_text())["camera_bench"]
    assert metrics["frames_attempted"]["mean"] == 24 and metrics["runs"]["mean"] == 2
    # A live 10 fps source read by a 10 Hz loop: nearly every hand-off is a fresh frame.
    assert metrics["frames_received"]["mean"] >= 20
    assert metrics["handoff_ms"]["p95"]["mean"] < 20  # generous: shared 2-core machine
    assert 0 < metrics["frame_age_ms"]["mean"]["mean"] < 250
    # The blocking read waits for the next frame: about one period.
    assert 50 < metrics["pipeline_latency_ms"]["mean"]["mean"] < 200
    runs_json = json.loads((out / "runs.json").read_text())
    result = CameraBenchResult.from_json(runs_json)
    assert result.to_json() == runs_json and result.backend == "gstreamer" and len(result.runs or []) == 2
    # An older run read from metrics.json alone gives the same across-run means.
    older = CameraBenchResult.from_metrics({"camera_bench": metrics})
    assert {k: v["mean"] for k, v in older.summary.items()} == {
        k: v["mean"] for k, v in result.summary.items()
    }
    header = (out / "cpu_per_core.csv").read_text().splitlines()[0]
    assert header.startswith("t_s,cpu0,cpu1")

    bench = load_stage_config(CameraBenchStageConfig, yaml.safe_load(params.read_text()))
    legacy = run_camera_bench(CameraConfig(backend="legacy"), bench.camera_bench, progress=False)
    assert legacy["summary"]["frames_attempted"]["mean"] == 24
    assert legacy["summary"]["frames_received"]["mean"] >= 20
    table = comparison_table(legacy, {"camera_bench": metrics})
    assert "| Metric | Legacy (OpenCV) | GStreamer (appsink) | Delta |" in table
    row = next(line for line in table.splitlines() if line.startswith("| Frames attempted |"))
    assert row.split("|")[2].strip().startswith("24") and row.split("|")[4].strip().startswith("+0")
    assert "| Peak single-core CPU | 98.0 | 77.0 | -21.00 |" in table
    assert "Goals:" in table and "hand-off p95" in table
