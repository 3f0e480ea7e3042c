"""What runs is what was validated: an engine or checkpoint is checked against its manifest at every
load (engines, fidelity, the stage frame's record), a changed byte is refused with one line naming the
file, and ``--allow-unverified`` is the only way round it (logged and recorded)."""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from edgeflow.core.artifacts import read_json, sha256_file, stage_output
from edgeflow.core.integrity import IntegrityError, verify_artifact
from tests.measure import tiny


def flip_a_weight_byte(model: Path) -> None:
    """Flip one byte inside an initializer's raw data: the file still parses and passes the ONNX
    checker, it just computes something else (the careless-user case of the issue)."""
    import onnx

    data = bytearray(model.read_bytes())
    m = onnx.load(str(model))
    raw = max((t.raw_data for t in m.graph.initializer), key=len)
    at = data.find(raw) + len(raw) // 2
    data[at] ^= 0x01
    model.write_bytes(bytes(data))
    onnx.checker.check_model(onnx.load(str(model)))


@pytest.fixture
def artifacts(tmp_path):
    """artifacts/ with build-engine/{fp32,int8} written by the stage frame (manifests) and a golden."""
    root = tmp_path / "artifacts"
    src = tiny.make_engines(tmp_path / "built", precisions=("fp32", "int8"))
    for p, d in src.items():
        with stage_output(root / "build-engine" / p, stage=f"build-engine@{p}") as tmp:
            shutil.copytree(d, tmp, dirs_exist_ok=True)
    tiny.make_golden(root / "fidelity-golden", root / "build-engine" / "fp32")
    return root


def test_a_flipped_byte_in_an_engine_is_refused_naming_the_file(artifacts):
    from edgeflow.engines import load_engine_policy

    engine = artifacts / "build-engine" / "int8"
    ok = load_engine_policy(engine)
    assert ok.integrity["verified"] and ok.integrity["sha256"]["model.onnx"] == sha256_file(
        engine / "model.onnx"
    )
    flip_a_weight_byte(engine / "model.onnx")
    with pytest.raises(IntegrityError, match=r"int8/model.onnx: does not match the sha256") as info:
        load_engine_policy(engine)
    assert "--allow-unverified" in str(info.value) and "\n" not in str(info.value)
    pol = load_engine_policy(engine, allow_unverified=True)
    assert pol.integrity["verified"] is False and pol.integrity["allowed_unverified"] is True
    assert np.isfinite(pol.predict_chunk(tiny.observations(1)[0])).all()


def test_an_engine_copied_without_its_stage_manifest_still_checks_engine_json(artifacts, tmp_path):
    engine = tmp_path / "loose"
    shutil.copytree(artifacts / "build-engine" / "int8", engine)
    (engine / "manifest.json").unlink()
    eng = read_json(engine / "engine.json")
    eng["model_sha256"] = sha256_file(engine / "model.onnx")
    (engine / "engine.json").write_text(json.dumps(eng))
    assert verify_artifact(engine, what="engine")["verified"]
    flip_a_weight_byte(engine / "model.onnx")
    with pytest.raises(IntegrityError, match="loose/model.onnx"):
        verify_artifact(engine, what="engine")


def test_a_checkpoint_is_checked_against_its_train_stage_manifest(tmp_path):
    out = tmp_path / "artifacts" / "train" / "act"
    with stage_output(out, stage="train@act") as tmp:
        (tmp / "pretrained_model").mkdir()
        (tmp / "pretrained_model" / "model.safetensors").write_bytes(b"weights" * 100)
        (tmp / "loss.csv").write_text("step,loss\n")
    ckpt = out / "pretrained_model"
    rec = verify_artifact(ckpt, what="checkpoint")
    assert rec["verified"] and list(rec["sha256"]) == ["pretrained_model/model.safetensors"]
    (out / "loss.csv").write_text("edited\n")  # outside the checkpoint: not what runs
    assert verify_artifact(ckpt, what="checkpoint")["verified"]
    (ckpt / "model.safetensors").write_bytes(b"other" * 100)
    with pytest.raises(IntegrityError, match="pretrained_model/model.safetensors: does not match"):
        verify_artifact(ckpt, what="checkpoint")


