"""The dataset stage on real collected data: split, stats, card, open_dataset, and bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from edgeflow.core.errors import DataError
from edgeflow.data.config import DatasetConfig
from edgeflow.data.dataset import dataset_stage, open_dataset, split_episodes

from .conftest import dataset_cfg

pytestmark = pytest.mark.sim

DATA = "collect/dataset/data/chunk-000/file-000.parquet"
EPISODES = "collect/dataset/meta/episodes/chunk-000/file-000.parquet"
INFO = "collect/dataset/meta/info.json"


def test_stage_writes_split_stats_card_and_metrics(collected_png, artifacts_from):
    artifacts = artifacts_from(collected_png)
    out = dataset_stage(dataset_cfg(artifacts))
    split = json.loads((out / "split.json").read_text())
    assert sorted(split["train_episodes"] + split["heldout_episodes"]) == [0, 1, 2]
    assert len(split["heldout_episodes"]) == 1 and not set(split["train_episodes"]) & set(
        split["heldout_episodes"]
    )
    stats = json.loads((out / "stats.json").read_text())
    table = pq.read_table(artifacts / DATA).to_pydict()
    rows = [i for i, e in enumerate(table["episode_index"]) if e in split["train_episodes"]]
    state = np.asarray(table["observation.state"], dtype=np.float64)[rows]
    for key, arr in (
        ("observation.state", state),
        ("action", np.asarray(table["action"], dtype=np.float64)[rows]),
    ):
        assert set(stats[key]) >= {"min", "max", "mean", "std"} and len(stats[key]["mean"]) == 14
        np.testing.assert_allclose(stats[key]["mean"], arr.mean(0), rtol=1e-9)
        np.testing.assert_allclose(stats[key]["std"], arr.std(0), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(stats[key]["min"], arr.min(0))
    card = (out / "card.md").read_text()
    for text in (
        "| episodes | 3 (train 2, held out 1) |",
        "| frames | 30 |",
        "| fps | 50 |",
        "top, left_wrist",
        "failed expert episodes kept",
    ):
        assert text in card
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["dataset"]["frames"] == 30 and metrics["dataset"]["train_frames"] == 20
    assert (out / "manifest.json").is_file()


def test_split_is_seeded_by_episode_and_keeps_one_for_training():
    cfg = DatasetConfig(heldout_fraction=0.2, min_heldout_episodes=1)
    a = split_episodes(list(range(20)), cfg, seed=0)
    assert a == split_episodes(list(range(20)), cfg, seed=0)
    assert a != split_episodes(list(range(20)), cfg, seed=1)
    assert len(a[1]) == 4 and sorted(a[0] + a[1]) == list(range(20))
    assert split_episodes([0], cfg, seed=0) == ([0], [])
    assert split_episodes([0, 1], DatasetConfig(heldout_fraction=0.9, min_heldout_episodes=5), 0)[0] != []


def test_open_dataset_gives_lerobot_frames_of_the_chosen_episodes(collected_png):
    ds = open_dataset(collected_png / "dataset", episodes=[1, 2])
    assert len(ds) == 20 and ds.fps == 50
    item = ds[0]
    assert tuple(item["observation.state"].shape) == (14,) and tuple(item["action"].shape) == (14,)
    assert tuple(item["observation.images.top"].shape) == (3, 24, 32)  # LeRobot gives CHW float
    assert int(item["episode_index"]) == 1
    with pytest.raises(DataError, match=r"episode 7 not in the dataset \(0\.\.2\)"):
        open_dataset(collected_png / "dataset", episodes=[7])


def _rewrite(path: Path, column: str, fn) -> None:
    table = pq.read_table(path)
    values = fn(table.column(column).to_pylist())
    i = table.schema.get_field_index(column)
    table = table.set_column(i, table.schema.field(i), pa.array(values, type=table.schema.field(i).type))
    pq.write_table(table, path)


def _nan_state(rows):
    rows[3][2] = float("nan")
    return rows


def _inf_action(rows):
    rows[5][0] = float("inf")
    return rows


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _drop_frames(artifacts: Path) -> None:
    path = artifacts / DATA
    table = pq.read_table(path)
    keep = [i for i in range(table.num_rows) if i not in (12, 13)]
    pq.write_table(table.take(keep), path)


def _empty(artifacts: Path) -> None:
    info = json.loads((artifacts / INFO).read_text())
    info["total_episodes"] = info["total_frames"] = 0
    (artifacts / INFO).write_text(json.dumps(info))


CASES = {
    "missing dataset": (
        lambda a: __import__("shutil").rmtree(a / "collect/dataset"),
        {},
        "dataset folder not found",
    ),
    "corrupt info.json": (
        lambda a: (a / INFO).write_text('{"fps": 50, "features": {'),
        {},
        "meta/info.json is corrupt",
    ),
    "truncated data parquet": (lambda a: _truncate(a / DATA), {}, "is corrupt or truncated"),
    "truncated episode table": (lambda a: _truncate(a / EPISODES), {}, "is corrupt or truncated"),
    "NaN in state": (
        lambda a: _rewrite(a / DATA, "observation.state", _nan_state),
        {},
        "observation.state has NaN/Inf (episode 0, frame 3)",
    ),
    "Inf in action": (lambda a: _rewrite(a / DATA, "action", _inf_action), {}, "action has NaN/Inf"),
    "wrong state dim": (
        None,
        {"state_dim": 12, "action_dim": 12},
        "'observation.state' has shape [14], the task expects [12]",
    ),
    "missing camera": (
        None,
        {"cameras": ["top", "left_wrist", "right_wrist"]},
        "feature 'observation.images.right_wrist' missing",
    ),
    "fps mismatch": (None, {"record_fps": 10}, "recorded at 50 fps, the task expects 10"),
    "image size mismatch": (
        None,
        {"image_height_px": 48, "image_width_px": 64},
        "has shape [24, 32, 3], the task expects [48, 64, 3]",
    ),
    "missing frames": (_drop_frames, {}, "episode 1 has 8 of 10 frames (missing e.g. [2, 3])"),
    "empty dataset": (_empty, {}, "the dataset is empty"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_dataset_is_one_line_error_and_writes_nothing(case, collected_png, artifacts_from):
    corrupt, task_kw, message = CASES[case]
    artifacts = artifacts_from(collected_png)
    if corrupt is not None:
        corrupt(artifacts)
    with pytest.raises(DataError) as exc:
        dataset_stage(dataset_cfg(artifacts, **task_kw))
    assert message in str(exc.value), str(exc.value)
    assert "\n" not in str(exc.value)
    assert not (artifacts / "dataset").exists()
    assert not list(artifacts.glob(".tmp-dataset-*"))


def test_video_dataset_validates_and_a_truncated_video_fails(collected_video, artifacts_from):
    artifacts = artifacts_from(collected_video)
    dataset_stage(dataset_cfg(artifacts))
    video = next((artifacts / "collect/dataset/videos/observation.images.top").rglob("*.mp4"))
    _truncate(video)
    (artifacts / "dataset").rename(artifacts / "dataset-before")
    with pytest.raises(DataError, match=r"videos/observation\.images\.top/.*\.mp4 is corrupt or truncated"):
        dataset_stage(dataset_cfg(artifacts))
    assert not (artifacts / "dataset").exists()
