"""The OpenVINO backend on a small ACT export: real OpenVINO, real NNCF, the runtime graph's report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from edgeflow.core.errors import ConfigError
from edgeflow.core.optional import is_available
from edgeflow.engines import load_engine_policy
from edgeflow.engines.build import BuildEngineConfig, build_engine
from edgeflow.engines.build_openvino import OpenVINOConfig, OpenVINOInt8Config, check_native
from edgeflow.engines.cpu import CpuInfo, cpu_info, default_backend, parse_cpuinfo, resolve_backend
from tests.engines.conftest import observation

pytestmark = pytest.mark.skipif(not is_available("openvino"), reason="openvino is not installed")

SPR = "processor\t: 0\nmodel name\t: Intel(R) Xeon(R)\nflags\t\t: fpu avx2 avx512f avx512_vnni amx_tile amx_int8 amx_bf16 avx512_bf16 avx512_fp16\n"
ZEN3 = "processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu avx2 fma\n"
ORIN = "processor\t: 0\nFeatures\t: fp asimd asimddp sha2\nCPU part\t: 0xd42\n"


def test_backend_is_picked_by_the_cpu_and_forcing_still_wins():
    spr, zen3, orin = (parse_cpuinfo(t, m) for t, m in ((SPR, "x86_64"), (ZEN3, "x86_64"), (ORIN, "aarch64")))
    assert spr.flags == tuple(sorted(spr.flags)) and "amx_int8" in spr.flags and "fpu" not in spr.flags
    assert default_backend(spr)[0] == "openvino" and "amx_int8" in default_backend(spr)[1]
    assert default_backend(zen3)[0] == "onnxruntime" and default_backend(orin)[0] == "onnxruntime"
    assert resolve_backend("onnxruntime", spr)["reason"] == "forced by build_engine.backend=onnxruntime"
    assert spr.native("bf16") and spr.native("fp16") and not zen3.native("bf16") and zen3.native("fp32")


def test_a_precision_without_native_instructions_is_refused():
    with pytest.raises(ConfigError) as exc:
        check_native("fp16", CpuInfo("x86_64", "old", ("avx2", "avx512f")))
    assert "would compute it in FP32" in str(exc.value) and "avx512_fp16" in str(exc.value)


def _cfg(**int8) -> BuildEngineConfig:
    return BuildEngineConfig(
        backend="openvino",
        openvino=OpenVINOConfig(
            int8=OpenVINOInt8Config(
                **{"subset_size": 3, "validation_samples": 3, "ranking_subset_size": 2, **int8}
            )
        ),
    )


@pytest.fixture(scope="module")
def ov_engines(small_export, tmp_path_factory):
    out = tmp_path_factory.mktemp("ov")
    ms = {}
    for p in ("fp32", "bf16", "int8"):
        if not cpu_info().native(p):
            continue
        ms[p] = build_engine(
            small_export["onnx"],
            p,
            out / p,
            export=small_export["export"],
            cfg=_cfg(),
            calib_dir=small_export["calib"],
        )
    return out, ms


def test_fp32_engine_is_self_contained_ir_with_its_compile_config(ov_engines, small_export):
    out, ms = ov_engines
    m = ms["fp32"]
    assert m["backend"] == "openvino" and m["model_file"] == "model.xml" and m["weights_file"] == "model.bin"
    assert m["runtime_config"]["INFERENCE_PRECISION_HINT"] == "f32"  # the CPU plugin's default is bf16 on AMX
    assert m["backend_selection"]["requested"] == "openvino" and "cpu" in m["backend_selection"]
    assert {p.name for p in (out / "fp32").iterdir()} == {
        "model.xml",
        "model.bin",
        "engine.json",
        "layers.json",
    }
    obs = observation()
    ov_chunk = load_engine_policy(out / "fp32", threads=1).predict_chunk(obs)
    from edgeflow.engines.ort import OrtRunner
    from edgeflow.engines.policy import EnginePolicy

    ort = EnginePolicy(
        {**small_export["export"], "backend": "onnxruntime", "precision": "fp32"},
        OrtRunner(small_export["onnx"]),
    )
    np.testing.assert_allclose(ov_chunk, ort.predict_chunk(obs), rtol=1e-4, atol=1e-4)


@pytest.mark.skipif(not cpu_info().native("bf16"), reason="no AMX-BF16 / AVX512-BF16 here")
def test_bf16_engine_runs_bf16_on_the_matrix_units(ov_engines):
    out, ms = ov_engines
    rep = json.loads((out / "bf16" / "layers.json").read_text())
    assert rep["source"] == "openvino-runtime-graph"
    assert rep["matrix"]["bf16_layers"] == rep["matrix"]["layers_total"] > 0
    assert "BF16:" in rep["headline"] and rep["matrix"]["transformer_bf16_layers"] > 0
    assert set(rep["kernels"]) == {"bf16"}


@pytest.mark.skipif(not cpu_info().native("int8"), reason="no AMX-INT8 / VNNI here")
def test_int8_engine_accuracy_control_holds_the_bound_and_reports_reverted_layers(ov_engines, small_export):
    out, ms = ov_engines
    m = ms["int8"]
    q = m["build"]["int8"]
    assert m["calibration_method"] == "nncf" and m["calibration_sha256"]
    assert q["calibration_samples"] == [0, 1, 2] and q["validation_samples"] == [3, 4, 5]
    assert q["validation_overlap"] == 0 and q["met_bound"] and q["validation_worst_dim_pct"] <= 4.0
    rep = json.loads((out / "int8" / "layers.json").read_text())
    rev = rep["int8_reverted"]
    assert rev["accuracy_control"] == "blocks" and isinstance(rev["reverted_layers"], list)
    assert rep["matrix"]["int8_layers"] > 0  # what really executes in int8, read from the compiled graph
    kernels = {x["kernel"] for x in rep["runtime_layers"] if x["precision"] == "int8"}
    assert kernels and all(("amx" in k or "avx512" in k or "vnni" in k or "jit" in k) for k in kernels)
    chunk = load_engine_policy(out / "int8", threads=1).predict_chunk(observation())
    assert chunk.shape == (5, 14) and np.isfinite(chunk).all()


def test_peak_has_bf16_only_through_openvino_and_records_its_kernel():
    from edgeflow.measure.peak import measure_peak

    if not cpu_info().native("bf16"):
        pytest.skip("no bf16 matrix units here")
    r = measure_peak("bf16", sizes=[128], min_duration_s=0.05, threads=1)
    assert r["method"] == "openvino_FullyConnected" and r["peak_gflops"] > 0
    assert r["openvino_kernels"]["128"]["runtime_precision"] == "bf16"


DEVICE_SCRIPT = r"""
import json, sys
import numpy as np
from edgeflow.engines import load_engine_policy
pol = load_engine_policy(sys.argv[1], threads=1)
obs = {"observation.state": np.zeros(14, np.float32), "observation.images.top": np.zeros((48, 64, 3), np.uint8)}
chunk = pol.predict_chunk(obs)
print(json.dumps({"python": sys.version_info[:2], "torch": "torch" in sys.modules, "backend": pol.backend,
                  "shape": list(chunk.shape), "finite": bool(np.isfinite(chunk).all())}))
