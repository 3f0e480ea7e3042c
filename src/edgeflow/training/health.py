"""Training health: does the policy being trained see?

A loss curve cannot tell a policy that looks at the camera from one that replays the demonstrations'
mean trajectory from its joint state (the paper-size ACT reached a lower loss than the competent
small one while its backbone's feature map was zero for every image). At every checkpoint the loop
runs the policy, in eval mode, on a fixed set of first frames of held-out episodes, where the scene
differs only by the object's position, and measures:

- **feature-map liveness**: the fraction of the backbone's final feature map that is positive (a
  dead ResNet from scratch gives exactly 0), and its spread across the frames (the per-element std
  across frames over the mean magnitude: a map that is the same for every image is blind too);
- **image sensitivity**: the spread across those frames of the first predicted action chunk (the std
  across frames, averaged over the chunk's later steps and the action dimensions, in robot units),
  against the same spread of the demonstrations' own first chunks. A policy that ignores the image
  predicts the same chunk from every first frame: ratio ~ 0.

A checkpoint is *blind* when any of the three is under its bound (``train.health_*``). The loop warns
at the first blind checkpoint and stops the stage after ``train.blind_checkpoints`` consecutive ones.

The measures are pure numpy functions (tested without torch); :class:`HealthProbe` gathers the
frames once and runs the policy on them (torch, LeRobot).
"""

from __future__ import annotations

import csv
import logging
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.errors import DataError

log = logging.getLogger(__name__)

HEALTH_CSV = "health.csv"
# The chunk's steps the spread is averaged over start at this fraction of the chunk: its first steps
# continue the current joint state and differ little between episodes whatever the policy sees.
CHUNK_FROM_FRACTION = 0.4
HEALTH_FIELDS = (
    "step",
    "positive_fraction",
    "feature_spread",
    "chunk_spread",
    "demo_spread",
    "chunk_spread_ratio",
    "blind",
    "reasons",
)


@dataclass(frozen=True)
class HealthBounds:
    """When a checkpoint counts as blind (``train.health_*``)."""

    # Least fraction of the feature map's values that must be positive (a dead backbone: 0).
    min_positive_fraction: float
    # Least relative spread of the feature map across the frames (std across frames / mean |value|).
    min_feature_spread: float
    # Least ratio of the first chunk's spread across frames to the demonstrations' spread.
    min_chunk_spread_ratio: float


@dataclass(frozen=True)
class HealthCheck:
    """One checkpoint's health (a row of ``health.csv``)."""

    # Optimizer step of the checkpoint.
    step: int
    # Fraction of the backbone's final feature map that is > 0, over all frames.
    positive_fraction: float
    # Per-element std across frames of the feature map, averaged, over its mean |value| (0 when dead).
    feature_spread: float
    # Std across frames of the first predicted chunk's later steps, averaged (robot units, e.g. rad).
    chunk_spread: float
    # The same spread of the demonstrations' first chunks of those episodes.
    demo_spread: float
    # chunk_spread / demo_spread.
    chunk_spread_ratio: float
    # Under any bound (the policy does not see).
    blind: bool
    # Which bounds it is under ("dead feature map", "feature map constant", "chunk ignores image").
    reasons: tuple[str, ...] = ()

    def to_row(self) -> dict[str, Any]:
        row = asdict(self)
        row["reasons"] = ";".join(self.reasons)
        row["blind"] = int(self.blind)
        return row

    def summary(self) -> str:
        return (
            f"feature map {100 * self.positive_fraction:.1f} % positive, spread {self.feature_spread:.3g}; "
            f"first-chunk spread {self.chunk_spread:.3g} vs the demonstrations' {self.demo_spread:.3g} "
            f"(ratio {self.chunk_spread_ratio:.3g})"
        )


def feature_liveness(feature_maps: np.ndarray) -> tuple[float, float]:
    """(fraction positive, relative spread across frames) of feature maps ``[frames, ...]``."""
    f = np.asarray(feature_maps, dtype=np.float64)
    if f.ndim < 2 or f.shape[0] < 2:
        raise ValueError(f"feature maps must be [frames >= 2, ...], got shape {f.shape}")
    positive = float((f > 0).mean())
    scale = float(np.abs(f).mean())
    spread = float(f.std(axis=0).mean() / scale) if scale > 0 else 0.0
    return positive, spread


def chunk_spread(chunks: np.ndarray, from_fraction: float = CHUNK_FROM_FRACTION) -> float:
    """Std across frames of chunks ``[frames, steps, action_dim]``, averaged over the steps from
    ``from_fraction`` of the chunk on and over the action dimensions."""
    c = np.asarray(chunks, dtype=np.float64)
    if c.ndim != 3 or c.shape[0] < 2:
        raise ValueError(f"chunks must be [frames >= 2, steps, action_dim], got shape {c.shape}")
    start = min(int(c.shape[1] * from_fraction), c.shape[1] - 1)
    return float(c[:, start:, :].std(axis=0).mean())


