"""train@<policy>: LeRobot's policies trained by the real stage on a synthetic LeRobotDataset."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from edgeflow.core.config import load_stage_config
from edgeflow.core.errors import ConfigError
from edgeflow.params.compose import compose_params
from edgeflow.training.config import ACTPolicyConfig, TrainStageConfig, policy_config
from edgeflow.training.select import SelectStageConfig

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("profile", ["smoke", "default", "paper"])
def test_policy_sections_validate_for_every_profile(profile):
    params = yaml.safe_load(compose_params([f"profile={profile}"], conf_dir=REPO / "conf"))
    act, dp = policy_config("act", params), policy_config("diffusion", params)
    assert act.name == "act" and dp.name == "diffusion"
    load_stage_config(TrainStageConfig, params)
    load_stage_config(SelectStageConfig, params)
    if profile == "paper":  # the seed's budgets and sizes
        assert (act.steps, dp.steps, act.batch_size, dp.batch_size, act.chunk_size) == (
            100000,
            200000,
            8,
            8,
            100,
        )


def test_bad_policy_config_is_one_line_naming_the_key():
    params = yaml.safe_load(
        compose_params(["profile=smoke", "policy.act.n_action_steps=500"], conf_dir=REPO / "conf")
    )
    with pytest.raises(ConfigError) as exc:
        policy_config("act", params)
    msg = str(exc.value)
    assert (
        "policy.act" in msg and "n_action_steps (500) must be <= chunk_size (10)" in msg and "\n" not in msg
    )
    with pytest.raises(ConfigError, match="policy 'vqbet' is not known; valid: act, diffusion"):
        policy_config("vqbet", params)
    with pytest.raises(ValueError, match="horizon"):
        from edgeflow.training.config import DiffusionPolicyConfig

        DiffusionPolicyConfig(
            name="diffusion",
            steps=1,
            batch_size=1,
            n_obs_steps=2,
            horizon=12,
            n_action_steps=4,
            down_dims=[8, 16, 32],
        )


@pytest.mark.slow
def test_train_stage_outputs_and_torch_policy(trained: Path):
    from edgeflow.training.loop import read_history
    from edgeflow.training.policy import load_torch_policy

    for name, chunk in (("act", 10), ("diffusion", 4)):
        out = trained / "train" / name
        pm = out / "pretrained_model"
        for f in (
            "config.json",
            "model.safetensors",
            "policy_preprocessor.json",
            "policy_postprocessor.json",
        ):
            assert (pm / f).is_file(), f"{name}: {f} missing"
        info = json.loads((out / "train.json").read_text())
        assert info["steps"] == 6 and info["device"] == "cpu" and info["resumed_from_step"] == 0
        assert info["steps_per_s"] > 0 and info["checkpoint_bytes"] > 0
        hist = read_history(out / "loss.csv")
        assert [int(r["step"]) for r in hist] == [2, 4, 6]
        assert all(np.isfinite(r["loss"]) and r["samples_per_s"] > 0 for r in hist)
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["train"]["steps"] == 6
        # checkpoints live outside the DVC out
        ckpts = list((trained / "train" / "checkpoints" / name).glob("*/last.json"))
        assert len(ckpts) == 1 and json.loads(ckpts[0].read_text())["step"] == 6

        policy = load_torch_policy(pm)
        assert (policy.chunk_size, policy.action_dim) == (chunk, 14)
        obs = {"observation.state": np.full(14, 0.3, np.float32)}
        obs["observation.images.top"] = np.full((32, 32, 3), 128, np.uint8)
        policy.reset()
        a = policy.predict_chunk(obs)
        assert a.shape == (chunk, 14) and a.dtype == np.float32 and np.all(np.isfinite(a))
        # robot units: the postprocessor un-normalizes with the dataset's action statistics (|a| <= ~1 here,
        # a normalized output would not be bounded by the data's range)
        stats = json.loads((trained / "dataset" / "stats.json").read_text())["action"]
        lo, hi = np.array(stats["min"]), np.array(stats["max"])
        span = hi - lo
        assert np.all(a > lo - 5 * span) and np.all(a < hi + 5 * span)


STEPS = 10
RESUME_CODE = """
import json, sys
from edgeflow.training.config import ACTPolicyConfig, TrainConfig
from edgeflow.training.loop import train_policy
cfg = ACTPolicyConfig(name="act", steps=10, batch_size=2, chunk_size=10, n_action_steps=10, dim_model=32, n_heads=2,
                      dim_feedforward=64, n_encoder_layers=1, n_vae_encoder_layers=1, latent_dim=8)
