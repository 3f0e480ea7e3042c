"""Training never checkpoints NaN weights, a fresh run beside old checkpoints keeps its own, and a
broken ``last.json`` is a warning rather than a traceback (real LeRobot ACT, tiny synthetic data)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from edgeflow.core.errors import DataError
from edgeflow.training import loop as loop_module
from edgeflow.training.config import ACTPolicyConfig, TrainConfig
from edgeflow.training.loop import last_checkpoint, train_policy


def tiny_act(steps: int) -> ACTPolicyConfig:
    return ACTPolicyConfig(
        name="act",
        steps=steps,
        batch_size=2,
        chunk_size=10,
        n_action_steps=10,
        dim_model=32,
        n_heads=2,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_vae_encoder_layers=1,
        latent_dim=8,
    )


def train(art: Path, ckpt: Path, steps: int, every: int, **tc):
    cfg = TrainConfig(
        checkpoint_every_steps=every, log_every_steps=every, checkpoints_dir=str(ckpt), torch_threads=1, **tc
    )
    return train_policy(
        tiny_act(steps),
        cfg,
        art / "collect" / "dataset",
        split_path=art / "dataset" / "split.json",
        seed=3,
        progress=False,
    )


def run_dir(ckpt: Path) -> Path:
    (d,) = list((ckpt / "act").iterdir())
    return d


def test_a_non_finite_gradient_stops_before_the_step_and_is_never_checkpointed(
    smoke_project, tmp_path, monkeypatch
):
    """Fault injection on the real model: the third backward pass gets an Inf gradient (what an fp16
    overflow or a bad sample does). The loss of that step is still finite, so before the fix the
    optimizer stepped with NaN gradients and the step-3 checkpoint held NaN weights."""
    real_build = loop_module.build_training
    calls = {"n": 0}

    def build_with_bad_gradient(*a, **kw):
        parts = real_build(*a, **kw)
        param = next(p for p in parts.policy.parameters() if p.requires_grad)

        def hook(grad):
            calls["n"] += 1
            return grad * math.inf if calls["n"] == 3 else grad

        param.register_hook(hook)
        return parts

    monkeypatch.setattr(loop_module, "build_training", build_with_bad_gradient)
    art, ckpt = smoke_project / "artifacts", tmp_path / "ckpt"
    with pytest.raises(DataError, match="gradient norm became (inf|nan) at step 3") as info:
        train(art, ckpt, steps=6, every=3)
    assert "weights were not updated" in str(info.value) and "\n" not in str(info.value)
    assert not list(run_dir(ckpt).glob("000000003")), "a step-3 checkpoint was written"


def test_a_fresh_run_beside_higher_step_leftovers_keeps_its_own_checkpoints(smoke_project, tmp_path):
    art, ckpt = smoke_project / "artifacts", tmp_path / "ckpt"
    train(art, ckpt, steps=6, every=3)  # leaves 000000003 and 000000006 (keep_checkpoints=2)
    d = run_dir(ckpt)
    assert sorted(p.name for p in d.iterdir() if p.name.isdigit()) == ["000000003", "000000006"]
    # The same run started afresh (resume=false) and stopped at step 1 (a short lease): its checkpoint
    # is the newest and must survive; step-order pruning deleted it at once (the higher leftovers won).
    res = train(art, ckpt, steps=6, every=3, resume=False, max_wall_s=1e-6)
    assert res.step == 1 and res.resumed_from_step == 0
    assert (d / "000000001" / "training_state").is_dir()
    assert json.loads((d / "last.json").read_text()) == {"step": 1, "dir": "000000001"}
    assert last_checkpoint(d) == d / "000000001"
    assert sorted(p.name for p in d.iterdir() if p.name.isdigit()) == ["000000001", "000000006"]
    # And a resume continues the fresh run, not the leftovers.
    assert train(art, ckpt, steps=6, every=3).resumed_from_step == 1


@pytest.mark.parametrize("text", ["[1, 2]", '"000000004"', "{not json", '{"dir": "../../../etc"}', "{}"])
def test_a_broken_last_json_is_a_warning_and_resumes_from_the_newest_complete(
    smoke_project, tmp_path, text, caplog
):
    art, ckpt = smoke_project / "artifacts", tmp_path / "ckpt"
    train(art, ckpt, steps=4, every=2)
    d = run_dir(ckpt)
    (d / "last.json").write_text(text)
    assert last_checkpoint(d) == d / "000000004"
    assert "is not a valid checkpoint record" in caplog.text
    res = train(art, ckpt, steps=4, every=2)
    assert res.resumed_from_step == 4