def judge(
    step: int,
    feature_maps: np.ndarray,
    chunks: np.ndarray,
    demo_chunks: np.ndarray,
    bounds: HealthBounds,
) -> HealthCheck:
    """The health of one checkpoint from its feature maps and chunks on the probe frames."""
    positive, spread = feature_liveness(feature_maps)
    pred = chunk_spread(chunks)
    demo = chunk_spread(demo_chunks[:, : np.asarray(chunks).shape[1]])
    ratio = pred / demo if demo > 0 else 0.0
    reasons = []
    if positive < bounds.min_positive_fraction:
        reasons.append("dead feature map")
    if spread < bounds.min_feature_spread:
        reasons.append("feature map constant")
    if ratio < bounds.min_chunk_spread_ratio:
        reasons.append("chunk ignores image")
    return HealthCheck(
        step=step,
        positive_fraction=positive,
        feature_spread=spread,
        chunk_spread=pred,
        demo_spread=demo,
        chunk_spread_ratio=ratio,
        blind=bool(reasons),
        reasons=tuple(reasons),
    )


def consecutive_blind(checks: list[HealthCheck]) -> int:
    """How many of the newest checks in a row are blind."""
    n = 0
    for c in reversed(checks):
        if not c.blind:
            break
        n += 1
    return n


def write_health_csv(path: str | os.PathLike[str], checks: list[HealthCheck]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=HEALTH_FIELDS)
        w.writeheader()
        for c in checks:
            w.writerow(c.to_row())


def read_health_csv(path: str | os.PathLike[str]) -> list[HealthCheck]:
    """The checks written by :func:`write_health_csv` (a resumed run continues its curve)."""
    out = []
    with open(path, encoding="utf-8") as f:
        for row in csv.DictReader(f):
            try:
                out.append(
                    HealthCheck(
                        step=int(float(row["step"])),
                        positive_fraction=float(row["positive_fraction"]),
                        feature_spread=float(row["feature_spread"]),
                        chunk_spread=float(row["chunk_spread"]),
                        demo_spread=float(row["demo_spread"]),
                        chunk_spread_ratio=float(row["chunk_spread_ratio"]),
                        blind=bool(int(float(row["blind"]))),
                        reasons=tuple(r for r in (row.get("reasons") or "").split(";") if r),
                    )
                )
            except (KeyError, ValueError) as exc:
                raise DataError(f"{path}: not a health curve ({exc}); delete it or rerun training") from exc
    return out


def health_summary(checks: list[HealthCheck]) -> dict[str, Any]:
    """What train.json records of the curve: the last check, the first blind step, the longest run."""
    if not checks:
        return {"checks": 0}
    last = checks[-1]
    longest = run = 0
    for c in checks:
        run = run + 1 if c.blind else 0
        longest = max(longest, run)
    first_blind = next((c.step for c in checks if c.blind), None)
    return {
        "checks": len(checks),
        "last_step": last.step,
        "blind": last.blind,
        "reasons": list(last.reasons),
        "positive_fraction": last.positive_fraction,
        "feature_spread": last.feature_spread,
        "chunk_spread": last.chunk_spread,
        "demo_spread": last.demo_spread,
        "chunk_spread_ratio": last.chunk_spread_ratio,
        "first_blind_step": first_blind,
        "most_consecutive_blind": longest,
    }


def first_frame_indices(episode_index: np.ndarray, frame_index: np.ndarray, episodes: list[int]) -> list[int]:
    """Row of each of ``episodes``' first frame (frame_index 0), in the given episode order."""
    ep = np.asarray(episode_index)
    fr = np.asarray(frame_index)
    rows = []
    for e in episodes:
        hit = np.flatnonzero((ep == e) & (fr == 0))
        if hit.size:
            rows.append(int(hit[0]))
    return rows


