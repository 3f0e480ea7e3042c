"""Tiny real datasets, collected once per session with the real simulator and LeRobot's writer."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from edgeflow.core.sections import BaseConfig, PathsConfig, TaskConfig
from edgeflow.data.collect import collect_sim
from edgeflow.data.config import CollectConfig, CollectStageConfig, DatasetConfig, DatasetStageConfig
from edgeflow.sim import RenderConfig
from tests.conftest import sim_task_config


def tiny_task(**kw) -> TaskConfig:
    return sim_task_config(**{"cameras": ["top", "left_wrist"], **kw})


def collect_cfg(
    artifacts: Path, *, episodes: int = 3, use_videos: bool = False, **task_kw
) -> CollectStageConfig:
    return CollectStageConfig(
        base=BaseConfig(profile="smoke", seed=0, experiment="edgeflow-tests"),
        paths=PathsConfig(artifacts=str(artifacts)),
        task=tiny_task(**task_kw),
        collect=CollectConfig(
            episodes=episodes, keep_failed=True, workers=1, use_videos=use_videos, render=RenderConfig()
        ),
    )


def dataset_cfg(artifacts: Path, **task_kw) -> DatasetStageConfig:
    return DatasetStageConfig(
        base=BaseConfig(profile="smoke", seed=0, experiment="edgeflow-tests"),
        paths=PathsConfig(artifacts=str(artifacts)),
        task=tiny_task(**task_kw),
        dataset=DatasetConfig(heldout_fraction=0.34, min_heldout_episodes=1),
    )


def _collect(tmp: Path, use_videos: bool) -> Path:
    out = tmp / "collect"
    out.mkdir(parents=True)
    collect_sim(collect_cfg(tmp, use_videos=use_videos), out)
    return out


@pytest.fixture(scope="session")
def collected_png(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """artifacts/collect of 3 episodes × 10 frames, 2 cameras at 32x24, PNG frames."""
    return _collect(tmp_path_factory.mktemp("png"), use_videos=False)


@pytest.fixture(scope="session")
def collected_video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same, with the cameras stored as video."""
    return _collect(tmp_path_factory.mktemp("video"), use_videos=True)


@pytest.fixture
def artifacts_from(tmp_path: Path):
    """Copy a collected folder into a fresh artifacts/ (so a test may corrupt it)."""

    def make(collected: Path) -> Path:
        artifacts = tmp_path / "artifacts"
        shutil.copytree(collected, artifacts / "collect")
        return artifacts

    return make
