"""The reference-run tools: checkpoint slicing round-trips exactly; the latency harness times real paths."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from edgeflow.core.errors import DataError
from edgeflow.reference.slices import join, split


def _tiny_act(path, height_px: int, width_px: int):
    """A random one-camera ACT small enough for a test (chunk 5, dim_model 32)."""
    from edgeflow.export.checkpoint import make_random_checkpoint

    return make_random_checkpoint(
        path,
        cameras=["top"],
        height_px=height_px,
        width_px=width_px,
        state_dim=14,
        action_dim=14,
        dim_model=32,
        dim_feedforward=64,
        n_encoder_layers=1,
        chunk_size=5,
        n_action_steps=5,
    )


def test_split_join_round_trip_and_refuses_missing_or_corrupt_parts(tmp_path):
    src = tmp_path / "pretrained_model"
    (src / "sub").mkdir(parents=True)
    payload = bytes(range(256)) * 5000  # 1.28 MB
    (src / "model.safetensors").write_bytes(payload)
    (src / "sub" / "config.json").write_text('{"a": 1}')
    first, second = tmp_path / "cmd1", tmp_path / "cmd2"
    m = split(src, first, part_mib=0.5, only=range(0, 2))
    split(src, second, part_mib=0.5, only=range(2, 3))
    assert m["parts"] == 3 and sorted(p.name for p in first.iterdir())[0] == "pretrained_model.part000"
    with pytest.raises(DataError, match="part 2 of 3 .* is missing or corrupt"):
        join(first, tmp_path / "out")
    back = join(tmp_path, tmp_path / "out")
    assert (back / "model.safetensors").read_bytes() == payload
    assert json.loads((back / "sub" / "config.json").read_text()) == {"a": 1}
    (second / "pretrained_model.part002").write_bytes(b"garbage")
    with pytest.raises(DataError, match="missing or corrupt"):
        join(tmp_path, tmp_path / "out2")


def test_latency_harness_times_eager_fp32_on_cpu_and_skips_cuda_paths(tmp_path):
    from edgeflow.export.checkpoint import load_checkpoint, make_random_checkpoint
    from edgeflow.reference.torch_latency import measure

    ck_dir = make_random_checkpoint(
        tmp_path / "ck",
        cameras=["top"],
        height_px=48,
        width_px=64,
        state_dim=14,
        action_dim=14,
        dim_model=64,
        dim_feedforward=128,
        n_encoder_layers=1,
        chunk_size=10,
        n_action_steps=10,
    )
    ck = load_checkpoint(ck_dir)
    res = measure(
        ck.policy,
        [(3, 48, 64)],
        ["eager_fp32", "cudagraph_fp16"],
        device="cpu",
        warmup=2,
        min_duration_s=0.2,
        min_iters=5,
    )
    eager = res["paths"]["eager_fp32"]
    assert eager["n"] >= 5 and 0 < eager["p50_ms"] <= eager["max_ms"]
    assert eager["speedup_vs_eager_fp32"] == pytest.approx(1.0) and eager["max_abs_dev_vs_fp32"] == 0.0
    assert res["paths"]["cudagraph_fp16"] == {"skipped": "needs CUDA"}


def test_latency_cli_random_reference_geometry_writes_its_json_and_cleans_up(tmp_path, monkeypatch):
    import tempfile

    from edgeflow.reference.torch_latency import main

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    out = tmp_path / "latency.json"
    assert (
        main(
            [
                "--random",
                "reference",
                "--device",
                "cpu",
                "--paths",
                "eager_fp32,eager_fp16",
                "--warmup",
                "1",
                "--min-duration-s",
                "0.05",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    res = json.loads(out.read_text())
    assert res["context"]["checkpoint"] == "random:reference"
    assert res["context"]["image_shapes"] == [[3, 480, 640]]
    assert res["paths"]["eager_fp32"]["n"] >= 1 and res["paths"]["eager_fp16"] == {"skipped": "needs CUDA"}
    left = [p.name for p in (tmp_path / "tmp").iterdir() if p.name.startswith("edgeflow-latency-")]
    assert not left, f"the random checkpoint was left behind: {left}"


def test_pack_round_trip_loads_in_lerobot_and_matches_the_bf16_rounded_policy(tmp_path):
    """A packed ACT checkpoint unpacks to a policy LeRobot loads, equal to the original with bf16 weights."""
    import numpy as np
    import torch
    from safetensors.numpy import load_file

    from edgeflow.export.checkpoint import load_checkpoint, make_random_checkpoint
    from edgeflow.reference.pack import bf16_to_f32, pack, round_to_bf16, unpack

    ck_dir = make_random_checkpoint(
        tmp_path / "ck",
        cameras=["top"],
        height_px=48,
        width_px=64,
        state_dim=14,
        action_dim=14,
        dim_model=64,
        dim_feedforward=128,
        n_encoder_layers=1,
        chunk_size=10,
        n_action_steps=10,
    )
    meta = pack(ck_dir, tmp_path / "parts", "act", part_mib=0.25)
    assert meta["parts"] > 1 and meta["dropped_training_only"], meta
    assert all(k.startswith("model.vae_encoder") for k in meta["dropped_training_only"])
    assert 0 < meta["max_rel_rounding_error"] <= 2**-8
    dest = unpack(tmp_path / "parts", tmp_path / "pretrained_model", "act")

    original = load_file(str(ck_dir / "model.safetensors"))
    unpacked = load_file(str(dest / "model.safetensors"))
    assert not any(k.startswith("model.vae_encoder") for k in unpacked)
    for key, value in unpacked.items():
        assert np.array_equal(value, bf16_to_f32(round_to_bf16(original[key])).reshape(value.shape)), key

    # The unpacked policy is the original with its weights rounded to bf16: same actions as that.
    rounded = load_checkpoint(ck_dir).policy
    with torch.no_grad():
        for p in rounded.parameters():
            p.copy_(p.to(torch.bfloat16).float())
    restored = load_checkpoint(dest).policy
    assert restored.config.use_vae is False
    torch.manual_seed(0)
    batch = {
        "observation.state": torch.randn(1, 14),
        "observation.images.top": torch.rand(1, 3, 48, 64),
    }
    with torch.no_grad():
        a = rounded.predict_action_chunk(batch)
        b = restored.predict_action_chunk(batch)
    assert torch.allclose(a, b, atol=1e-6), (a - b).abs().max()

    (tmp_path / "parts" / "act.part000").write_bytes(b"corrupt")
    with pytest.raises(DataError, match="missing or corrupt"):
        unpack(tmp_path / "parts", tmp_path / "again", "act")


def test_round_to_bf16_is_round_to_nearest_even():
    import numpy as np

    from edgeflow.reference.pack import bf16_to_f32, round_to_bf16

    x = np.array([1.0, 1.0 + 2**-8, 1.0 + 3 * 2**-8, -2.5, 0.0, 3.0e38], dtype=np.float32)
    got = bf16_to_f32(round_to_bf16(x))
    # 1 + 2^-8 is halfway between 1 and 1 + 2^-7: ties go to the even mantissa (1.0).
    assert got.tolist()[:5] == [1.0, 1.0, 1.0 + 2**-6, -2.5, 0.0]
    assert np.isfinite(got[5])
    assert np.isnan(bf16_to_f32(round_to_bf16(np.array([np.nan], np.float32))))[0]


def test_adopt_publishes_a_packed_policy_as_the_train_stage_output(project, mlflow_uri, monkeypatch):
    """pack adopt writes artifacts/train/act through the stage frame, loadable, and refuses a foreign train.json."""
    import json
    import shutil

    from edgeflow.core.artifacts import verify_manifest
    from edgeflow.export.checkpoint import load_checkpoint
    from edgeflow.reference.pack import adopt, pack
    from tests.reference.test_pack_untrusted import edit_json, repack
    from tests.training.results_fixtures import train_summary

    monkeypatch.chdir(project)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", mlflow_uri)
    ck = _tiny_act(project / "ck", 24, 32)
    parts = project / "parts"
    pack(ck, parts, "act")
    (parts / "act.loss.csv").write_text("step,loss\n1,2.0\n2,1.5\n")
    (parts / "act.train.json").write_text(json.dumps(train_summary("diffusion").to_json()))
    with pytest.raises(DataError, match="not the train.json of policy 'act'"):
        adopt(parts, "act")
    assert not (project / "artifacts" / "train" / "act").exists()

    (parts / "act.train.json").write_text(json.dumps(train_summary("act", device="cuda").to_json()))
    # A pack whose config.json is another policy's is refused, nothing published.
    other = project / "other-parts"
    shutil.copytree(parts, other)
    repack(
        other, "act", lambda f: edit_json(f / "files" / "config.json", lambda d: d.update(type="diffusion"))
    )
    with pytest.raises(DataError, match="the packed policy is a 'diffusion' policy, not 'act'"):
        adopt(other, "act")
    assert not (project / "artifacts" / "train" / "act").exists()

    out = adopt(parts, "act")
    assert verify_manifest(out) == []
    summary = json.loads((out / "train.json").read_text())
    assert summary["steps"] == 2 and summary["weights_dtype"] == "bfloat16"
    assert "FP32 reference" in summary["weights_note"]
    assert (out / "loss.csv").read_text().startswith("step,loss")
    assert load_checkpoint(out / "pretrained_model").policy.config.use_vae is False


@pytest.mark.sim
@pytest.mark.slow
def test_lerobot_client_eval_runs_lerobots_eval_policy_on_gym_alohas_env_with_the_trained_view(tmp_path):
    """LeRobot's own eval_policy runs an edgeflow checkpoint; the env's top image matches edgeflow's sim."""
    import numpy as np

    from edgeflow.control.lerobot_eval import lerobot_evaluate, make_vector_env
    from edgeflow.sim import make_sim_env
    from edgeflow.sim.config import RenderConfig
    from tests.conftest import sim_task_config

    task = sim_task_config(cameras=["top"], image_height_px=48, image_width_px=64, episode_length_s=0.2)
    render = RenderConfig()
    _, venv = make_vector_env(task, render)
    try:
        obs, _ = venv.reset(seed=[123])
        theirs = obs["pixels"]["top"][0].astype(np.float32)
    finally:
        venv.close()
    with make_sim_env(task, render) as env:
        ours = env.reset(seed=123)["observation.images.top"].astype(np.float32)
    # same physics state, same camera, same size and quality: the same picture (up to GL rounding)
    assert theirs.shape == ours.shape == (48, 64, 3)
    assert np.abs(theirs - ours).mean() < 2.0, np.abs(theirs - ours).mean()

    ck = _tiny_act(tmp_path / "ck", 48, 64)
    res = lerobot_evaluate(ck, task, render, episodes=2, first_seed=100000)
    assert res["evaluator"] == "lerobot.scripts.lerobot_eval.eval_policy"
    assert res["seeds"] == [100000, 100001] and res["successes"] == 0 and res["episodes"] == 2
    assert res["ci95_high"] > 0.5 and all(e["max_reward"] == 0.0 for e in res["per_episode"])


