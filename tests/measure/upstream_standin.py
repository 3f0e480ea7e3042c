"""Stand-in for the pipeline upstream of fidelity/benchmark (collect → … → build-engine), for the
minimal DVC pipeline of the sweep test: a tiny LeRobotDataset (LeRobot's API), a random-weight ACT
checkpoint in LeRobot's layout, and its real export, MinMax calibration and fp32/fp16/int8 ORT engines
(edgeflow.export / edgeflow.engines' own functions). It reads ``policy.act`` (what train reads), and
appends a line to $EDGEFLOW_TEST_TRAIN_LOG every time it runs, so a test can count trainings.

    python upstream_standin.py
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import yaml

CAMERAS = ("top",)
H, W, DIM, EPISODES, FRAMES = 24, 32, 14, 2, 8


def make_dataset(art: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rng = np.random.default_rng(0)
    names = [f"j{i}" for i in range(DIM)]
    features = {
        "observation.state": {"dtype": "float32", "shape": (DIM,), "names": names},
        "action": {"dtype": "float32", "shape": (DIM,), "names": names},
    }
    for cam in CAMERAS:
        features[f"observation.images.{cam}"] = {
            "dtype": "image",
            "shape": (H, W, 3),
            "names": ["height", "width", "channels"],
        }
    ds = LeRobotDataset.create(
        repo_id="edgeflow/standin",
        fps=10,
        features=features,
        root=art / "collect" / "dataset",
        robot_type="sim_aloha",
        use_videos=False,
    )
    acts = []
    for _ in range(EPISODES):
        phase = rng.uniform(0, 2 * np.pi, DIM)
        for t in range(FRAMES):
            state = np.sin(phase + 0.2 * t).astype(np.float32)
            action = np.sin(phase + 0.2 * (t + 1)).astype(np.float32)
            frame = {"observation.state": state, "action": action, "task": "standin"}
            for cam in CAMERAS:
                frame[f"observation.images.{cam}"] = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            ds.add_frame(frame)
            acts.append(action)
        ds.save_episode()
    ds.finalize()
    a = np.stack(acts)
    (art / "dataset").mkdir(parents=True, exist_ok=True)
    (art / "dataset" / "split.json").write_text(json.dumps({"train_episodes": [0], "heldout_episodes": [1]}))
    st = {
        "min": a.min(0).tolist(),
        "max": a.max(0).tolist(),
        "mean": a.mean(0).tolist(),
        "std": a.std(0).tolist(),
    }
    (art / "dataset" / "stats.json").write_text(json.dumps({"action": st, "observation.state": st}))


def main() -> None:
    from edgeflow.export.sizes import ModelSize
    from edgeflow.measure.acceptance import build_all

    params = yaml.safe_load(Path("params.yaml").read_text())
    chunk = (
        int(params["policy"]["act"].get("chunk_size", 10))
        if params["policy"]["act"].get("chunk_size")
        else 10
    )
    log = os.environ.get("EDGEFLOW_TEST_TRAIN_LOG")
    if log:
        with open(log, "a") as f:
            f.write(f"train ran in {os.getcwd()}\n")
    art = Path("artifacts")
    for d in ("collect", "dataset", "train", "export-onnx", "calibrate", "build-engine"):
        shutil.rmtree(art / d, ignore_errors=True)
    make_dataset(art)
    size = ModelSize(H, W, 32, 64, min(chunk, 10), DIM, n_encoder_layers=1, cameras=CAMERAS)
    build_all(
        art / ".standin",
        size,
        frames=0,
        calib_samples=2,
        seed=0,
        layout={
            "checkpoint": art / "train" / "act" / "pretrained_model",
            "export": art / "export-onnx",
            "calibrate": art / "calibrate",
            "engines": art / "build-engine",
        },
    )
    shutil.rmtree(art / ".standin", ignore_errors=True)
    # bf16: the CPU's half type, OpenVINO only, where the CPU has AMX-BF16 / AVX512-BF16; elsewhere the
    # record build-engine@bf16 writes on such a CPU (the stages after it carry it through)
    from edgeflow.core.artifacts import read_json, write_json
    from edgeflow.engines.build import BuildEngineConfig, build_engine, unsupported_engine
    from edgeflow.engines.manifest import UNSUPPORTED_JSON

    unsupported = unsupported_engine("openvino", "bf16")
    if unsupported is not None:
        (art / "build-engine" / "bf16").mkdir(parents=True, exist_ok=True)
        write_json(art / "build-engine" / "bf16" / UNSUPPORTED_JSON, unsupported.to_json())
        return
    build_engine(
        art / "export-onnx" / "model.onnx",
        "bf16",
        art / "build-engine" / "bf16",
        export=read_json(art / "export-onnx" / "export.json"),
        cfg=BuildEngineConfig(backend="openvino"),
        calib_dir=art / "calibrate",
    )


if __name__ == "__main__":
    from edgeflow.core.logging import setup_logging

    setup_logging()
    main()
