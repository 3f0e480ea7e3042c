"""Floating-point work of an ONNX graph, from its (inferred) tensor shapes.

Counts the matrix work that dominates a vision-transformer policy: ``Conv`` (and ``ConvInteger``,
``QLinearConv``), ``MatMul`` (and ``MatMulInteger``, ``QLinearMatMul``, ``FusedMatMul``), ``Gemm``,
and the attention ops (``Attention`` / ``MultiHeadAttention``: the two batched products
``Q Kᵀ`` and ``softmax · V``). One multiply-add = 2 FLOPs. Element-wise ops, norms and softmax are
not counted (they are a few percent of the total for ACT); the op types not counted are listed.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from typing import Any

from edgeflow.core.errors import DataError
from edgeflow.core.optional import require

CONV_OPS = ("Conv", "ConvInteger", "QLinearConv", "FusedConv")
MATMUL_OPS = ("MatMul", "MatMulInteger", "QLinearMatMul", "FusedMatMul")
GEMM_OPS = ("Gemm", "FusedGemm")
ATTENTION_OPS = ("Attention", "MultiHeadAttention")
COUNTED_OPS = CONV_OPS + MATMUL_OPS + GEMM_OPS + ATTENTION_OPS


def _shapes(model: Any) -> dict[str, list[int | None]]:
    onnx = require("onnx", "counting FLOPs")
    try:
        inferred = onnx.shape_inference.infer_shapes(model, strict_mode=False, data_prop=True)
    except Exception:  # shape inference can refuse contrib ops; fall back to what the graph declares
        inferred = model
    out: dict[str, list[int | None]] = {}
    g = inferred.graph
    for vi in list(g.value_info) + list(g.input) + list(g.output):
        t = vi.type.tensor_type
        if t.HasField("shape"):
            out[vi.name] = [d.dim_value if d.HasField("dim_value") else None for d in t.shape.dim]
    for init in g.initializer:
        out[init.name] = list(init.dims)
    return out


def _known(shape: list[int | None] | None) -> bool:
    return shape is not None and all(d is not None and d > 0 for d in shape)


def _prod(xs: list[int]) -> int:
    return math.prod(xs) if xs else 1


def _matmul_flops(a: list[int], b: list[int]) -> int:
    """2·M·K·N times the broadcast batch, for numpy-style matmul shapes."""
    if len(a) == 1:
        a = [1, *a]
    if len(b) == 1:
        b = [*b, 1]
    m, k = a[-2], a[-1]
    n = b[-1]
    batch_a, batch_b = a[:-2], b[:-2]
    width = max(len(batch_a), len(batch_b))
    batch_a = [1] * (width - len(batch_a)) + batch_a
    batch_b = [1] * (width - len(batch_b)) + batch_b
    batch = _prod([max(x, y) for x, y in zip(batch_a, batch_b, strict=True)])
    return 2 * batch * m * k * n


def _attr(node: Any, name: str, default: Any) -> Any:
    for a in node.attribute:
        if a.name == name:
            if a.type == a.INT:
                return a.i
            if a.type == a.INTS:
                return list(a.ints)
            if a.type == a.FLOAT:
                return a.f
    return default


def node_flops(node: Any, shapes: dict[str, list[int | None]]) -> int | None:
    """FLOPs of one node, or None when its shapes are unknown (or it is not a counted op)."""
    op = node.op_type
    ins = list(node.input)
    if op in MATMUL_OPS:
        ia, ib = (0, 3) if op == "QLinearMatMul" else (0, 1)
        a, b = shapes.get(ins[ia]), shapes.get(ins[ib])
        if not (_known(a) and _known(b)):
            return None
        return _matmul_flops(list(a), list(b))
    if op in GEMM_OPS:
        a, b = shapes.get(ins[0]), shapes.get(ins[1])
        if not (_known(a) and _known(b)):
            return None
        m, k = (a[1], a[0]) if _attr(node, "transA", 0) else (a[0], a[1])
        n = b[0] if _attr(node, "transB", 0) else b[1]
        return 2 * m * k * n
    if op in CONV_OPS:
        iw = 3 if op == "QLinearConv" else 1
        w, y = shapes.get(ins[iw]), shapes.get(node.output[0])
        if not (_known(w) and _known(y)):
            return None
        # Each output element: (C_in / group) · prod(kernel) multiply-adds.
        return 2 * _prod(list(y)) * _prod(list(w[1:]))
    if op in ATTENTION_OPS:
        # q: [B, S, hidden]; k, v: [B, S_kv, hidden] (MultiHeadAttention) or packed (Attention).
        q = shapes.get(ins[0])
        y = shapes.get(node.output[0])
        if not (_known(q) and _known(y)):
            return None
        k_shape = shapes.get(ins[1]) if op == "MultiHeadAttention" and len(ins) > 1 else None
        s_kv = k_shape[1] if _known(k_shape) and len(k_shape) == 3 else q[1]
        batch, s_q, hidden = y[0], y[1], y[2]
        flops = 2 * 2 * batch * s_q * s_kv * hidden  # QKᵀ and softmax·V
        if op == "Attention":  # its packed input projection is inside the op
            flops += 2 * batch * s_q * q[2] * 3 * hidden
        return flops
    return None


def graph_flops(model_or_path: Any) -> dict[str, Any]:
    """FLOPs of one inference of an ONNX model (path or ModelProto), by op type.

    Returns ``{"total_flops", "by_op": {op: flops}, "nodes_counted", "nodes_unknown_shape",
    "uncounted_op_types"}``. Raises DataError for a file ONNX cannot read.
    """
    onnx = require("onnx", "counting FLOPs")
    if isinstance(model_or_path, (str, os.PathLike)):
        try:
            model = onnx.load(os.fspath(model_or_path))
        except Exception as exc:
            raise DataError(
                f"{model_or_path}: not a readable ONNX model ({type(exc).__name__}); re-export it"
            ) from exc
    else:
        model = model_or_path
    shapes = _shapes(model)
    by_op: dict[str, int] = defaultdict(int)
    counted = unknown = 0
    uncounted: set[str] = set()
    for node in model.graph.node:
        if node.op_type not in COUNTED_OPS:
            uncounted.add(node.op_type)
            continue
        f = node_flops(node, shapes)
        if f is None:
            unknown += 1
            continue
        by_op[node.op_type] += f
        counted += 1
    return {
        "total_flops": int(sum(by_op.values())),
        "by_op": dict(sorted(by_op.items())),
        "nodes_counted": counted,
        "nodes_unknown_shape": unknown,
        "uncounted_op_types": sorted(uncounted),
    }
