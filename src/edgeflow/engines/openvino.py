"""OpenVINO backend: the runtime half (device-safe) of an ``openvino`` engine, and its layer report.

An ``openvino`` engine folder holds the OpenVINO IR (``model.xml`` + ``model.bin``, written by
:mod:`edgeflow.engines.build_openvino`) and ``engine.json``, whose ``runtime_config`` is the exact
compile configuration the engine was built, checked and measured with (the precision hint above
all: OpenVINO's CPU plugin defaults to bf16 on AMX machines, so an fp32 engine must say ``f32``).
Nothing here imports torch; OpenVINO is imported when an engine is opened.

The per-layer report reads OpenVINO's *compiled* graph (``CompiledModel.get_runtime_model()``):
every node the CPU plugin really executes, with its ``runtimePrecision`` (i8/u8, bf16, f16, f32),
the kernel it chose (``primitiveType``: ``brgemm_avx512_amx_int8``, ``jit_avx512_bf16`` …) and the
ONNX nodes fused into it (``originalLayersNames``, which carry the exporter's module scopes).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.errors import DataError
from edgeflow.core.optional import require
from edgeflow.engines.manifest import engine_file

# edgeflow precision → OpenVINO's INFERENCE_PRECISION_HINT for the float part of the graph.
FLOAT_HINTS: dict[str, str] = {"fp32": "f32", "bf16": "bf16", "fp16": "f16"}
# OpenVINO runtimePrecision → edgeflow's precision names.
_RUNTIME_PRECISION = {
    "i8": "int8",
    "u8": "int8",
    "i4": "int4",
    "u4": "int4",
    "bf16": "bf16",
    "f16": "fp16",
    "f32": "fp32",
}
# Runtime-graph node types that move or reorder data rather than compute (not counted as layers).
_NON_LAYERS = {
    "Input",
    "Output",
    "Parameter",
    "Result",
    "Const",
    "Constant",
    "Reorder",
    "Reshape",
    "Transpose",
    "Concatenation",
    "Convert",
    "Gather",
    "Split",
    "Squeeze",
    "Unsqueeze",
    "ShapeOf",
    "StridedSlice",
    "Broadcast",
    "Tile",
}
# Runtime node types whose work is a matrix product (what the matrix units accelerate).
MATRIX_LAYERS = {
    "Convolution",
    "FullyConnected",
    "FullyConnectedQuantizedLegacy",
    "FullyConnectedQuantized",
    "MatMul",
    "Deconvolution",
    "ScaledDotProductAttention",
    "MHA",
    "GroupConvolution",
}


def runtime_config(precision: str, float_precision: str | None = None) -> dict[str, str]:
    """The compile configuration of an engine of ``precision`` (int8: its float part's precision)."""
    fp = float_precision if precision == "int8" else precision
    if fp not in FLOAT_HINTS:
        raise DataError(f"no OpenVINO precision hint for '{fp}'; known: {', '.join(FLOAT_HINTS)}")
    # LATENCY: one stream, all threads on one request (a control loop asks one chunk at a time).
    return {"INFERENCE_PRECISION_HINT": FLOAT_HINTS[fp], "PERFORMANCE_HINT": "LATENCY"}


def compile_model(
    model: Any, config: Mapping[str, str], threads: int | None = None, profile: bool = False
) -> Any:
    """``ov.Core().compile_model`` on the CPU with ``config`` (+ thread count and profiling)."""
    ov = require("openvino", "running an OpenVINO engine")
    cfg: dict[str, Any] = dict(config)
    threads = threads or int(os.environ.get("EDGEFLOW_OV_THREADS", "0") or 0)
    if threads:
        cfg["INFERENCE_NUM_THREADS"] = int(threads)
    if profile:
        cfg["PERF_COUNT"] = True
    core = ov.Core()
    try:
        return core.compile_model(model, "CPU", cfg)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DataError(f"OpenVINO cannot compile the engine ({first[:200]}); rebuild it") from exc


class OpenVINORunner:
    """feeds → outputs for one OpenVINO engine (one infer request, reused: batch 1, one stream)."""

    def __init__(
        self,
        model: str | os.PathLike[str] | Any,
        config: Mapping[str, str],
        threads: int | None = None,
        weights: str | os.PathLike[str] | None = None,
    ):
        ov = require("openvino", "running an OpenVINO engine")
        if isinstance(model, (str, os.PathLike)):
            try:
                # the weights named explicitly: OpenVINO would otherwise read <model>.bin, whatever
                # file engine.json names (and the integrity check hashed)
                model = (
                    ov.Core().read_model(os.fspath(model), os.fspath(weights))
                    if weights is not None
                    else ov.Core().read_model(os.fspath(model))
                )
            except RuntimeError as exc:
                raise DataError(
                    f"{model}: OpenVINO cannot read the IR ({str(exc)[:160]}); rebuild it"
                ) from exc
        self.compiled = compile_model(model, config, threads)
        self.request = self.compiled.create_infer_request()
        self.outputs = [(o.get_any_name(), o) for o in self.compiled.outputs]

    def __call__(self, feeds: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.request.infer(dict(feeds))
        return {name: self.request.get_tensor(port).data.copy() for name, port in self.outputs}


def make_runner(folder: Path, manifest: Mapping[str, Any], threads: int | None = None) -> OpenVINORunner:
    """Runner for an ``openvino`` engine folder, compiled with the configuration it was built with."""
    path = engine_file(folder, manifest["model_file"], "model_file")
    if path.suffix != ".xml":
        raise DataError(f"{path}: an openvino engine needs an OpenVINO IR (.xml + .bin) model file")
    weights = engine_file(
        folder, manifest.get("weights_file") or path.with_suffix(".bin").name, "weights_file"
    )
    if not weights.is_file():
        raise DataError(f"{weights}: the IR's weights file is missing; rebuild the engine")
    if "runtime_config" not in manifest:
        raise DataError(f"{folder}/engine.json: no runtime_config; rebuild the engine with this edgeflow")
    return OpenVINORunner(path, manifest["runtime_config"], threads, weights=weights)


# ------------------------------------------------------------------------------------- the report


def runtime_layers(compiled: Any) -> list[dict[str, Any]]:
    """Every compute node of a compiled model's runtime graph with the precision it executes in."""
    from edgeflow.engines.layers import component_of

    layers = []
    for op in compiled.get_runtime_model().get_ordered_ops():
        info = {k: str(v.astype(str)) for k, v in op.get_rt_info().items()}
        ltype = info.get("layerType", op.get_type_name())
        if ltype in _NON_LAYERS:
            continue
        original = [n for n in info.get("originalLayersNames", "").split(",") if n]
        comp = next(
            (c for c in map(component_of, original or [op.get_friendly_name()]) if c != "other"), "other"
        )
        rp = info.get("runtimePrecision", "").lower()
        layers.append(
            {
                "name": op.get_friendly_name(),
                "op_type": ltype,
                "component": comp,
                "precision": _RUNTIME_PRECISION.get(rp, "other"),
                "runtime_precision": rp,
                "kernel": info.get("primitiveType", ""),
                "matrix": ltype in MATRIX_LAYERS,
                "original_layers": len(original),
            }
        )
    return layers


def kernel_summary(layers: list[Mapping[str, Any]]) -> dict[str, Any]:
    """Which matrix layers run on AMX tiles, VNNI / AVX-512 or other kernels, by precision."""
    out: dict[str, dict[str, int]] = {}
    for layer in layers:
        if not layer["matrix"]:
            continue
        k = layer["kernel"]
        unit = "amx" if "amx" in k else "avx512" if "avx512" in k else "avx2" if "avx2" in k else "other"
        slot = out.setdefault(layer["precision"], {})
        slot[unit] = slot.get(unit, 0) + 1
    return out