class HealthProbe:
    """The probe frames (first frames of held-out episodes) and the policy's health on them.

    Built once per run: the frames are decoded and preprocessed at the start; each :meth:`check`
    runs the policy in eval mode on them (no gradient, the torch RNG untouched, train mode restored).
    """

    def __init__(
        self, parts: Any, dataset_root: str | os.PathLike[str], episodes: list[int], bounds: HealthBounds
    ):
        import torch
        from lerobot.datasets.factory import resolve_delta_timestamps
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        from edgeflow.training.build import LOCAL_REPO_ID, prepare_batch

        if len(episodes) < 2:
            raise DataError(
                f"the health check needs the first frames of at least 2 episodes, got {len(episodes)}; "
                "set train.health_frames=0 to train without it"
            )
        cfg = parts.lerobot_config
        ds = LeRobotDataset(
            LOCAL_REPO_ID,
            root=dataset_root,
            episodes=episodes,
            delta_timestamps=resolve_delta_timestamps(cfg, parts.dataset.meta),
        )
        cols = ds.hf_dataset.select_columns(["episode_index", "frame_index"])
        rows = first_frame_indices(
            np.asarray(cols["episode_index"]), np.asarray(cols["frame_index"]), episodes
        )
        if len(rows) < 2:
            raise DataError(f"{dataset_root}: fewer than 2 first frames found for episodes {episodes}")
        samples = [ds[i] for i in rows]
        batch = {
            k: torch.stack([s[k] for s in samples]) for k in samples[0] if torch.is_tensor(samples[0][k])
        }
        self.demo_chunks = batch.pop("action").numpy().astype(np.float64)
        keep = {k: v for k, v in batch.items() if k.startswith("observation.")}
        # prepare_batch needs the action-free observation only; the preprocessor moves it to the device
        self.batch = prepare_batch(keep, parts)
        self.parts = parts
        self.bounds = bounds
        self.episodes = [int(e) for e in episodes[: len(rows)]]

    def check(self, step: int) -> HealthCheck:
        import torch

        policy = self.parts.policy
        maps: list[np.ndarray] = []
        hook = policy.model.backbone.register_forward_hook(
            lambda _m, _i, out: maps.append(out["feature_map"].detach().float().cpu().numpy())
        )
        was_training = policy.training
        devices = [policy.parameters().__next__().device] if torch.cuda.is_available() else []
        devices = [d for d in devices if d.type == "cuda"]
        try:
            with torch.random.fork_rng(devices=devices), torch.no_grad():
                policy.eval()
                actions = policy.predict_action_chunk(dict(self.batch))
                actions = self.parts.postprocessor(actions)
        finally:
            hook.remove()
            policy.train(was_training)
        chunks = actions.detach().float().cpu().numpy()
        feats = np.concatenate([m.reshape(m.shape[0], -1) for m in maps], axis=1)
        return judge(step, feats, chunks, self.demo_chunks, self.bounds)


def check_checkpoint(
    pretrained_dir: str | os.PathLike[str],
    dataset_root: str | os.PathLike[str],
    split_path: str | os.PathLike[str],
    frames: int,
    bounds: HealthBounds,
    step: int = -1,
) -> HealthCheck:
    """The health of a saved ACT ``pretrained_model`` folder (a trained, adopted or packed policy) on
    the first frames of up to ``frames`` held-out episodes of the dataset it was trained on."""
    from types import SimpleNamespace

    from edgeflow.core.artifacts import read_json
    from edgeflow.training.build import open_metadata
    from edgeflow.training.policy import load_torch_policy

    loaded = load_torch_policy(pretrained_dir, allow_unverified=True)
    if not hasattr(getattr(loaded.policy, "model", None), "backbone"):
        raise DataError(f"{pretrained_dir}: not an ACT checkpoint; the health check reads ACT's backbone")
    meta = open_metadata(dataset_root)
    split = read_json(split_path)
    episodes = sorted(split.get("heldout_episodes", []))[:frames]
    episodes += sorted(split.get("train_episodes", []))[: max(0, frames - len(episodes))]
    parts = SimpleNamespace(
        lerobot_config=loaded.policy.config,
        dataset=SimpleNamespace(meta=meta),
        policy=loaded.policy,
        preprocessor=loaded.preprocessor,
        postprocessor=loaded.postprocessor,
    )
    return HealthProbe(parts, dataset_root, episodes, bounds).check(step)


def main(argv: list[str] | None = None) -> None:
    """``python -m edgeflow.training.health PRETRAINED_DIR [--artifacts artifacts]``: one check, as JSON."""
    import argparse
    import json

    from edgeflow.core.entry import run_main

    p = argparse.ArgumentParser(
        prog="python -m edgeflow.training.health", description=__doc__.splitlines()[0]
    )
    p.add_argument("pretrained_dir", help="an ACT pretrained_model folder")
    p.add_argument(
        "--artifacts", default="artifacts", help="the artifacts root holding collect/dataset and dataset/"
    )
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--min-positive-fraction", type=float, default=0.01)
    p.add_argument("--min-feature-spread", type=float, default=0.01)
    p.add_argument("--min-chunk-spread-ratio", type=float, default=0.1)
    args = p.parse_args(argv)

    def body() -> None:
        art = Path(args.artifacts)
        check = check_checkpoint(
            args.pretrained_dir,
            art / "collect" / "dataset",
            art / "dataset" / "split.json",
            args.frames,
            HealthBounds(args.min_positive_fraction, args.min_feature_spread, args.min_chunk_spread_ratio),
        )
        print(json.dumps(check.to_row()))

    run_main(body, prog="python -m edgeflow.training.health")


if __name__ == "__main__":
    main()
