"""Per-layer precision report: which layers of an engine run INT8 / FP16 / FP32, by component.

The seed's finding was that general-purpose calibration quantized ACT's ResNet18 backbone but none
of its transformer layers; this module computes that table for every engine.

- ONNX Runtime: from the engine's graph (a compute node is INT8 when its float inputs come from
  DequantizeLinear; FP16 when it computes in float16) *and* from the graph ORT actually runs after
  its optimizations (``optimized.onnx`` written by a session: fused QLinear*/MatMulInteger kernels
  are INT8, leftover Q/DQ pairs are overhead).
- OpenVINO: from the compiled (runtime) graph the CPU plugin executes, node by node
  (:func:`edgeflow.engines.openvino.runtime_layers`): its ``runtimePrecision`` and kernel.
- TensorRT: from the engine inspector's layer information JSON
  (``IEngineInspector.get_engine_information(LayerInformationFormat.JSON)`` with detailed profiling
  verbosity): each layer's ``Outputs[0]["Format/Datatype"]`` names its precision.

Components come from the node-name scopes the exporter writes (``/m/backbone/…``, ``/m/encoder/…``).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from edgeflow.core.errors import DataError

COMPONENTS = ("vision_backbone", "transformer_encoder", "transformer_decoder", "heads", "denoiser", "other")
TRANSFORMER = ("transformer_encoder", "transformer_decoder")
# Precisions a layer is counted in (anything else is "other").
LAYER_PRECISIONS = ("int8", "bf16", "fp16", "fp32")

# Scope patterns (searched in a node name) → component, first match wins.
_SCOPES: tuple[tuple[str, str], ...] = (
    (
        r"action_head|encoder_robot_state_input_proj|encoder_latent_input_proj|encoder_env_state_input_proj"
        r"|encoder_1d_feature_pos_embed|decoder_pos_embed",
        "heads",
    ),
    (r"(^|/)(m/)?backbone(/|\.|$)|encoder_img_feat_input_proj|encoder_cam_feat_pos_embed", "vision_backbone"),
    (r"(^|/)(m/)?encoder(/|\.|$)", "transformer_encoder"),
    (r"(^|/)(m/)?decoder(/|\.|$)", "transformer_decoder"),
    (r"(^|/)unet(/|\.|$)", "denoiser"),
)
_SCOPE_RE = [(re.compile(p), c) for p, c in _SCOPES]

# Op types that are data movement / bookkeeping rather than a "layer" (not counted).
_NON_LAYER_OPS = {
    "QuantizeLinear",
    "DequantizeLinear",
    "Cast",
    "Constant",
    "Shape",
    "Gather",
    "Unsqueeze",
    "Squeeze",
    "Reshape",
    "Transpose",
    "Concat",
    "Slice",
    "Identity",
    "Flatten",
    "Expand",
    "ConstantOfShape",
    "Split",
    "Range",
    "Equal",
    "Where",
    "ReorderInput",
    "ReorderOutput",
    "DynamicQuantizeLinear",
}
# Kernels that compute in integer arithmetic after ORT's optimizations.
_ORT_INT8_KERNELS = {
    "QLinearConv",
    "QLinearMatMul",
    "MatMulInteger",
    "ConvInteger",
    "QGemm",
    "QLinearAdd",
    "QLinearMul",
    "QLinearSoftmax",
    "QAttention",
    "DynamicQuantizeMatMul",
    "MatMulIntegerToFloat",
    "QLinearGlobalAveragePool",
    "QLinearSigmoid",
    "QLinearConcat",
    "QLinearLeakyRelu",
    "QLinearAveragePool",
    "QLinearReduceMean",
    "QLinearWhere",
    "QLinearConvTranspose",
    "QLinearMaxPool",
    "QLinearLayerNormalization",
}


def component_of(name: str) -> str:
    """The model component a node/layer name belongs to (``other`` when no scope matches)."""
    for rx, comp in _SCOPE_RE:
        if rx.search(name):
            return comp
    return "other"


def summarize(layers: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Counts per component and precision, plus the headline "transformer layers running INT8: X of Y".

    Precisions are int8, bf16, fp16 and fp32 (anything else counts as ``other``); the headline names
    BF16 only when some layer runs in it (OpenVINO on a CPU with AMX/AVX512-BF16).
    """
    layers = list(layers)
    by: dict[str, dict[str, int]] = {}
    for layer in layers:
        comp = by.setdefault(
            layer["component"], {"layers": 0, "int8": 0, "bf16": 0, "fp16": 0, "fp32": 0, "other": 0}
        )
        comp["layers"] += 1
        prec = layer["precision"] if layer["precision"] in LAYER_PRECISIONS else "other"
        comp[prec] += 1
    tf = {p: sum(by.get(c, {}).get(p, 0) for c in TRANSFORMER) for p in ("layers", *LAYER_PRECISIONS)}
    bb = by.get("vision_backbone", {"layers": 0, "int8": 0, "bf16": 0, "fp16": 0})
    bf16_any = any(v["bf16"] for v in by.values())
    tf_bf16 = f", BF16: {tf['bf16']}" if bf16_any else ""
    bb_bf16 = f", BF16: {bb.get('bf16', 0)}" if bf16_any else ""
    return {
        "components": {c: by[c] for c in COMPONENTS if c in by},
        "layers_total": len(layers),
        "int8_layers": sum(v["int8"] for v in by.values()),
        "bf16_layers": sum(v["bf16"] for v in by.values()),
        "fp16_layers": sum(v["fp16"] for v in by.values()),
        "transformer_layers": tf["layers"],
        "transformer_int8_layers": tf["int8"],
        "transformer_bf16_layers": tf["bf16"],
        "transformer_fp16_layers": tf["fp16"],
        "backbone_layers": bb["layers"],
        "backbone_int8_layers": bb["int8"],
        "backbone_bf16_layers": bb.get("bf16", 0),
        "headline": f"transformer layers running INT8: {tf['int8']} of {tf['layers']} (FP16: {tf['fp16']}{tf_bf16}); "
        f"backbone layers running INT8: {bb['int8']} of {bb['layers']} (FP16: {bb.get('fp16', 0)}{bb_bf16})",
    }


