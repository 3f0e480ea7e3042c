"""Which (backend, precision) pairs a CPU runs, known before a build; the flag mask that runs a capable
CPU as a lesser one; and a precision the CPU cannot run recorded as a result, not a crash."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from edgeflow.core.errors import ConfigError, DataError
from edgeflow.engines.build import BuildEngineConfig, build_engine, unsupported_engine
from edgeflow.engines.cpu import CPU_FLAGS_ENV, CpuInfo, onednn_isa, parse_cpuinfo, precision_support
from edgeflow.engines.manifest import (
    UNSUPPORTED_JSON,
    UnsupportedEngine,
    UnsupportedEngineError,
    carry_unsupported,
    read_engine,
)

SPR = "processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Platinum\nflags\t\t: fpu avx2 avx512f avx512_vnni amx_tile amx_int8 amx_bf16 avx512_bf16 avx512_fp16\n"
ZEN3 = "processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse4_2 avx2 fma f16c\n"
ICX = "processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Silver\nflags\t\t: fpu avx2 avx512f avx512_vnni\n"
ORIN = "processor\t: 0\nFeatures\t: fp asimd asimdhp asimddp sha2\nCPU part\t: 0xd42\n"


def _cpus() -> dict[str, CpuInfo]:
    return {
        "spr": parse_cpuinfo(SPR, "x86_64"),
        "zen3": parse_cpuinfo(ZEN3, "x86_64"),
        "icx": parse_cpuinfo(ICX, "x86_64"),
        "orin": parse_cpuinfo(ORIN, "aarch64"),
    }


def test_support_matrix_per_cpu_family():
    c = _cpus()
    ok = {
        (name, b, p): precision_support(b, p, cpu)[0]
        for name, cpu in c.items()
        for b in ("onnxruntime", "openvino")
        for p in ("fp32", "fp16", "bf16", "int8")
    }
    # ONNX Runtime: fp32, fp16, int8 on every CPU; never bf16.
    for name in c:
        assert [ok[(name, "onnxruntime", p)] for p in ("fp32", "fp16", "bf16", "int8")] == [
            True,
            True,
            False,
            True,
        ]
    # OpenVINO: bf16 only with AMX-BF16 / AVX512-BF16, fp16 only with AVX512-FP16 (x86) or asimdhp
    # (ARM64), int8 from AVX2 up (u8 x s8), fp32 anywhere.
    assert [ok[("spr", "openvino", p)] for p in ("fp32", "fp16", "bf16", "int8")] == [True, True, True, True]
    assert [ok[("zen3", "openvino", p)] for p in ("fp32", "fp16", "bf16", "int8")] == [
        True,
        False,
        False,
        True,
    ]
    assert [ok[("icx", "openvino", p)] for p in ("fp32", "fp16", "bf16", "int8")] == [
        True,
        False,
        False,
        True,
    ]
    assert [ok[("orin", "openvino", p)] for p in ("fp32", "fp16", "bf16", "int8")] == [
        True,
        True,
        False,
        True,
    ]
    # The reason names the flags that decide, and the CPU.
    why = precision_support("openvino", "bf16", c["zen3"])[1]
    assert "amx_bf16" in why and "avx512_bf16" in why and "AMD EPYC" in why and "avx2" in why
    assert "no bf16 kernels" in precision_support("onnxruntime", "bf16", c["spr"])[1]
    # auto, by measurement: OpenVINO with AMX/VNNI; on AVX2 alone OpenVINO for int8 only; ONNX Runtime on ARM64
    from edgeflow.engines.cpu import default_backend

    picks = {(n, p): default_backend(cpu, p)[0] for n, cpu in c.items() for p in ("fp32", "fp16", "int8")}
    assert {picks[("spr", p)] for p in ("fp32", "fp16", "int8")} == {"openvino"}
    assert [picks[("zen3", p)] for p in ("fp32", "fp16", "int8")] == [
        "onnxruntime",
        "onnxruntime",
        "openvino",
    ]
    assert "accuracy control" in default_backend(c["zen3"], "int8")[1]
    assert {picks[("orin", p)] for p in ("fp32", "fp16", "int8")} == {"onnxruntime"}
    with pytest.raises(ValueError, match="unknown backend"):
        precision_support("tflite", "fp32", c["spr"])


def test_a_mask_runs_a_capable_cpu_as_a_lesser_one():
    spr = _cpus()["spr"]
    avx2 = spr.masked("avx2, fma")  # fma decides nothing here: harmless
    assert avx2.flags == ("avx2",) and avx2.detected_flags == spr.flags
    assert avx2.as_dict()["masked"] is True and "amx_bf16" in avx2.as_dict()["detected_flags"]
    assert (
        not precision_support("openvino", "bf16", avx2)[0] and precision_support("openvino", "int8", avx2)[0]
    )
    assert "masked from" in avx2.label() and "Intel(R) Xeon(R) Platinum" in avx2.label()
    # a mask can only hide what the CPU has
    assert spr.masked("avx2 amx_fp16").flags == ("avx2",)
    assert onednn_isa(avx2) == "AVX2" and onednn_isa(spr) == "AVX512_CORE_AMX"
    assert onednn_isa(_cpus()["orin"]) is None


def test_the_env_mask_reaches_the_backend_choice_and_caps_onednn():
    """In a fresh process (cpu_info is read once per process), as a stage would see it."""
    code = (
        "import json, os; from edgeflow.engines.cpu import cpu_info, resolve_backend;"
        "i = cpu_info(); print(json.dumps({'flags': i.flags, 'sel': resolve_backend('auto'),"
        " 'isa': os.environ.get('ONEDNN_MAX_CPU_ISA')}))"
    )
    env = {k: v for k, v in os.environ.items() if k != "ONEDNN_MAX_CPU_ISA"}
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**env, CPU_FLAGS_ENV: "avx2"},
        capture_output=True,
        text=True,
        check=True,
    )
    got = json.loads(out.stdout)
    assert set(got["flags"]) <= {"avx2"} and got["sel"]["backend"] == "onnxruntime"
    assert got["sel"]["cpu"]["masked"] is True and got["isa"] in ("AVX2", None)
    if "avx2" in got["flags"]:
        assert got["isa"] == "AVX2"


def test_the_library_build_refuses_an_unsupported_pair_in_one_line(small_export, tmp_path):
    masked = _cpus()["zen3"]
    import edgeflow.engines.cpu as cpu

    cpu.cpu_info.cache_clear()
    old = os.environ.get(CPU_FLAGS_ENV)
    os.environ[CPU_FLAGS_ENV] = ",".join(masked.flags)
    try:
        assert unsupported_engine("openvino", "bf16") is not None
        with pytest.raises(ConfigError) as exc:
            build_engine(
                small_export["onnx"],
                "bf16",
                tmp_path / "bf16",
                export=small_export["export"],
                cfg=BuildEngineConfig(backend="onnxruntime"),
            )
        msg = str(exc.value)
        assert "\n" not in msg and "bf16 is not supported on this CPU" in msg and "fp32, fp16, int8" in msg
        assert "needs build_engine.backend=openvino on a CPU with amx_bf16 or avx512_bf16" in msg
        assert not (tmp_path / "bf16").exists()
    finally:
        if old is None:
            os.environ.pop(CPU_FLAGS_ENV, None)
        else:
            os.environ[CPU_FLAGS_ENV] = old
        cpu.cpu_info.cache_clear()


def test_unsupported_record_round_trips_and_is_carried_and_refused_on_load(tmp_path):
    rec = UnsupportedEngine(
        backend="onnxruntime",
        precision="bf16",
        reason="onnxruntime builds no bf16 engine",
        cpu={"machine": "x86_64", "model": "AMD EPYC", "flags": ["avx2"]},
    )
    engine = tmp_path / "build-engine" / "bf16"
    engine.mkdir(parents=True)
    (engine / UNSUPPORTED_JSON).write_text(json.dumps(rec.to_json()))
    assert UnsupportedEngine.from_json(rec.to_json()) == rec
    with pytest.raises(UnsupportedEngineError) as exc:
        read_engine(engine)
    assert "bf16 is not supported on this CPU by onnxruntime (AMD EPYC; flags avx2)" in str(exc.value)
    out = tmp_path / "benchmark" / "bf16"
    out.mkdir(parents=True)
    carried = carry_unsupported(engine, out, "benchmark")
    assert carried is not None and carried.stage == "benchmark"
    assert json.loads((out / UNSUPPORTED_JSON).read_text())["stage"] == "benchmark"
    # a real engine folder is never taken for a record
    (engine / "engine.json").write_text("{}")
    assert carry_unsupported(engine, tmp_path / "x", "fidelity") is None
    # hostile or stale records are one-line errors
    for bad in (
        {**rec.to_json(), "status": "ok"},
        {**rec.to_json(), "precision": "int4"},
        {**rec.to_json(), "cpu": 3},
    ):
        with pytest.raises(DataError):
            UnsupportedEngine.from_json(bad, "u.json")
