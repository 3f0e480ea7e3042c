"""Where an engine spends its time: its runtime's own profiler (ONNX Runtime's, OpenVINO's PERF_COUNT), per op type.

Used to say what bounds an engine that misses a target (measured, not guessed): the share of
kernel time per op type, and the FLOP rate each op type achieves when its FLOPs are known.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.optional import require

log = logging.getLogger(__name__)

# Kernels ORT runs for the source graph's Conv / MatMul+Gemm after fusion and quantization.
FAMILIES = {
    "conv": ("Conv", "FusedConv", "QLinearConv", "ConvInteger", "NhwcFusedConv"),
    "matmul": (
        "MatMul",
        "FusedMatMul",
        "QLinearMatMul",
        "MatMulIntegerToFloat",
        "MatMulInteger",
        "Gemm",
        "FusedGemm",
        "QGemm",
        "DynamicQuantizeMatMul",
        "Attention",
        "MultiHeadAttention",
    ),
}


def profile_ort(
    model_path: str | os.PathLike[str],
    feeds: dict[str, np.ndarray],
    runs: int = 5,
    threads: int = 0,
    family_flops: dict[str, int] | None = None,
) -> dict[str, Any]:
    """Run ``runs`` inferences under ORT's profiler; per-op-type kernel time (ms per inference).

    Args:
        model_path: the engine's .onnx file.
        feeds: one set of graph inputs.
        runs: profiled inferences (after one unprofiled-equivalent warm-up that is dropped).
        threads: intra-op threads (0: ORT's default).
        family_flops: ``{"conv": …, "matmul": …}`` FLOPs per inference of the source graph, to turn
            each family's kernel time into an achieved rate.
    """
    ort = require("onnxruntime", "profiling an engine")
    with tempfile.TemporaryDirectory(prefix="edgeflow-prof-") as tmp:
        so = ort.SessionOptions()
        so.enable_profiling = True
        so.profile_file_prefix = str(Path(tmp) / "ort")
        so.log_severity_level = 3
        if threads:
            so.intra_op_num_threads = threads
        sess = ort.InferenceSession(str(model_path), so, providers=["CPUExecutionProvider"])
        for _ in range(runs + 1):
            sess.run(None, feeds)
        trace = sess.end_profiling()
        events = json.loads(Path(trace).read_text())
    # Node events are emitted before their model_run event: attribute them to runs by timestamp and
    # drop the first run (warm-up).
    run_windows = [
        (ev["ts"], ev["ts"] + ev["dur"])
        for ev in events
        if ev.get("cat") == "Session" and ev.get("name") == "model_run"
    ]
    keep = run_windows[1:]
    model_run_us = [hi - lo for lo, hi in keep]
    by_op: dict[str, float] = defaultdict(float)
    count: dict[str, int] = defaultdict(int)
    for ev in events:
        if ev.get("cat") != "Node" or not str(ev.get("name", "")).endswith("_kernel_time"):
            continue
        ts = ev["ts"]
        if not any(lo <= ts <= hi for lo, hi in keep):
            continue
        op = ev.get("args", {}).get("op_name", "?")
        by_op[op] += ev["dur"]
        count[op] += 1
    n = max(1, len(keep))
    summary = _summary(by_op, count, n, FAMILIES, family_flops)
    return {
        "runs": n,
        "model_run_ms": float(np.median(model_run_us)) / 1000.0 if model_run_us else None,
        **summary,
    }


# OpenVINO runtime node types per family (the compiled graph's layerType / node_type).
OV_FAMILIES = {
    "conv": ("Convolution", "GroupConvolution"),
    "matmul": (
        "FullyConnected",
        "FullyConnectedQuantizedLegacy",
        "FullyConnectedQuantized",
        "MatMul",
        "ScaledDotProductAttention",
        "MHA",
    ),
}


def profile_openvino(
    folder: str | os.PathLike[str],
    feeds: dict[str, np.ndarray],
    runs: int = 5,
    threads: int = 0,
    family_flops: dict[str, int] | None = None,
) -> dict[str, Any]:
    """Per-node time of an OpenVINO engine from its own performance counters (``PERF_COUNT``).

    Aggregated per node type and per kernel (``exec_type``: ``brgemm_avx512_amx_i8``, …), ms per
    inference over ``runs`` profiled inferences after one dropped warm-up. Same shape as
    :func:`profile_ort`'s result, plus ``by_kernel``.
    """
    import time

    from edgeflow.engines.manifest import read_engine_manifest
    from edgeflow.engines.openvino import compile_model

    ov = require("openvino", "profiling an OpenVINO engine")
    folder = Path(folder)
    manifest = read_engine_manifest(folder)
    xml = folder / manifest["model_file"]  # read_engine_manifest checked both names
    model = ov.Core().read_model(
        str(xml), str(folder / (manifest.get("weights_file") or xml.with_suffix(".bin").name))
    )
    compiled = compile_model(model, manifest["runtime_config"], threads or None, profile=True)
    req = compiled.create_infer_request()
    req.infer(feeds)
    by_op: dict[str, float] = defaultdict(float)
    by_kernel: dict[str, float] = defaultdict(float)
    count: dict[str, int] = defaultdict(int)
    wall = []
    for _ in range(runs):
        t0 = time.perf_counter()
        req.infer(feeds)
        wall.append(time.perf_counter() - t0)
        for p in req.get_profiling_info():
            us = p.real_time.total_seconds() * 1e6
            if us <= 0:
                continue
            by_op[p.node_type] += us
            by_kernel[f"{p.node_type}:{p.exec_type}"] += us
            count[p.node_type] += 1
    n = max(1, runs)
    summary = _summary(by_op, count, n, OV_FAMILIES, family_flops)
    total = sum(by_op.values())
    return {
        "runs": n,
        "model_run_ms": float(np.median(wall)) * 1000.0,
        **summary,
        "by_kernel": [
            {"kernel": k, "ms_per_inference": us / n / 1000.0, "share": us / total if total else 0.0}
            for k, us in sorted(by_kernel.items(), key=lambda kv: -kv[1])[:15]
        ],
    }


def _summary(
    by_op: dict[str, float],
    count: dict[str, int],
    n: int,
    families_of: dict[str, tuple[str, ...]],
    family_flops: dict[str, int] | None,
) -> dict[str, Any]:
    """Per-op-type rows and per-family totals (conv, matmul, other) from kernel microseconds summed
    over ``n`` inferences; a family's achieved GFLOP/s where its FLOPs per inference are given."""
    total = sum(by_op.values())

    def part(us: float) -> dict[str, float]:
        return {"ms_per_inference": us / n / 1000.0, "share": us / total if total else 0.0}

    families: dict[str, dict[str, float]] = {}
    for fam, ops in families_of.items():
        us = sum(by_op.get(o, 0.0) for o in ops)
        families[fam] = part(us)
        if family_flops and family_flops.get(fam) and us > 0:
            families[fam]["gflops"] = family_flops[fam] / (us / n / 1e6) / 1e9
    families["other"] = part(total - sum(sum(by_op.get(o, 0.0) for o in ops) for ops in families_of.values()))
    rows = [
        {"op_type": op, **part(us), "nodes": count[op] // n}
        for op, us in sorted(by_op.items(), key=lambda kv: -kv[1])
    ]
    return {"kernel_ms_per_inference": total / n / 1000.0, "families": families, "by_op_type": rows}


def profile_engine(
    folder: str | os.PathLike[str],
    feeds: dict[str, np.ndarray],
    runs: int = 5,
    threads: int = 0,
    family_flops: dict[str, int] | None = None,
) -> dict[str, Any]:
    """The per-op profile of an engine folder with its own backend's profiler."""
    from edgeflow.engines.manifest import read_engine_manifest

    m = read_engine_manifest(folder)
    if m["backend"] == "openvino":
        return profile_openvino(folder, feeds, runs, threads, family_flops)
    if m["backend"] == "onnxruntime":
        return profile_ort(Path(folder) / m["model_file"], feeds, runs, threads, family_flops)
    raise ValueError(f"no profiler for backend {m['backend']!r}; known: onnxruntime, openvino")
