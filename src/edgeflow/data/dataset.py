"""The ``dataset`` stage: validate the collected LeRobotDataset, split it, describe it.

Outputs (``artifacts/dataset/``, per DEVELOPING.md's contract):

- ``split.json``: ``train_episodes`` / ``heldout_episodes`` (seeded split by episode);
- ``stats.json``: per key ``observation.state`` / ``action``: ``min max mean std`` lists (one value
  per dimension) and ``count``, over the train episodes;
- ``card.md``: a small dataset card; ``metrics.json``; ``manifest.json``.

Validation reads the dataset's own files (LeRobot v3.0 layout: ``meta/info.json``, the episode
table, the data parquet files, the videos) and fails with one line naming the problem and the fix.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.artifacts import read_json, write_json
from edgeflow.core.errors import DataError
from edgeflow.core.optional import require
from edgeflow.core.policy import ACTION_KEY, STATE_KEY
from edgeflow.core.sections import TaskConfig
from edgeflow.data.config import DatasetConfig, DatasetStageConfig
from edgeflow.stage import StageContext, run_stage

log = logging.getLogger(__name__)

STAGE = "dataset"
SPLIT_FILE = "split.json"
STATS_FILE = "stats.json"
CARD_FILE = "card.md"
# Timestamps may drift from frame_index / fps by at most this (LeRobot's default tolerance_s).
TIMESTAMP_TOLERANCE_S = 1e-4


@dataclass
class DatasetSummary:
    """What validation learnt about a dataset."""

    root: Path
    fps: int
    # Episode index → number of frames.
    episode_lengths: dict[int, int]
    cameras: list[str]
    # State / action arrays of every frame, with their episode index.
    states: np.ndarray
    actions: np.ndarray
    episode_of_frame: np.ndarray
    use_videos: bool

    @property
    def frames(self) -> int:
        return int(sum(self.episode_lengths.values()))


def _fail(root: Path, what: str, fix: str) -> DataError:
    return DataError(f"{root}: {what}; {fix}")


RECOLLECT = "re-run collect (dvc repro -f collect)"


def _read_info(root: Path) -> dict[str, Any]:
    info_path = root / "meta" / "info.json"
    if not root.is_dir():
        raise _fail(root, "dataset folder not found", "run the collect stage first (dvc repro collect)")
    if not info_path.is_file():
        raise _fail(root, "meta/info.json missing: not a LeRobotDataset", RECOLLECT)
    try:
        info = json.loads(info_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise _fail(
            root, f"meta/info.json is corrupt ({exc.msg if hasattr(exc, 'msg') else exc})", RECOLLECT
        ) from exc
    for key in ("fps", "features", "total_episodes", "total_frames", "data_path"):
        if key not in info:
            raise _fail(root, f"meta/info.json lacks '{key}'", RECOLLECT)
    return info


def _read_parquet(path: Path, root: Path, columns: list[str] | None = None) -> Any:
    pq = require("pyarrow.parquet", "reading the dataset")
    import pyarrow as pa

    if not path.is_file():
        raise _fail(root, f"{path.relative_to(root)} missing", RECOLLECT)
    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise _fail(
            root,
            f"{path.relative_to(root)} is corrupt or truncated ({str(exc).splitlines()[0][:120]})",
            RECOLLECT,
        ) from exc


def _check_feature(root: Path, features: dict[str, Any], key: str, shape: tuple[int, ...], what: str) -> None:
    if key not in features:
        raise _fail(root, f"feature '{key}' missing ({what})", "collect with the same task config (task=…)")
    got = tuple(features[key].get("shape", ()))
    if got != shape:
        raise _fail(
            root,
            f"feature '{key}' has shape {list(got)}, the task expects {list(shape)}",
            "collect with the same task config, or fix task.state_dim/action_dim/image size",
        )


def validate_dataset(root: str | Path, task: TaskConfig) -> DatasetSummary:
    """Check a collected LeRobotDataset against ``task``; return what it holds.

    Raises a one-line DataError for: a missing or non-LeRobot folder, corrupt or truncated files,
    an empty dataset, an fps other than ``task.record_fps``, missing camera keys, wrong state,
    action or image dimensions, NaN/Inf in state or action, and missing or out-of-order frames.
    """
    root = Path(root)
    info = _read_info(root)
    features = info["features"]
    if int(info["fps"]) != task.record_fps:
        raise _fail(
            root,
            f"recorded at {info['fps']} fps, the task expects {task.record_fps}",
            "set task.record_fps to match or re-run collect",
        )
    if int(info["total_episodes"]) == 0 or int(info["total_frames"]) == 0:
        raise _fail(
            root, "the dataset is empty (0 episodes)", "collect at least one episode (collect.episodes)"
        )
    _check_feature(root, features, STATE_KEY, (task.state_dim,), "joint state")
    _check_feature(root, features, ACTION_KEY, (task.action_dim,), "action")
    for key in task.image_keys:
        _check_feature(root, features, key, (task.image_height_px, task.image_width_px, 3), "camera")
    use_videos = any(features[k].get("dtype") == "video" for k in task.image_keys)

    episodes_dir = root / "meta" / "episodes"
    ep_files = sorted(episodes_dir.glob("chunk-*/file-*.parquet"))
    if not ep_files:
        raise _fail(root, "meta/episodes/ holds no episode table", RECOLLECT)
    lengths: dict[int, int] = {}
    for f in ep_files:
        table = _read_parquet(f, root, ["episode_index", "length"]).to_pydict()
        lengths.update({int(e): int(n) for e, n in zip(table["episode_index"], table["length"], strict=True)})
    if len(lengths) != int(info["total_episodes"]):
        raise _fail(
            root,
            f"meta/episodes lists {len(lengths)} episodes, info.json says {info['total_episodes']}",
            RECOLLECT,
        )

    data_files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    if not data_files:
        raise _fail(root, "data/ holds no parquet files", RECOLLECT)
    cols = [STATE_KEY, ACTION_KEY, "episode_index", "frame_index", "timestamp"]
    states, actions, ep_idx, frame_idx, stamps = [], [], [], [], []
    for f in data_files:
        t = _read_parquet(f, root, cols)
        states.append(_matrix(t, STATE_KEY, task.state_dim, root, f))
        actions.append(_matrix(t, ACTION_KEY, task.action_dim, root, f))
        ep_idx.append(t.column("episode_index").to_numpy())
        frame_idx.append(t.column("frame_index").to_numpy())
        stamps.append(t.column("timestamp").to_numpy())
    s, a = np.concatenate(states), np.concatenate(actions)
    e, fi, ts = np.concatenate(ep_idx), np.concatenate(frame_idx), np.concatenate(stamps)
    for name, arr in ((STATE_KEY, s), (ACTION_KEY, a)):
        bad = ~np.isfinite(arr)
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise _fail(
                root,
                f"{name} has NaN/Inf (episode {int(e[row])}, frame {int(fi[row])})",
                "re-run collect; check the simulator or robot for the faulty joint",
            )
    for ep, n in sorted(lengths.items()):
        rows = e == ep
        got = np.sort(fi[rows])
        if len(got) != n or not np.array_equal(got, np.arange(n)):
            missing = sorted(set(range(n)) - set(got.tolist()))[:3]
            raise _fail(
                root, f"episode {ep} has {len(got)} of {n} frames (missing e.g. {missing})", RECOLLECT
            )
        order = np.argsort(fi[rows])
        drift = np.abs(ts[rows][order] - np.arange(n) / task.record_fps)
        if drift.max() > TIMESTAMP_TOLERANCE_S + 1e-6:
            raise _fail(
                root,
                f"episode {ep} timestamps are not frame_index / {task.record_fps} fps "
                f"(off by {drift.max():.4f} s)",
                "set task.record_fps to match or re-run collect",
            )
    if len(e) != int(info["total_frames"]):
        raise _fail(root, f"data holds {len(e)} frames, info.json says {info['total_frames']}", RECOLLECT)
    if use_videos:
        _check_videos(root, info, task, ep_files)
    else:
        _check_images(root, data_files, task)
    return DatasetSummary(
        root=root,
        fps=int(info["fps"]),
        episode_lengths=lengths,
        cameras=list(task.cameras),
        states=s,
        actions=a,
        episode_of_frame=e,
        use_videos=use_videos,
    )


def _matrix(table: Any, key: str, dim: int, root: Path, f: Path) -> np.ndarray:
    col = table.column(key)
    try:
        arr = np.asarray(col.to_pylist(), dtype=np.float64)
    except ValueError as exc:
        raise _fail(root, f"{f.relative_to(root)}: '{key}' rows have ragged lengths", RECOLLECT) from exc
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise _fail(
            root,
            f"{f.relative_to(root)}: '{key}' rows have {arr.shape[1:] or 'no'} values, "
            f"the task expects {dim}",
            "collect with the same task config",
        )
    return arr


def _check_images(root: Path, data_files: list[Path], task: TaskConfig) -> None:
    """Every camera column present; the first and last image of each file decodes at the task's size."""
    import io

    from PIL import Image

    for f in data_files:
        t = _read_parquet(f, root, task.image_keys)
        for key in task.image_keys:
            col = t.column(key)
            for i in (0, len(col) - 1):
                item = col[i].as_py()
                try:
                    img = (
                        Image.open(io.BytesIO(item["bytes"]))
                        if item.get("bytes")
                        else Image.open(root / item["path"])
                    )
                    size = img.size
                    img.load()
                except (OSError, ValueError, TypeError, KeyError) as exc:
                    raise _fail(
                        root, f"{f.relative_to(root)}: image '{key}' row {i} does not decode", RECOLLECT
                    ) from exc
                if size != (task.image_width_px, task.image_height_px):
                    raise _fail(
                        root,
                        f"image '{key}' is {size[0]}x{size[1]}, the task expects "
                        f"{task.image_width_px}x{task.image_height_px}",
                        "collect with the same task config",
                    )