"""


def test_openvino_engine_loads_on_the_device_python_310_without_torch(ov_engines, tmp_path):
    import os
    import subprocess

    from tests.conftest import REPO

    device_py = REPO / ".venv-device" / "venv" / "bin" / "python"
    if not device_py.exists():
        pytest.skip("no device venv (make device-env)")
    probe = subprocess.run([str(device_py), "-c", "import openvino"], capture_output=True, timeout=60)
    if probe.returncode != 0:
        pytest.skip("the device venv predates the openvino device extra (make device-env)")
    out, ms = ov_engines
    prec = "int8" if "int8" in ms else "fp32"
    (tmp_path / "device_side.py").write_text(DEVICE_SCRIPT)
    proc = subprocess.run(
        [str(device_py), str(tmp_path / "device_side.py"), str(out / prec)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO / "src")},
        timeout=180,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res == {"python": [3, 10], "torch": False, "backend": "openvino", "shape": [5, 14], "finite": True}


def test_blocks_follow_the_exporters_scopes():
    from edgeflow.engines.build_openvino import block_of

    assert block_of("/encoder/layers.2/linear2/MatMul") == "transformer_encoder.layers.2"
    assert block_of("/decoder/layers.0/multihead_attn/MatMul_1") == "transformer_decoder.layers.0"
    assert block_of("/backbone/layer3/layer3.0/conv1/Conv") == "vision_backbone.layer3"
    assert block_of("/backbone/conv1/Conv") == "vision_backbone.stem"
    assert block_of("/action_head/MatMul") == "heads"


def test_the_openvino_weights_that_load_are_the_ones_engine_json_names_and_hashes(ov_engines, tmp_path):
    """engine.json's weights_file is hashed; OpenVINO read <model>.bin whatever it named. Now the named
    (and checked) file is the one loaded, and a model or weights file outside the folder is refused."""
    import shutil

    from edgeflow.core.errors import DataError

    out, ms = ov_engines
    original = load_engine_policy(out / "fp32").predict_chunk(observation(3))
    eng = tmp_path / "fp32"
    shutil.copytree(out / "fp32", eng)
    (eng / "model.bin").rename(eng / "weights.bin")
    (eng / "model.bin").write_bytes(bytes((eng / "weights.bin").stat().st_size))  # zeros: other weights
    manifest = json.loads((eng / "engine.json").read_text())
    (eng / "engine.json").write_text(json.dumps({**manifest, "weights_file": "weights.bin"}))
    got = load_engine_policy(eng).predict_chunk(observation(3))
    np.testing.assert_array_equal(got, original)

    for key, name in (
        ("model_file", str(out / "fp32" / "model.xml")),
        ("model_file", "../fp32/model.xml"),
        ("weights_file", "/etc/hostname"),
    ):
        (eng / "engine.json").write_text(json.dumps({**manifest, key: name}))
        with pytest.raises(DataError, match=f"{key} '{name}' is not a file name inside the engine folder"):
            load_engine_policy(eng)


def test_an_engines_size_counts_every_file_it_loads(ov_engines, tmp_path):
    """The benchmark's and the report's engine size: OpenVINO's model.xml and model.bin, an ONNX
    model's external data; not the model file alone (model.xml is the graph, a small part)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from edgeflow.core.errors import DataError
    from edgeflow.engines.manifest import engine_bytes, read_engine_manifest

    out, ms = ov_engines
    folder = out / "fp32"
    xml, weights = (folder / "model.xml").stat().st_size, (folder / "model.bin").stat().st_size
    assert weights > xml
    assert engine_bytes(folder, read_engine_manifest(folder)) == xml + weights == ms["fp32"]["model_bytes"]

    w = numpy_helper.from_array(np.ones((256, 256), np.float32), "w")
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 256])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 256])
    graph = helper.make_graph([helper.make_node("MatMul", ["x", "w"], ["y"])], "g", [x], [y], [w])
    ort = tmp_path / "ort"
    ort.mkdir()
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.save(
        model, ort / "model.onnx", save_as_external_data=True, location="model.onnx.data", size_threshold=0
    )
    total = (ort / "model.onnx").stat().st_size + (ort / "model.onnx.data").stat().st_size
    assert (ort / "model.onnx.data").stat().st_size >= 256 * 256 * 4
    assert engine_bytes(ort, {"model_file": "model.onnx"}) == total
    hostile = onnx.load(str(ort / "model.onnx"), load_external_data=False)
    entry = next(e for e in hostile.graph.initializer[0].external_data if e.key == "location")
    entry.value = "../outside.data"
    onnx.save(hostile, str(ort / "model.onnx"))
    with pytest.raises(DataError, match="external data '../outside.data' lies outside the engine folder"):
        engine_bytes(ort, {"model_file": "model.onnx"})