def test_publish_copies_the_small_outputs_with_hashes_and_refuses_a_tree_without_eval(tmp_path, mlflow_uri):
    import json

    from edgeflow.core.artifacts import sha256_file
    from edgeflow.reference.publish import publish
    from tests.report.conftest import write_smoke_pipeline

    with pytest.raises(DataError, match="no eval/summary.json"):
        publish(tmp_path / "nothing", tmp_path / "out")
    root = write_smoke_pipeline(tmp_path / "artifacts")
    (root / "train" / "checkpoints" / "act").mkdir(parents=True)
    (root / "train" / "checkpoints" / "act" / "train.json").write_text("{}")  # never published
    index = publish(root, tmp_path / "out")
    out = tmp_path / "out"
    assert "eval/summary.json" in index["files"] and (out / "eval" / "table.md").is_file()
    assert "fidelity/int8/fidelity.json" in index["files"]
    assert not any("checkpoints" in f for f in index["files"])
    f = index["files"]["eval/summary.json"]
    assert (
        f["sha256"]
        == sha256_file(out / "eval" / "summary.json")
        == sha256_file(root / "eval" / "summary.json")
    )
    assert json.loads((out / "published.json").read_text())["files"] == index["files"]
    assert "camera-bench/legacy/manifest.json" in index["files"]  # the report reads its host and params