def _check_videos(root: Path, info: dict[str, Any], task: TaskConfig, ep_files: list[Path]) -> None:
    """Every camera's video files exist, hold the task's frame size, decode, and hold a packet for
    every frame the episode table puts in them (a truncated file holds fewer)."""
    av = require("av", "checking the dataset's videos")
    for key in task.image_keys:
        cols = ["length", f"videos/{key}/chunk_index", f"videos/{key}/file_index"]
        expected: dict[tuple[int, int], int] = {}
        for f in ep_files:
            t = _read_parquet(f, root, None)
            if not set(cols) <= set(t.column_names):
                raise _fail(root, f"meta/episodes lacks the video index of camera '{key}'", RECOLLECT)
            d = t.select(cols).to_pydict()
            for n, c, i in zip(d[cols[0]], d[cols[1]], d[cols[2]], strict=True):
                expected[(int(c), int(i))] = expected.get((int(c), int(i)), 0) + int(n)
        for (chunk, file_idx), frames in sorted(expected.items()):
            f = root / "videos" / key / f"chunk-{chunk:03d}" / f"file-{file_idx:03d}.mp4"
            if not f.is_file():
                raise _fail(root, f"{f.relative_to(root)} missing (camera '{key}')", RECOLLECT)
            try:
                with av.open(str(f)) as container:
                    stream = container.streams.video[0]
                    w, h = stream.codec_context.width, stream.codec_context.height
                    packets = sum(1 for p in container.demux(stream) if p.size)
                with av.open(str(f)) as container:
                    if next(container.decode(video=0), None) is None:
                        raise ValueError("no frames")
            except (av.error.FFmpegError, OSError, ValueError, IndexError) as exc:
                raise _fail(root, f"{f.relative_to(root)} is corrupt or truncated", RECOLLECT) from exc
            if packets < frames:
                raise _fail(
                    root,
                    f"{f.relative_to(root)} is corrupt or truncated ({packets} of {frames} frames)",
                    RECOLLECT,
                )
            if (w, h) != (task.image_width_px, task.image_height_px):
                raise _fail(
                    root,
                    f"video '{key}' is {w}x{h}, the task expects "
                    f"{task.image_width_px}x{task.image_height_px}",
                    "collect with the same task config",
                )


