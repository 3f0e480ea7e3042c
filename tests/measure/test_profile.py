"""The per-op profile of an engine (edgeflow.measure.profile) on a real ONNX Runtime session."""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from edgeflow.measure.profile import profile_ort


def _matmul_relu(path, n: int = 256) -> int:
    """x @ W then Relu; returns the graph's matmul FLOPs per inference."""
    w = numpy_helper.from_array(np.random.default_rng(0).standard_normal((n, n)).astype(np.float32), "W")
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["x", "W"], ["y"]), helper.make_node("Relu", ["y"], ["z"])],
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [n, n])],
        [helper.make_tensor_value_info("z", TensorProto.FLOAT, [n, n])],
        [w],
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), path)
    return 2 * n**3


def test_ort_profile_splits_kernel_time_into_families_and_op_types(tmp_path):
    flops = _matmul_relu(tmp_path / "m.onnx")
    feeds = {"x": np.ones((256, 256), np.float32)}
    prof = profile_ort(tmp_path / "m.onnx", feeds, runs=3, threads=1, family_flops={"matmul": flops})
    assert prof["runs"] == 3 and prof["model_run_ms"] > 0 and prof["kernel_ms_per_inference"] > 0
    fams = prof["families"]
    assert set(fams) == {"conv", "matmul", "other"} and fams["conv"]["ms_per_inference"] == 0
    assert abs(sum(f["share"] for f in fams.values()) - 1) < 1e-9
    assert fams["matmul"]["gflops"] > 0 and "gflops" not in fams["conv"]
    rows = prof["by_op_type"]
    ms = [r["ms_per_inference"] for r in rows]
    assert ms == sorted(ms, reverse=True)
    assert {r["op_type"] for r in rows} >= {"MatMul"} and all(r["nodes"] == 1 for r in rows)
    matmul_row = next(r for r in rows if r["op_type"] == "MatMul")
    assert matmul_row["ms_per_inference"] == fams["matmul"]["ms_per_inference"]
