"""Fixtures for training/select tests: a smoke-profile params file pointed at tmp, a synthetic dataset
laid out as the collect/dataset stages lay it out, and both policies trained once per session."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
import yaml

from edgeflow.params.compose import compose_params

REPO = Path(__file__).resolve().parents[2]
TEST_OVERRIDES = (
    "task.cameras=[top]",
    "task.image_height_px=32",
    "task.image_width_px=32",
    "task.episode_length_s=0.4",
    "policy.act.steps=6",
    "policy.diffusion.steps=6",
    "train.log_every_steps=2",
    "train.checkpoint_every_steps=3",
    "train.torch_threads=1",
)


def smoke_params(root: Path, *overrides: str) -> Path:
    """Compose the smoke profile with every path under ``root``; returns the params file."""
    text = compose_params(
        ["profile=smoke", f"paths.artifacts={root / 'artifacts'}", *overrides], conf_dir=REPO / "conf"
    )
    path = root / "params.yaml"
    path.write_text(text)
    return path


@pytest.fixture(scope="session")
def smoke_project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tmp root with params.yaml (smoke), a synthetic LeRobotDataset at artifacts/collect/dataset
    and split/stats at artifacts/dataset/, matching the smoke task's cameras and image size."""
    from tests.training.synthetic import make_synthetic_dataset

    root = tmp_path_factory.mktemp("smoke")
    # One small camera, a few steps, one thread: the test machine is 2 shared cores.
    params = yaml.safe_load(smoke_params(root, *TEST_OVERRIDES).read_text())
    task = params["task"]
    scratch = root / "scratch"
    make_synthetic_dataset(
        scratch,
        episodes=3,
        frames=30,
        cameras=tuple(task["cameras"]),
        height=task["image_height_px"],
        width=task["image_width_px"],
        fps=task["record_fps"],
    )
    art = root / "artifacts"
    (art / "collect").mkdir(parents=True)
    (scratch / "dataset").rename(art / "collect" / "dataset")
    (scratch / "split").rename(art / "dataset")
    return root


@pytest.fixture(scope="session")
def trained(smoke_project: Path) -> Path:
    """Both policies trained by the real train stage (smoke sizes); returns the artifacts folder."""
    from edgeflow.core.config import load_stage_config
    from edgeflow.training.config import TrainStageConfig
    from edgeflow.training.train import train_stage

    params = smoke_project / "params.yaml"
    cfg = load_stage_config(TrainStageConfig, params)
    for name in ("act", "diffusion"):
        train_stage(cfg, argparse.Namespace(params=str(params), policy=name))
    return smoke_project / "artifacts"
