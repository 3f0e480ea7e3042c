"""A tiny real LeRobotDataset + split/stats + a random small ACT checkpoint laid out like the pipeline's
artifacts (collect, dataset, train, select), for stage-level tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.engines.conftest import ACT_SMALL


def make_tiny_dataset(root: Path, episodes: int = 3, frames: int = 6, seed: int = 0) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.state": {"dtype": "float32", "shape": (14,), "names": None},
        "action": {"dtype": "float32", "shape": (14,), "names": None},
        "observation.images.top": {
            "dtype": "image",
            "shape": (48, 64, 3),
            "names": ["height", "width", "channels"],
        },
    }
    ds = LeRobotDataset.create(repo_id="local/tiny", fps=10, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(seed)
    for _ in range(episodes):
        for _ in range(frames):
            ds.add_frame(
                {
                    "observation.state": rng.normal(0, 0.3, 14).astype(np.float32),
                    "action": rng.normal(0, 0.3, 14).astype(np.float32),
                    "observation.images.top": rng.integers(0, 256, (48, 64, 3), dtype=np.uint8),
                    "task": "tiny",
                }
            )
        ds.save_episode()
    ds.finalize()


@pytest.fixture(scope="module")
def pipeline_artifacts(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from edgeflow.core.artifacts import write_json
    from edgeflow.export.checkpoint import make_random_checkpoint, synthetic_stats

    arts = tmp_path_factory.mktemp("arts")
    make_tiny_dataset(arts / "collect" / "dataset")
    stats = synthetic_stats(14, 14, ["top"])
    write_json(arts / "dataset" / "split.json", {"train_episodes": [0, 1], "heldout_episodes": [2]})
    write_json(
        arts / "dataset" / "stats.json",
        {
            k: {s: v.tolist() for s, v in d.items()}
            for k, d in stats.items()
            if not k.startswith("observation.images")
        },
    )
    make_random_checkpoint(
        arts / "train" / "act" / "pretrained_model",
        cameras=["top"],
        height_px=48,
        width_px=64,
        state_dim=14,
        action_dim=14,
        stats=stats,
        **ACT_SMALL,
    )
    write_json(arts / "select" / "selected.json", _selected_act())
    return arts


def _selected_act() -> dict:
    """select's selected.json choosing act (judged on a flat curve, 9/10 held-out successes)."""
    from edgeflow.training.select import SelectConfig, decide, judge
    from tests.training.results_fixtures import select_result

    cfg = SelectConfig()
    flat = {"flattened": True, "relative_drop": 0.0, "why": "flat"}
    memory = {"weights_mb": 50.0, "activation_peak_mb": 20.0, "inference_mb": 70.0}
    cands = {"act": judge("act", 0.9, 9, 10, flat, memory, cfg)}
    return select_result(decide(cands, cfg.allow_unqualified), cands, cfg).to_json()