# ------------------------------------------------------------------------------------------- ONNX


def _float_type_of(model: Any) -> dict[str, int]:
    types: dict[str, int] = {}
    for vi in list(model.graph.value_info) + list(model.graph.input) + list(model.graph.output):
        if vi.type.HasField("tensor_type"):
            types[vi.name] = vi.type.tensor_type.elem_type
    for init in model.graph.initializer:
        types[init.name] = init.data_type
    return types


def onnx_layers(model: Any, runtime: bool = False) -> list[dict[str, Any]]:
    """Each compute node of an ONNX graph with its precision.

    In a QDQ graph (``runtime=False``) a node is int8 when every activation input comes from a
    DequantizeLinear (what ORT fuses into an integer kernel); a float op that merely reads a tensor
    another consumer needed quantized stays fp32. In the graph ORT runs after optimization
    (``runtime=True``) only integer kernels (QLinear*, MatMulInteger, QGemm, …) count as int8.
    A node computing in float16 is fp16.
    """
    from onnx import TensorProto

    try:
        from onnx import shape_inference

        model = shape_inference.infer_shapes(model)
    except Exception:  # large or contrib-op graphs: fall back to the types the file records
        pass
    types = _float_type_of(model)
    inits = {i.name for i in model.graph.initializer}
    producer = {out: node for node in model.graph.node for out in node.output}
    layers = []
    for node in model.graph.node:
        if node.op_type in _NON_LAYER_OPS:
            continue
        acts = [
            i
            for i in node.input
            if i and i not in inits and not (i in producer and producer[i].op_type == "Constant")
        ]
        if (
            node.op_type in _ORT_INT8_KERNELS
            or not runtime
            and acts
            and all(i in producer and producer[i].op_type == "DequantizeLinear" for i in acts)
        ):
            prec = "int8"
        elif node.output and types.get(node.output[0]) == TensorProto.FLOAT16:
            prec = "fp16"
        else:
            prec = "fp32"
        comp = component_of(node.name)
        if comp == "other":  # fused nodes get new names: their tensors keep the original scopes
            comp = next(
                (c for c in map(component_of, list(node.input) + list(node.output)) if c != "other"), "other"
            )
        layers.append({"name": node.name, "op_type": node.op_type, "component": comp, "precision": prec})
    return layers


