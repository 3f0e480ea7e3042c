"""The bench library on real ONNX Runtime engines: FLOPs, peak, golden round trip, fidelity, timing."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from edgeflow.core.errors import DataError
from edgeflow.measure.fidelity import GOLDEN_NPZ, engine_fidelity, load_golden
from edgeflow.measure.flops import graph_flops
from edgeflow.measure.peak import measure_peak
from edgeflow.measure.timing import BenchmarkError, Candidate, Protocol, measure_candidates, speedups
from tests.measure import tiny


@pytest.fixture(scope="module")
def engines(tmp_path_factory):
    return tiny.make_engines(tmp_path_factory.mktemp("engines"))


@pytest.fixture(scope="module")
def golden(tmp_path_factory, engines):
    return tiny.make_golden(tmp_path_factory.mktemp("golden"), engines["fp32"])


def test_flops_of_a_known_graph_for_every_precision(engines):
    f = graph_flops(tiny.fp32_model())
    assert f["total_flops"] == tiny.expected_flops()
    assert f["by_op"] == {"Conv": 2 * 4 * 64 * 27, "MatMul": 2 * 8 * 15} and f["nodes_unknown_shape"] == 0
    # The fp16 and QDQ int8 graphs do the same arithmetic.
    for p in ("fp16", "int8"):
        assert graph_flops(engines[p] / "model.onnx")["total_flops"] == tiny.expected_flops(), p


def test_flops_of_gemm_and_batched_matmul():
    from onnx import TensorProto, helper

    g = helper.make_graph(
        [
            helper.make_node("MatMul", ["a", "b"], ["c"]),
            helper.make_node("Gemm", ["c2", "w"], ["d"], transB=1),
        ],
        "g",
        [
            helper.make_tensor_value_info("a", TensorProto.FLOAT, [8, 16, 32]),
            helper.make_tensor_value_info("b", TensorProto.FLOAT, [32, 4]),
            helper.make_tensor_value_info("c2", TensorProto.FLOAT, [5, 7]),
            helper.make_tensor_value_info("w", TensorProto.FLOAT, [3, 7]),
        ],
        [
            helper.make_tensor_value_info("c", TensorProto.FLOAT, [8, 16, 4]),
            helper.make_tensor_value_info("d", TensorProto.FLOAT, [5, 3]),
        ],
    )
    f = graph_flops(helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]))
    assert f["by_op"] == {"MatMul": 2 * 8 * 16 * 32 * 4, "Gemm": 2 * 5 * 7 * 3}


def test_flops_of_a_corrupt_file_is_one_line(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08garbage")
    with pytest.raises(DataError, match="not a readable ONNX model") as exc:
        graph_flops(bad)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("precision", ["fp32", "fp16", "int8"])
def test_peak_matmul_is_measured_for_each_precision(precision):
    r = measure_peak(precision, sizes=[64, 128], min_duration_s=0.05, threads=1)
    assert r["peak_gflops"] > 0.05 and r["precision"] == precision
    assert set(r["by_method"][r["method"]]) == {"64", "128"}


def test_golden_round_trip_and_tamper_detection(golden, tmp_path):
    g = load_golden(golden)
    assert g.frames == 6 and g.reference.shape == (6, tiny.CHUNK, tiny.ADIM)
    assert g.observation(0)[tiny.IMG].dtype == np.uint8 and g.observation(0)[tiny.IMG].shape == (
        tiny.H,
        tiny.W,
        3,
    )
    import shutil

    bad = tmp_path / "g"
    shutil.copytree(golden, bad)
    with open(bad / GOLDEN_NPZ, "ab") as f:
        f.write(b"x")
    with pytest.raises(DataError, match="differs from golden.json"):
        load_golden(bad)
    with pytest.raises(DataError, match="run 'dvc repro fidelity-golden'"):
        load_golden(tmp_path / "nowhere")


def test_fidelity_of_real_engines_against_golden(engines, golden):
    from edgeflow.engines import load_engine_policy

    g = load_golden(golden)
    reps = {p: engine_fidelity(load_engine_policy(engines[p]), g, 5.0) for p in engines}
    assert reps["fp32"]["max_abs_diff"] == 0.0 and reps["fp32"]["within_tolerance"]
    assert 0 < reps["fp16"]["max_abs_diff"] < reps["int8"]["max_abs_diff"]
    assert all(r["output_shape"] == [tiny.CHUNK, tiny.ADIM] for r in reps.values())
    assert len(reps["int8"]["per_dim_max_pct"]) == tiny.ADIM
    # What the fidelity stage writes: the report as a typed result, unchanged by the round trip.
    from edgeflow.measure.results import FidelityResult

    for p, r in reps.items():
        r.update(precision=p, backend="onnxruntime", engine=str(engines[p]))
        assert FidelityResult.from_json(r, f"fidelity@{p}").to_json() == r


def test_timing_protocol_measures_each_engine_in_its_own_process(engines, golden):
    cands = [
        Candidate(p, "edgeflow.engines:load_engine_policy", (str(engines[p]),), {"threads": 1})
        for p in ("fp32", "int8")
    ]
    res = measure_candidates(
        cands, golden, Protocol(warmup_iters=3, min_duration_s=0.2, min_iters=5, repeats=2), progress=False
    )
    for p in ("fp32", "int8"):
        r = res[p]
        assert len(r["latencies_ms"]) == 2 and all(len(x) >= 5 for x in r["latencies_ms"])
        assert r["summary"]["p50_ms"] > 0 and r["mean_ms_95"]["runs"] == 2
        assert r["peak_rss_mb"] >= r["loaded_rss_mb"] > 0 and r["output_shape"] == [tiny.CHUNK, tiny.ADIM]
        assert r["golden_sha256"] == load_golden(golden).sha256
    # Each worker's own peak (not the parent's, which ru_maxrss would carry across the exec).
    import resource

    parent_peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    assert all(res[p]["peak_rss_mb"] < parent_peak_mb for p in ("fp32", "int8")), (parent_peak_mb, res)
    sp = speedups(res, "fp32")
    assert set(sp) == {"int8"} and sp["int8"]["mean"] > 0
    # The measured values are what benchmark.json's typed candidate reads, unchanged by the round trip.
    from edgeflow.measure.results import CandidateResult

    for p in ("fp32", "int8"):
        raw = {**res[p], "backend": "onnxruntime", "precision": p}
        assert CandidateResult.from_json(p, raw).to_json() == raw


def test_a_candidate_that_cannot_load_fails_instead_of_being_skipped(golden, tmp_path):
    cands = [Candidate("missing", "edgeflow.engines:load_engine_policy", (str(tmp_path / "none"),))]
    with pytest.raises(BenchmarkError, match="missing: DataError: .*engine.json: not found"):
        measure_candidates(
            cands, golden, Protocol(warmup_iters=0, min_duration_s=0, min_iters=1, repeats=1), progress=False
        )


def test_device_half_imports_without_torch_lerobot_or_mlflow():
    code = (
        "import sys\n"
        "import edgeflow.measure.stages.fidelity, edgeflow.measure.stages.benchmark, edgeflow.measure.stages.feasibility\n"
        "import edgeflow.measure.fidelity, edgeflow.measure.timing, edgeflow.measure.inference\n"
        "import edgeflow.measure.feasibility, edgeflow.measure.flops, edgeflow.measure.peak, edgeflow.engines\n"
        "bad = [m for m in ('torch', 'lerobot', 'mlflow') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_device_half_is_python_310_syntax():
    import ast
    from pathlib import Path

    import edgeflow.measure

    for f in Path(edgeflow.measure.__file__).parent.rglob("*.py"):
        ast.parse(f.read_text(), feature_version=(3, 10))


def test_the_benchmarks_engine_size_counts_every_file_the_engine_loads(tmp_path):
    """An ONNX Runtime engine whose weights are external data: the benchmark's file size (the report's
    size column) is model.onnx and its data file, not the graph file alone (nor OpenVINO's model.xml:
    engines/test_openvino.py)."""
    import onnx

    from edgeflow.core.artifacts import read_json, sha256_file, write_json
    from edgeflow.measure.config import BenchmarkSectionConfig, PeakConfig
    from edgeflow.measure.inference import benchmark_engines

    eng = tiny.make_engines(tmp_path / "engines", precisions=("fp32",))["fp32"]
    model = onnx.load(str(eng / "model.onnx"))
    onnx.save(
        model,
        str(eng / "model.onnx"),
        save_as_external_data=True,
        location="model.onnx.data",
        size_threshold=256,
    )
    write_json(
        eng / "engine.json",
        {**read_json(eng / "engine.json"), "model_sha256": sha256_file(eng / "model.onnx")},
    )
    golden = tiny.make_golden(tmp_path / "golden", eng, frames=2)
    cfg = BenchmarkSectionConfig(
        baseline="none",
        warmup_iters=1,
        min_duration_s=0.01,
        min_iters=2,
        repeats=1,
        threads=1,
        peak=PeakConfig(sizes=[16], min_duration_s=0.01),
    )
    res = benchmark_engines({"engine_fp32": eng}, golden, cfg, checkpoint=None, progress=False)
    size = res["results"]["engine_fp32"]["file_size_bytes"]
    data = (eng / "model.onnx.data").stat().st_size
    assert data >= 4 * 108  # the conv weights at least
    assert size == (eng / "model.onnx").stat().st_size + data
