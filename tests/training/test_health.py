"""The training-health check: the measures on arrays, the probe on a real (tiny) ACT, and the loop
that warns at the first blind checkpoint and stops after train.blind_checkpoints in a row."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from edgeflow.training.config import TrainConfig
from edgeflow.training.health import (
    HealthBounds,
    consecutive_blind,
    health_summary,
    judge,
    read_health_csv,
    write_health_csv,
)
from tests.training.test_backbone_norm import tiny_act

BOUNDS = HealthBounds(min_positive_fraction=0.01, min_feature_spread=0.01, min_chunk_spread_ratio=0.1)
rng = np.random.default_rng(0)
DEMOS = rng.normal(0, 0.1, (10, 100, 14)).cumsum(axis=1)  # ten episodes' first chunks, all different


def test_a_seeing_policy_passes_and_each_kind_of_blindness_is_named():
    live = rng.normal(0, 1, (10, 512, 15, 20))
    seeing = judge(1000, live, DEMOS + rng.normal(0, 0.01, DEMOS.shape), DEMOS, BOUNDS)
    assert not seeing.blind and seeing.reasons == ()
    assert 0.4 < seeing.positive_fraction < 0.6 and 0.9 < seeing.chunk_spread_ratio < 1.1
    # a dead ResNet from scratch: layer4 all zero after its ReLU
    dead = judge(2000, np.zeros_like(live), DEMOS, DEMOS, BOUNDS)
    assert dead.blind and dead.positive_fraction == 0 and "dead feature map" in dead.reasons
    # alive, but the same map for every image
    same = judge(3000, np.repeat(np.abs(live[:1]), 10, axis=0), DEMOS, DEMOS, BOUNDS)
    assert same.blind and same.reasons == ("feature map constant",)
    # a live backbone, but the decoder predicts one chunk whatever the cube's position (ratio ~ 2e-3)
    mean_chunk = np.repeat(DEMOS.mean(axis=0, keepdims=True), 10, axis=0) + rng.normal(0, 1e-4, DEMOS.shape)
    ignores = judge(4000, live, mean_chunk, DEMOS, BOUNDS)
    assert ignores.blind and ignores.reasons == ("chunk ignores image",) and ignores.chunk_spread_ratio < 0.01
    assert consecutive_blind([seeing, dead, same, ignores]) == 3 and consecutive_blind([dead, seeing]) == 0
    summary = health_summary([seeing, dead, seeing, same, ignores])
    assert summary["first_blind_step"] == 2000 and summary["most_consecutive_blind"] == 2
    assert summary["checks"] == 5 and summary["blind"] is True


def test_health_curve_round_trips(tmp_path: Path):
    checks = [
        judge(s, rng.normal(0, 1, (4, 8)), DEMOS[:4] * f, DEMOS[:4], BOUNDS) for s, f in ((1, 1.0), (2, 0.0))
    ]
    write_health_csv(tmp_path / "health.csv", checks)
    assert read_health_csv(tmp_path / "health.csv") == checks
    (tmp_path / "bad.csv").write_text("step,loss\n1,2\n")
    from edgeflow.core.errors import DataError

    with pytest.raises(DataError, match="not a health curve"):
        read_health_csv(tmp_path / "bad.csv")


@pytest.mark.slow
@pytest.mark.parametrize("norm", ["frozen", "batch"])
def test_the_probe_flags_a_dead_backbone(smoke_project: Path, norm: str):
    import torch

    from edgeflow.training.build import build_training
    from edgeflow.training.health import HealthProbe

    torch.set_num_threads(1)
    art = smoke_project / "artifacts"
    parts = build_training(
        tiny_act(backbone_norm=norm),
        art / "collect" / "dataset",
        split_path=art / "dataset" / "split.json",
        stats_path=art / "dataset" / "stats.json",
        device="cpu",
    )
    probe = HealthProbe(parts, art / "collect" / "dataset", [2, 0, 1], BOUNDS)
    assert probe.episodes == [2, 0, 1] and probe.demo_chunks.shape == (3, 10, 14)
    parts.policy.train()
    alive = probe.check(0)
    assert alive.positive_fraction > 0.05 and "dead feature map" not in alive.reasons
    assert parts.policy.training  # train mode restored
    # kill it: the last block's output BatchNorm shifts everything below zero before the final ReLU
    with torch.no_grad():
        parts.policy.model.backbone.layer4[-1].bn2.bias.fill_(-1e4)
    dead = probe.check(1)
    assert dead.blind and dead.positive_fraction == 0 and "dead feature map" in dead.reasons


@pytest.mark.slow
def test_training_stops_in_one_line_after_blind_checkpoints_in_a_row(smoke_project: Path, tmp_path: Path):
    from edgeflow.training.health import read_health_csv
    from edgeflow.training.loop import BlindPolicyError, train_policy

    art = smoke_project / "artifacts"
    # a bound no policy meets: every checkpoint is blind
    tc = TrainConfig(
        checkpoint_every_steps=2,
        log_every_steps=2,
        checkpoints_dir=str(tmp_path / "ck"),
        torch_threads=1,
        blind_checkpoints=2,
        health_min_chunk_spread_ratio=1e9,
    )
    logged: list[tuple[dict, int]] = []
    with pytest.raises(BlindPolicyError) as exc:
        train_policy(
            tiny_act(steps=8),
            tc,
            art / "collect" / "dataset",
            split_path=art / "dataset" / "split.json",
            stats_path=art / "dataset" / "stats.json",
            progress=False,
            log_metrics=lambda m, s: logged.append((m, s)),
        )
    msg = str(exc.value)
    assert "\n" not in msg and "blind at 2 checkpoints in a row (steps 2-4" in msg
    assert "chunk ignores image" in msg and "train.blind_checkpoints=0" in msg
    # the run stopped at step 4, its checkpoint (with the curve) intact and resumable
    (run_dir,) = (tmp_path / "ck" / "act").iterdir()
    assert json.loads((run_dir / "last.json").read_text())["step"] == 4
    assert [c.step for c in read_health_csv(run_dir / "000000004" / "health.csv")] == [2, 4]
    assert [s for m, s in logged if "health.chunk_spread_ratio" in m] == [2, 4]


@pytest.mark.slow
def test_train_stage_writes_the_health_curve_and_its_summary(trained: Path):
    out = trained / "train" / "act"
    info = json.loads((out / "train.json").read_text())
    assert info["backbone_norm"] == "batch"
    h = info["health"]
    assert h["checks"] == 2 and h["last_step"] == 6 and 0 <= h["positive_fraction"] <= 1
    curve = read_health_csv(out / "health.csv")
    assert [c.step for c in curve] == [3, 6] and curve[-1].chunk_spread_ratio == pytest.approx(
        h["chunk_spread_ratio"]
    )
    assert "health" not in json.loads((trained / "train" / "diffusion" / "train.json").read_text())


@pytest.mark.slow
def test_report_health_table_and_the_checkpoint_cli(trained: Path):
    import subprocess
    import sys

    from edgeflow.report.sections.health import health_table
    from edgeflow.report.sources import discover

    t = health_table(discover(trained))
    row = t.row("act")
    assert row[1] == "batch" and row[2] == "2" and row[3] == "6" and row[9] in ("yes", "no")
    assert "diffusion" not in t.column("policy")
    # the same check on the saved checkpoint, from the command line: JSON with the four measures
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "edgeflow.training.health",
            str(trained / "train" / "act" / "pretrained_model"),
            "--artifacts",
            str(trained),
            "--frames",
            "3",
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    got = json.loads(out.strip().splitlines()[-1])
    assert set(got) >= {"positive_fraction", "feature_spread", "chunk_spread_ratio", "blind"}
    assert got["chunk_spread_ratio"] == pytest.approx(
        read_health_csv(trained / "train" / "act" / "health.csv")[-1].chunk_spread_ratio, rel=1e-4
    )
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "edgeflow.training.health",
            str(trained / "train" / "diffusion" / "pretrained_model"),
            "--artifacts",
            str(trained),
        ],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "not an ACT checkpoint" in bad.stderr.strip().splitlines()[-1]
