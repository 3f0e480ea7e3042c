"""Engine build benchmark: export, calibrate and build fp32 / fp16 / int8 ONNX Runtime engines of a
random-weight ACT, and record sizes, build time, build memory, layer-report counts and deviations.

    python -m edgeflow.export.bench_engines --size paper --out artifacts/bench   # -> engines.json

``paper``: 3 cameras 3x480x640, 14-dim state/action, chunk 100, ResNet18, dim_model 512, 4 encoder
layers, 1 decoder layer; ``small``, ``tiny``: :data:`edgeflow.export.sizes.SIZES`. Calibration is
MinMax on ``--calib-samples`` synthetic observations (a handful keeps RAM sane; never paper-size
entropy: shared/MEASURED.md measured a 24 GB peak).
Deviations are measured on ``--frames`` other synthetic observations, per action dimension, as a
fraction of the (synthetic) action range.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.artifacts import sha256_file, write_json
from edgeflow.export.sizes import SIZES

log = logging.getLogger(__name__)


def _obs(rng: np.random.Generator, cams: list[str], h: int, w: int, stats: dict) -> dict[str, np.ndarray]:
    mean, std = stats["observation.state"]["mean"], stats["observation.state"]["std"]
    obs = {"observation.state": (mean + std * rng.normal(size=mean.shape)).astype(np.float32)}
    for c in cams:
        obs[f"observation.images.{c}"] = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return obs


def run_engines_bench(
    out: str | Path,
    size: str = "paper",
    calib_samples: int = 4,
    frames: int = 4,
    work_dir: str | None = None,
    threads: int = 0,
) -> dict[str, Any]:
    from edgeflow.engines import load_engine_policy
    from edgeflow.engines.build import BuildEngineConfig, build_engine
    from edgeflow.engines.policy import preprocess
    from edgeflow.export.calibrate import CalibrateConfig, compute_ranges, save_calibration_set
    from edgeflow.export.checkpoint import (
        load_checkpoint,
        make_random_checkpoint,
        policy_summary,
        synthetic_stats,
    )
    from edgeflow.export.onnx_export import deviation_metrics, export_act, torch_reference_chunk

    spec = SIZES[size]
    cams, h, w = list(spec.cameras), spec.height_px, spec.width_px
    tmp = Path(work_dir) if work_dir else Path(tempfile.mkdtemp(prefix="edgeflow-bench-engines-"))
    tmp.mkdir(parents=True, exist_ok=True)
    stats = synthetic_stats(spec.state_dim, spec.state_dim, cams)
    make_random_checkpoint(
        tmp / "ck",
        cameras=cams,
        height_px=h,
        width_px=w,
        state_dim=spec.state_dim,
        action_dim=spec.state_dim,
        stats=stats,
        **spec.act_config(),
    )
    ck = load_checkpoint(tmp / "ck")
    info = export_act(ck, tmp / "model.onnx")
    ckpt_bytes = sum(p.stat().st_size for p in (tmp / "ck").glob("*.safetensors"))
    export = {
        "policy": policy_summary(ck),
        "inputs": info["inputs"],
        "outputs": info["outputs"],
        "normalization": ck.normalization(),
        "onnx_sha256": sha256_file(tmp / "model.onnx"),
    }
    rng = np.random.default_rng(0)
    feeds = [
        preprocess(_obs(rng, cams, h, w, stats), export["inputs"], export["normalization"])
        for _ in range(calib_samples)
    ]
    arrays = {k: np.concatenate([f[k] for f in feeds]) for k in feeds[0]}
    calib = tmp / "calibrate"
    calib.mkdir(exist_ok=True)
    cinfo = save_calibration_set(
        calib, arrays, [(0, i) for i in range(calib_samples)], {"source_onnx_sha256": export["onnx_sha256"]}
    )
    ccfg = CalibrateConfig(method="minmax", batch_size=2)
    t0 = time.perf_counter()
    from edgeflow.engines.memory import MemorySampler

    with MemorySampler() as cmem:
        compute_ranges(tmp / "model.onnx", arrays, ccfg, calib / "calibration_table.json")
    cinfo.update(
        {
            "method": "minmax",
            "op_types": list(ccfg.op_types),
            "table_sha256": sha256_file(calib / "calibration_table.json"),
        }
    )
    write_json(calib / "calibration.json", cinfo)
    calib_s = time.perf_counter() - t0
    eval_obs = [_obs(np.random.default_rng(100 + i), cams, h, w, stats) for i in range(frames)]
    act_range = stats["action"]["max"] - stats["action"]["min"]
    torch_ref = np.stack([torch_reference_chunk(ck, o) for o in eval_obs])
    res: dict[str, Any] = {
        "size": size,
        "cameras": cams,
        "image_hw": [h, w],
        "config": spec.act_config(),
        "params": info["params"],
        "checkpoint_mb": ckpt_bytes / 1e6,
        "onnx_mb": info["onnx_bytes"] / 1e6,
        "onnx_nodes": info["nodes"],
        "export_s": info["export_s"],
        "calibration": {
            "method": "minmax",
            "samples": calib_samples,
            "duration_s": calib_s,
            **cmem.result.as_metrics(),
        },
        "engines": {},
    }
    cfg = BuildEngineConfig(threads=threads)
    fp32_out = None
    for p in ("fp32", "fp16", "int8"):
        m = build_engine(
            tmp / "model.onnx",
            p,
            tmp / "engines" / p,
            export=export,
            cfg=cfg,
            calib_dir=calib if p == "int8" else None,
        )
        import json

        from edgeflow.engines.layers import LAYERS_JSON, LayersReport

        layers_json = tmp / "engines" / p / LAYERS_JSON
        layers = LayersReport.from_json(json.loads(layers_json.read_text()), str(layers_json))
        pol = load_engine_policy(tmp / "engines" / p, threads=threads or None)
        got = np.stack([pol.predict_chunk(o) for o in eval_obs])
        del pol
        fp32_out = got if p == "fp32" else fp32_out
        summ = layers.as_run.to_json()
        res["engines"][p] = {
            "model_mb": m["model_bytes"] / 1e6,
            "build_s": m["build"]["build_s"],
            **m["build"]["memory"],
            "layers_graph": {k: v for k, v in layers.graph.to_json().items() if k != "components"},
            "layers_runtime": {k: v for k, v in summ.items()},
            "headline": layers.headline,
            "vs_torch": deviation_metrics(torch_ref, got, act_range),
            "vs_fp32": deviation_metrics(fp32_out, got, act_range),
        }
        for key in ("per_dim_max_dev_of_range",):
            res["engines"][p]["vs_torch"].pop(key)
        log.info("%s: %s", p, layers.headline)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "engines.json", res)
    return res


def main(argv: list[str] | None = None) -> None:
    from edgeflow.core.entry import run_main

    p = argparse.ArgumentParser(
        prog="python -m edgeflow.export.bench_engines", description=__doc__.splitlines()[0]
    )
    p.add_argument("--out", default="artifacts/bench", help="folder for engines.json")
    p.add_argument("--size", choices=sorted(SIZES), default="paper")
    p.add_argument("--calib-samples", type=int, default=4, help="MinMax calibration samples (default 4)")
    p.add_argument("--frames", type=int, default=4, help="observations for the deviations (default 4)")
    p.add_argument("--threads", type=int, default=0, help="ORT intra-op threads (0: default)")
    p.add_argument("--work-dir", default=None, help="keep checkpoint, ONNX and engines here")
    args = p.parse_args(argv)

    def _run() -> int:
        run_engines_bench(args.out, args.size, args.calib_samples, args.frames, args.work_dir, args.threads)
        print(f"{args.out}/engines.json")
        return 0

    run_main(_run, prog="bench engines")


if __name__ == "__main__":
    main()