def test_a_published_report_is_rebuilt_from_the_published_outputs_alone(tmp_path):
    """The committed reference report is rebuilt by today's report code from the folder's own files
    (no artifacts, engines or MLflow runs), and published.json's entries follow the new files."""
    import shutil

    from edgeflow.core.artifacts import sha256_file
    from edgeflow.params.compose import compose_params
    from edgeflow.reference.publish import main as publish_main
    from edgeflow.report.sources import discover

    repo = Path(__file__).resolve().parents[2]
    folder = tmp_path / "reference-cpu"
    shutil.copytree(repo / "results" / "reference" / "reference-cpu", folder)
    (folder / "report" / "report.md").write_text("stale")
    params = tmp_path / "params.yaml"
    params.write_text(
        compose_params(["profile=reference-cpu", "report.probe_int4=false"], conf_dir=repo / "conf")
    )
    with pytest.raises(SystemExit):  # --rebuild-report without --params: argparse's one-line error
        publish_main(["--rebuild-report", str(folder)])
    assert publish_main(["--rebuild-report", str(folder), "--params", str(params)]) == 0
    md = (folder / "report" / "report.md").read_text()
    assert md.startswith("# edgeflow report") and "profile `reference-cpu`" in md
    index = json.loads((folder / "published.json").read_text())
    for rel in ("report/report.md", "report/report.html", "report/metrics.json", "report/series/success.csv"):
        assert index["files"][rel]["sha256"] == sha256_file(folder / rel), rel
    assert index["report_rebuilt"]["profile"] == "reference-cpu"
    assert index["files"]["eval/summary.json"]["sha256"] == sha256_file(folder / "eval" / "summary.json")
    assert "report" not in {o.stage for o in discover(folder).outputs.values()}