tc = TrainConfig(checkpoint_every_steps=2, log_every_steps=2, checkpoints_dir=sys.argv[1], torch_threads=1)
r = train_policy(cfg, tc, sys.argv[2] + "/collect/dataset", split_path=sys.argv[2] + "/dataset/split.json",
                 seed=7, out_dir=sys.argv[3], progress=False)
print("RESULT " + json.dumps({"step": r.step, "resumed_from_step": r.resumed_from_step}))
"""


def _resume_script(tmp: Path) -> Path:
    script = tmp / "train.py"
    script.write_text(RESUME_CODE)
    return script


@pytest.mark.slow
def test_kill_9_mid_training_resumes_to_the_same_final_step_and_weights(smoke_project: Path, tmp_path: Path):
    from safetensors.torch import load_file

    art = smoke_project / "artifacts"
    script = _resume_script(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    args = [sys.executable, str(script), str(tmp_path / "ckpt"), str(art), str(tmp_path / "out1")]
    proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    last = None
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        found = list((tmp_path / "ckpt" / "act").glob("*/last.json"))
        if found:
            last = found[0]
            try:
                if json.loads(last.read_text())["step"] >= 2:
                    break
            except ValueError:
                pass
        time.sleep(0.05)
    assert proc.poll() is None, (
        "training finished before it could be killed: " + proc.stdout.read().decode()[-2000:]
    )
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    killed_at = json.loads(last.read_text())["step"]
    assert 2 <= killed_at < STEPS

    rerun = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stdout[-2000:] + rerun.stderr[-2000:]
    res = json.loads(rerun.stdout.split("RESULT ")[1])
    assert res["step"] == STEPS and res["resumed_from_step"] == killed_at

    # The same run uninterrupted (fresh checkpoint folder, in this process) ends with the same weights.
    ns: dict = {}
    old = sys.argv
    sys.argv = ["train.py", str(tmp_path / "ckpt2"), str(art), str(tmp_path / "out2")]
    try:
        exec(compile(RESUME_CODE, "train.py", "exec"), ns)
    finally:
        sys.argv = old
    a = load_file(str(tmp_path / "out1" / "pretrained_model" / "model.safetensors"))
    b = load_file(str(tmp_path / "out2" / "pretrained_model" / "model.safetensors"))
    assert a.keys() == b.keys()
    worst = max(float((a[k].float() - b[k].float()).abs().max()) for k in a)
    # Bit-identical: weights, optimizer, scheduler, RNG and the sampler's position are all restored, and the
    # loader draws its workers' seed from its own generator (not the global RNG a resume restores).
    assert worst == 0.0, f"resumed weights differ from the uninterrupted run by up to {worst}"


def test_act_config_maps_to_lerobot_names():
    cfg = ACTPolicyConfig(name="act", steps=1, batch_size=1, chunk_size=4, n_action_steps=2)
    kw = cfg.lerobot_kwargs()
    assert kw["pretrained_backbone_weights"] is None  # never a download
    from lerobot.policies.act.configuration_act import ACTConfig

    lr_cfg = ACTConfig(**kw)
    assert (lr_cfg.chunk_size, lr_cfg.n_action_steps, lr_cfg.get_optimizer_preset().lr) == (4, 2, 1e-5)


def test_max_wall_s_stops_early_with_a_complete_output_and_says_so(smoke_project: Path, tmp_path: Path):
    """A fixed-length GPU lease: train.max_wall_s ends training at the step reached, with a checkpoint,
    a loadable pretrained_model and train.json saying it stopped before the budget."""
    import argparse

    from edgeflow.core.config import load_stage_config
    from edgeflow.training.config import TrainStageConfig
    from edgeflow.training.train import train_stage

    params = yaml.safe_load((smoke_project / "params.yaml").read_text())
    params["train"] = {**params["train"], "max_wall_s": 1e-6, "checkpoints_dir": str(tmp_path / "ckpt")}
    params["paths"] = {**params["paths"], "artifacts": str(smoke_project / "artifacts")}
    out_root = tmp_path / "art"
    shutil.copytree(smoke_project / "artifacts" / "collect", out_root / "collect")
    shutil.copytree(smoke_project / "artifacts" / "dataset", out_root / "dataset")
    params["paths"]["artifacts"] = str(out_root)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    cfg = load_stage_config(TrainStageConfig, path)
    train_stage(cfg, argparse.Namespace(policy="act", params=str(path)))
    summary = json.loads((out_root / "train" / "act" / "train.json").read_text())
    assert summary["steps"] == 1 and summary["budget_steps"] == params["policy"]["act"]["steps"] > 1
    assert summary["stopped_early"] is True
    assert (out_root / "train" / "act" / "pretrained_model" / "model.safetensors").is_file()
    assert list((tmp_path / "ckpt" / "act").glob("*/last.json")), "the stop must leave a resumable checkpoint"