def split_episodes(episodes: list[int], cfg: DatasetConfig, seed: int) -> tuple[list[int], list[int]]:
    """Seeded train / held-out split by episode (same seed and episodes → same split)."""
    eps = sorted(episodes)
    if len(eps) <= 1:
        return eps, []
    n_held = max(cfg.min_heldout_episodes, math.floor(cfg.heldout_fraction * len(eps) + 0.5))
    n_held = min(n_held, len(eps) - 1)  # always keep one for training
    perm = np.random.default_rng([seed, 0x5EED]).permutation(eps)
    held = sorted(int(x) for x in perm[:n_held])
    return [e for e in eps if e not in set(held)], held


def dimension_stats(x: np.ndarray) -> dict[str, Any]:
    """Per-dimension min, max, mean, std (population) of ``x [frames, dim]``."""
    return {
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "count": int(len(x)),
    }


def dataset_card(
    task: TaskConfig, summary: DatasetSummary, train: list[int], held: list[int], collect_info: dict[str, Any]
) -> str:
    """A small markdown card describing the dataset."""
    attempts = collect_info.get("attempts", [])
    kept = [a for a in attempts if a.get("episode_index") is not None]
    n_success = sum(1 for a in kept if a.get("success"))
    filt = (
        "failed expert episodes kept (collect.keep_failed)"
        if collect_info.get("keep_failed")
        else ("successful expert episodes only (gym-aloha reward reached its maximum)")
    )
    render = collect_info.get("render", {})
    lines = [
        f"# Dataset card: {task.name}",
        "",
        f"{task.description}",
        "",
        "| | |",
        "| --- | --- |",
        f"| robot | {task.robot} ({task.env_id or 'teleoperation'}) |",
        f"| episodes | {len(summary.episode_lengths)} (train {len(train)}, held out {len(held)}) |",
        f"| frames | {summary.frames} |",
        f"| fps | {summary.fps} |",
        f"| episode length | {task.episode_length_s:g} s ({task.episode_frames} frames) |",
        f"| cameras | {', '.join(summary.cameras)} at {task.image_width_px}x{task.image_height_px}"
        f" ({'video' if summary.use_videos else 'PNG'}) |",
        f"| state / action | {task.state_dim} / {task.action_dim} dims |",
        f"| success filter | {filt} |",
    ]
    if attempts:
        lines.append(
            f"| expert attempts | {len(attempts)} ({sum(1 for a in attempts if a.get('success'))} "
            f"succeeded; {n_success} of the {len(kept)} kept episodes are successes) |"
        )
    if render:
        lines.append(
            f"| render | shadows {render.get('shadows')}, multisample {render.get('multisample')}, "
            f"shadow map {render.get('shadow_size_px')} px |"
        )
    lines += ["", f"Train episodes: {train}", "", f"Held-out episodes: {held}", ""]
    return "\n".join(lines)