def ort_report(
    model_path: str | os.PathLike[str], optimized_path: str | os.PathLike[str] | None = None
) -> dict[str, Any]:
    """The report of an ORT engine: the graph as built and (if given) the graph ORT runs."""
    from edgeflow.core.optional import require

    onnx = require("onnx", "the per-layer precision report")
    built = onnx_layers(onnx.load(str(model_path), load_external_data=False))
    report: dict[str, Any] = {"source": "onnx-graph", "graph": summarize(built), "layers": built}
    if optimized_path is not None and Path(optimized_path).is_file():
        runtime = onnx_layers(onnx.load(str(optimized_path), load_external_data=False), runtime=True)
        report["runtime"] = summarize(runtime)
        report["runtime_layers"] = runtime
        report["runtime_qdq_nodes_left"] = sum(
            1
            for n in onnx.load(str(optimized_path), load_external_data=False).graph.node
            if n.op_type in ("QuantizeLinear", "DequantizeLinear")
        )
    report["headline"] = report.get("runtime", report["graph"])["headline"]
    return report


# --------------------------------------------------------------------------------------- TensorRT


def trt_precision(datatype: str) -> str:
    """TensorRT's ``Format/Datatype`` string (``"Int8 NC/32HW32"``, ``"Row major linear FP32"``,
    ``"Channel major FP16 format where channel % 8 == 0"``) → int8 | bf16 | fp16 | fp32 | other."""
    d = datatype.lower()
    if "int8" in d or "fp8" in d:
        return "int8"
    if "bf16" in d:
        return "bf16"
    if "fp16" in d or "half" in d:
        return "fp16"
    if "fp32" in d or "float" in d:
        return "fp32"
    return "other"


def trt_layers(info: Mapping[str, Any] | str) -> list[dict[str, Any]]:
    """Layers from TensorRT's engine-inspector JSON (``{"Layers": [...], "Bindings": [...]}``).

    With ``ProfilingVerbosity.DETAILED`` each layer is an object with ``Name``, ``LayerType``,
    ``Inputs``/``Outputs`` (each with ``Format/Datatype``) and ``TacticName``; with less verbosity
    TensorRT emits bare layer-name strings, which carry no precision (a one-line error says so).
    """
    if isinstance(info, str):
        try:
            info = json.loads(info)
        except json.JSONDecodeError as exc:
            raise DataError(
                f"engine inspector output is not JSON ({exc}); rebuild with detailed profiling"
            ) from exc
    if not isinstance(info, Mapping) or "Layers" not in info:
        raise DataError("engine inspector JSON has no 'Layers'; rebuild with ProfilingVerbosity.DETAILED")
    layers = []
    for layer in info["Layers"]:
        if isinstance(layer, str):
            raise DataError(
                "engine inspector lists layer names only; rebuild with ProfilingVerbosity.DETAILED"
            )
        ltype = layer.get("LayerType", "")
        if ltype in ("Reformat", "NoOp", "Shuffle", "Constant"):
            continue
        outputs = layer.get("Outputs") or [{}]
        prec = trt_precision(str(outputs[0].get("Format/Datatype", "")))
        name = layer.get("Name", "")
        # a fused layer's name joins its ONNX nodes with " + "; the first names the component
        first = re.split(r" \+ |\|\|", name.removeprefix("PWN(").strip())[0]
        layers.append(
            {
                "name": name,
                "op_type": ltype,
                "component": component_of(first),
                "precision": prec,
                "tactic": layer.get("TacticName", ""),
            }
        )
    return layers


def trt_report(info: Mapping[str, Any] | str) -> dict[str, Any]:
    """The report of a TensorRT engine from its inspector JSON."""
    layers = trt_layers(info)
    summary = summarize(layers)
    return {
        "source": "tensorrt-inspector",
        "graph": summary,
        "layers": layers,
        "headline": summary["headline"],
    }