def test_fidelity_refuses_a_changed_engine_and_keeps_its_previous_output(artifacts):
    from edgeflow.core.sections import BaseConfig, DeviceConfig, PathsConfig
    from edgeflow.measure.config import FidelitySectionConfig, FidelityStageConfig
    from edgeflow.measure.stages.fidelity import run as fidelity_stage

    cfg = FidelityStageConfig(
        base=BaseConfig(profile="smoke"),
        paths=PathsConfig(artifacts=str(artifacts)),
        fidelity=FidelitySectionConfig(),
        device=DeviceConfig(),
    )
    args = argparse.Namespace(precision="int8")
    fidelity_stage(cfg, args)
    out = artifacts / "fidelity" / "int8"
    manifest = read_json(out / "manifest.json")
    # The stage's record names the engine's hashes as they were verified when it loaded.
    (loaded,) = manifest["loaded"]
    assert loaded["verified"] and loaded["sha256"]["model.onnx"] == sha256_file(
        artifacts / "build-engine" / "int8" / "model.onnx"
    )
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    flip_a_weight_byte(artifacts / "build-engine" / "int8" / "model.onnx")
    with pytest.raises(IntegrityError, match="build-engine/int8/model.onnx"):
        fidelity_stage(cfg, args)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # --allow-unverified (the stage scripts' flag) runs it and says so in the record.
    from edgeflow.core.integrity import allow_unverified_everywhere

    allow_unverified_everywhere()
    try:
        fidelity_stage(cfg, args)
    finally:
        allow_unverified_everywhere(False)
    (loaded,) = read_json(out / "manifest.json")["loaded"]
    assert loaded["verified"] is False and loaded["allowed_unverified"] is True


def test_a_bare_file_no_manifest_covers_loads_with_its_hash_recorded(tmp_path, caplog):
    f = tmp_path / "hand-made.onnx"
    f.write_bytes(b"x" * 10)
    rec = verify_artifact(f, what="ONNX graph")
    assert rec["verified"] is False and rec["reason"] == "no manifest covers it"
    assert rec["sha256"] == {"hand-made.onnx": sha256_file(f)}
    assert "cannot be verified" in caplog.text


@pytest.mark.skipif(importlib.util.find_spec("openvino") is None, reason="openvino is not installed")
def test_an_openvino_engine_without_its_stage_manifest_checks_its_weights_too(tmp_path):
    """An OpenVINO engine's weights live in model.bin, beside the model.xml engine.json names: a copy
    without its stage manifest (fetched, or sent by hand) is checked on both of engine.json's hashes."""
    import openvino as ov

    from edgeflow.engines import load_engine_policy

    onnx_dir = tiny.make_engines(tmp_path / "built", precisions=("fp32",))["fp32"]
    engine = tmp_path / "ov"
    engine.mkdir()
    ov.save_model(
        ov.convert_model(str(onnx_dir / "model.onnx")), str(engine / "model.xml"), compress_to_fp16=False
    )
    eng = read_json(onnx_dir / "engine.json")
    eng.update(
        backend="openvino",
        model_file="model.xml",
        model_sha256=sha256_file(engine / "model.xml"),
        weights_file="model.bin",
        weights_sha256=sha256_file(engine / "model.bin"),
        runtime_config={},
    )
    (engine / "engine.json").write_text(json.dumps(eng))
    ok = load_engine_policy(engine)
    assert ok.integrity["verified"] and ok.integrity["sha256"]["model.bin"] == eng["weights_sha256"]
    data = bytearray((engine / "model.bin").read_bytes())
    data[len(data) // 2] ^= 0x01
    (engine / "model.bin").write_bytes(bytes(data))
    with pytest.raises(IntegrityError, match=r"ov/model.bin: does not match the sha256") as info:
        load_engine_policy(engine)
    assert "\n" not in str(info.value)


def test_benchmark_refuses_a_changed_engine_in_one_line_and_records_what_it_loaded(artifacts):
    """The benchmark's workers load the engines in processes of their own: the stage verifies them in
    its own process first, so a changed byte stops it with one line (exit 2, the previous output
    kept) and a clean run's manifest lists each engine it loaded with its sha256."""
    import sys

    import yaml

    from tests.conftest import REPO, run_cmd

    root, engine = artifacts.parent, artifacts / "build-engine" / "int8"
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["benchmark"].update(
        baseline="none",
        warmup_iters=1,
        min_duration_s=0.05,
        min_iters=3,
        repeats=1,
        threads=1,
        with_fp32_engine=False,
        peak={"sizes": [64], "min_duration_s": 0.05},
    )
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    cmd = [sys.executable, "-m", "edgeflow.measure.stages.benchmark", "int8"]
    env = {"EDGEFLOW_TRACKING": "0"}
    run_cmd(cmd, cwd=root, env=env)
    out = artifacts / "benchmark" / "int8"
    (loaded,) = read_json(out / "manifest.json")["loaded"]
    assert loaded["verified"] and loaded["path"].endswith("build-engine/int8")
    assert loaded["sha256"]["model.onnx"] == sha256_file(engine / "model.onnx")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    flip_a_weight_byte(engine / "model.onnx")
    proc = run_cmd(cmd, cwd=root, check=False, env=env)
    lines = [ln for ln in proc.stderr.splitlines() if "error:" in ln]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "build-engine/int8/model.onnx: does not match the sha256" in lines[0]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # --allow-unverified runs it; the record says so (the workers' loads inherit the flag).
    run_cmd([*cmd, "--allow-unverified"], cwd=root, env=env)
    (loaded,) = read_json(out / "manifest.json")["loaded"]
    assert loaded["verified"] is False and loaded["allowed_unverified"] is True