def open_dataset(
    root: str | Path, episodes: list[int] | None = None, task: TaskConfig | None = None, **kwargs: Any
) -> Any:
    """Open the LeRobotDataset at ``root`` (LeRobot's own class), optionally only ``episodes``.

    Args:
        root: the dataset root, e.g. ``artifacts/collect/dataset``.
        episodes: episode indices to load (``split.json``'s ``train_episodes``); all when None.
        task: when given, the dataset is validated against it first.
        **kwargs: passed to ``LeRobotDataset`` (``delta_timestamps``, ``video_backend`` …).
    """
    root = Path(root)
    info = _read_info(root)
    if task is not None:
        validate_dataset(root, task)
    if episodes is not None:
        n = int(info["total_episodes"])
        bad = [e for e in episodes if not 0 <= int(e) < n]
        if bad:
            raise _fail(
                root, f"episode {bad[0]} not in the dataset (0..{n - 1})", "use split.json's episodes"
            )
    require("lerobot", "opening the LeRobotDataset")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo_id = kwargs.pop("repo_id", f"edgeflow/{root.name}")
    return LeRobotDataset(
        repo_id, root=root, episodes=None if episodes is None else [int(e) for e in episodes], **kwargs
    )


def dataset_stage(cfg: DatasetStageConfig, args: argparse.Namespace | None = None) -> Path:
    """DVC stage ``dataset``: validate, split, compute stats and write the card, atomically."""
    collect_dir = cfg.paths.stage_dir("collect")
    root = collect_dir / "dataset"

    def body(cfg: DatasetStageConfig, ctx: StageContext) -> None:
        summary = validate_dataset(root, cfg.task)
        train, held = split_episodes(list(summary.episode_lengths), cfg.dataset, cfg.base.seed)
        in_train = np.isin(summary.episode_of_frame, train)
        stats = {
            STATE_KEY: dimension_stats(summary.states[in_train]),
            ACTION_KEY: dimension_stats(summary.actions[in_train]),
        }
        attempts_path = collect_dir / "attempts.json"
        collect_info = read_json(attempts_path) if attempts_path.is_file() else {}
        write_json(
            ctx.out_dir / SPLIT_FILE,
            {
                "train_episodes": train,
                "heldout_episodes": held,
                "seed": cfg.base.seed,
                "heldout_fraction": cfg.dataset.heldout_fraction,
            },
        )
        write_json(ctx.out_dir / STATS_FILE, stats)
        (ctx.out_dir / CARD_FILE).write_text(
            dataset_card(cfg.task, summary, train, held, collect_info), encoding="utf-8"
        )
        ctx.tracker.set_tags({"task": cfg.task.name})
        ctx.tracker.log_metrics(
            {
                STAGE: {
                    "episodes": len(summary.episode_lengths),
                    "frames": summary.frames,
                    "train_episodes": len(train),
                    "heldout_episodes": len(held),
                    "train_frames": int(in_train.sum()),
                    "heldout_frames": int((~in_train).sum()),
                }
            }
        )
        log.info(
            "dataset: %d episodes (%d train, %d held out), %d frames",
            len(summary.episode_lengths),
            len(train),
            len(held),
            summary.frames,
        )

    return run_stage(
        STAGE,
        cfg,
        body,
        out_dir=cfg.paths.stage_dir(STAGE),
        inputs={"dataset": root},
        experiment=cfg.base.experiment,
    )