def test_a_checkpoint_trained_on_a_gpu_loads_on_this_cpu_for_export_and_eval(tmp_path):
    """A GPU run's preprocessor names "cuda" in its device step (the leased H100's ACT did): export and
    the PyTorch eval condition load it on the CPU all the same, and it predicts."""
    import numpy as np

    from edgeflow.export.checkpoint import PREPROCESSOR_FILE, load_checkpoint
    from edgeflow.training.policy import load_torch_policy

    ck_dir = _tiny_act(tmp_path / "ck", 24, 32)
    pre_json = ck_dir / PREPROCESSOR_FILE
    spec = json.loads(pre_json.read_text())
    steps = [s for s in spec["steps"] if s.get("registry_name") == "device_processor"]
    assert steps, "LeRobot's preprocessor has a device step"
    for s in steps:
        s["config"]["device"] = "cuda"
    pre_json.write_text(json.dumps(spec))

    ck = load_checkpoint(ck_dir)
    assert next(ck.policy.parameters()).device.type == "cpu"
    policy = load_torch_policy(ck_dir, device="cpu", allow_unverified=True)
    obs = {
        "observation.state": np.zeros(14, np.float32),
        "observation.images.top": np.zeros((24, 32, 3), np.uint8),
    }
    chunk = policy.predict_chunk(obs)
    assert chunk.shape == (5, 14) and np.isfinite(chunk).all()
