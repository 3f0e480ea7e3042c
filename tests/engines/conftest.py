"""A small ACT export (random weights, 1 camera 48x64) and a calibration folder, built once per session."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ACT_SMALL = dict(
    dim_model=32,
    dim_feedforward=64,
    n_heads=2,
    n_encoder_layers=1,
    n_decoder_layers=1,
    chunk_size=5,
    n_action_steps=5,
    latent_dim=8,
    n_vae_encoder_layers=1,
)


def export_small_act(root: Path, cameras=("top",), seed: int = 0) -> tuple[Path, dict]:
    """Random small ACT → root/model.onnx; returns (path, export.json-like dict)."""
    from edgeflow.core.artifacts import sha256_file
    from edgeflow.export.checkpoint import load_checkpoint, make_random_checkpoint, policy_summary
    from edgeflow.export.onnx_export import export_act

    make_random_checkpoint(
        root / "ck",
        cameras=list(cameras),
        height_px=48,
        width_px=64,
        state_dim=14,
        action_dim=14,
        seed=seed,
        **ACT_SMALL,
    )
    ck = load_checkpoint(root / "ck")
    info = export_act(ck, root / "model.onnx")
    export = {
        "policy": policy_summary(ck),
        "inputs": info["inputs"],
        "outputs": info["outputs"],
        "normalization": ck.normalization(),
        "onnx_sha256": sha256_file(root / "model.onnx"),
    }
    return root / "model.onnx", export


def write_calibration(root: Path, export: dict, n: int = 6, method: str = "minmax", seed: int = 0) -> Path:
    """A calibrate-stage-shaped folder from normalized random inputs (real ORT calibration)."""
    from edgeflow.core.artifacts import sha256_file, write_json
    from edgeflow.export.calibrate import CalibrateConfig, compute_ranges, save_calibration_set

    rng = np.random.default_rng(seed)
    arrays = {i["name"]: rng.normal(size=(n, *i["shape"][1:])).astype(np.float32) for i in export["inputs"]}
    root.mkdir(parents=True, exist_ok=True)
    info = save_calibration_set(
        root, arrays, [(0, i) for i in range(n)], {"source_onnx_sha256": export["onnx_sha256"]}
    )
    cfg = CalibrateConfig(method=method, num_bins=128)
    compute_ranges(root.parent / "model.onnx", arrays, cfg, root / "calibration_table.json")
    info.update(
        {
            "method": method,
            "op_types": list(cfg.op_types),
            "table_sha256": sha256_file(root / "calibration_table.json"),
        }
    )
    write_json(root / "calibration.json", info)
    return root


@pytest.fixture(scope="session")
def small_export(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("small_act")
    onnx_path, export = export_small_act(root)
    calib = write_calibration(root / "calibrate", export)
    return {"root": root, "onnx": onnx_path, "export": export, "calib": calib}


@pytest.fixture(scope="session")
def built_engines(small_export: dict, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from edgeflow.engines.build import BuildEngineConfig, build_engine

    out = tmp_path_factory.mktemp("engines")
    folders = {}
    for p in ("fp32", "fp16", "int8"):
        build_engine(
            small_export["onnx"],
            p,
            out / p,
            export=small_export["export"],
            cfg=BuildEngineConfig(backend="onnxruntime"),
            calib_dir=small_export["calib"] if p == "int8" else None,
        )
        folders[p] = out / p
    return folders


def observation(seed: int = 0, cameras=("top",)) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs = {"observation.state": rng.normal(0, 0.3, 14).astype(np.float32)}
    for c in cameras:
        obs[f"observation.images.{c}"] = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    return obs
