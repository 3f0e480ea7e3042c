"""TensorRT backend (Jetson, TensorRT 10.x): build and run engines; import-guarded.

Nothing here imports tensorrt at module load. What runs without TensorRT (and is tested here): the
cache key, the calibration batches, the builder plan (flags per precision) and the layer report
parsed from the engine inspector's JSON. The calls into TensorRT are kept in a few short functions.

- FP32 I/O always (network inputs/outputs stay float32; TensorRT inserts reformats).
- fp16: ``BuilderFlag.FP16``.
- int8 ``implicit``: ``BuilderFlag.INT8`` + ``FP16`` with an ``IInt8EntropyCalibrator2`` fed from the
  calibrate stage's ``calib_set.npz`` (the seed's path; deprecated since TensorRT 10.1).
- int8 ``explicit``: a Q/DQ ONNX (symmetric QInt8, ORT's quantizer with the calibrate stage's table)
  parsed with ``BuilderFlag.INT8`` + ``FP16``: precision comes from the Q/DQ placement (TensorRT's
  modern path, and how the transformer layers can get INT8).
- Timing and calibration caches live in ``build_engine.tensorrt.cache_dir`` under a key of TensorRT
  version, precision, GPU architecture (SM), ONNX hash and (implicit INT8) calibration-set hash, so a
  changed model, JetPack or calibration never reuses a stale cache; both are written atomically (a
  kill mid-write leaves the previous cache, never a torn one).
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.artifacts import sha256_file, sha256_tree, write_bytes_atomic
from edgeflow.core.errors import DataError
from edgeflow.core.optional import require

log = logging.getLogger(__name__)

PLAN_FILE = "model.engine"
INSPECTOR_FILE = "inspector.json"


def cache_key(
    trt_version: str,
    precision: str,
    gpu_arch: str,
    onnx_sha256: str,
    int8_mode: str = "",
    calib_sha256: str = "",
) -> str:
    """Key of the timing / calibration cache: changes when TensorRT, precision, GPU, model or (implicit
    INT8) the calibration set change, so re-calibrating never silently reuses the old scales."""
    h = hashlib.sha256(
        f"{trt_version}|{precision}|{int8_mode}|{gpu_arch}|{onnx_sha256}|{calib_sha256}".encode()
    ).hexdigest()[:16]
    return f"trt{trt_version}-{precision}{('-' + int8_mode) if int8_mode else ''}-{gpu_arch}-{h}"


def builder_flags(precision: str, int8_mode: str) -> list[str]:
    """Names of the ``trt.BuilderFlag`` members to set for ``precision``."""
    if precision == "fp32":
        return []
    if precision == "fp16":
        return ["FP16"]
    if precision == "int8":
        return ["INT8", "FP16"]  # FP16 lets layers that cannot run INT8 fall back to half, not float
    raise DataError(f"unknown precision '{precision}'; valid: fp32, fp16, int8")


def calibration_batches(
    arrays: Mapping[str, np.ndarray], names: list[str]
) -> Iterator[dict[str, np.ndarray]]:
    """Batch-1 feeds in the engine's input order, contiguous float32 (what the calibrator copies)."""
    n = len(arrays[names[0]])
    for i in range(n):
        yield {k: np.ascontiguousarray(arrays[k][i : i + 1], dtype=np.float32) for k in names}


def _cuda() -> Any:
    return require("cuda.cudart", "TensorRT calibration and inference (pip install cuda-python)")


def _check(err: Any) -> None:
    if isinstance(err, tuple):
        err = err[0]
    if int(err) != 0:
        raise RuntimeError(f"CUDA error {err}")


def make_entropy_calibrator(arrays: Mapping[str, np.ndarray], names: list[str], cache_file: Path) -> Any:
    """An ``IInt8EntropyCalibrator2`` over the calibration set (deprecated since TensorRT 10.1)."""
    trt = require("tensorrt", "TensorRT INT8 calibration")
    cudart = _cuda()

    class _Calibrator(trt.IInt8EntropyCalibrator2):
        def __init__(self) -> None:
            super().__init__()
            self._batches = calibration_batches(arrays, names)
            self._dev = {}
            for k in names:
                err, ptr = cudart.cudaMalloc(arrays[k][0:1].astype(np.float32).nbytes)
                _check(err)
                self._dev[k] = ptr

        def get_batch_size(self) -> int:
            return 1

        def get_batch(self, tensor_names: list[str]) -> list[int] | None:
            feed = next(self._batches, None)
            if feed is None:
                return None
            for k in tensor_names:
                _check(
                    cudart.cudaMemcpy(
                        self._dev[k],
                        feed[k].ctypes.data,
                        feed[k].nbytes,
                        cudart.cudaMemcpyKind.cudaMemcpyHostToDevice,
                    )
                )
            return [int(self._dev[k]) for k in tensor_names]

        def read_calibration_cache(self) -> bytes | None:
            return cache_file.read_bytes() if cache_file.is_file() else None

        def write_calibration_cache(self, cache: bytes) -> None:
            write_bytes_atomic(cache_file, bytes(cache))

    return _Calibrator()


def build_trt_engine(
    onnx_path: Path, precision: str, out: Path, *, cfg: Any, calib_dir: Any, export: dict[str, Any]
) -> dict[str, Any]:
    """Build a serialized TensorRT plan in ``out`` (called by edgeflow.engines.build)."""
    trt = require("tensorrt", "building a TensorRT engine")
    from edgeflow.engines.inputs import CALIB_JSON, CALIB_TABLE, load_calibration_set
    from edgeflow.engines.layers import trt_report

    int8_mode = cfg.int8.tensorrt_mode if precision == "int8" else ""
    cudart = _cuda()
    err, dev = cudart.cudaGetDevice()
    _check(err)
    err, props = cudart.cudaGetDeviceProperties(dev)
    _check(err)
    arch = f"sm{props.major}{props.minor}"
    src = onnx_path
    if int8_mode == "explicit":
        from edgeflow.core.artifacts import read_json
        from edgeflow.engines.build_ort import build_int8

        src = out / "model_qdq.onnx"  # symmetric Q/DQ, as TensorRT wants
        build_int8(
            onnx_path,
            src,
            table_path=Path(calib_dir) / CALIB_TABLE,
            method=read_json(Path(calib_dir) / CALIB_JSON)["method"],
            op_types=cfg.int8.op_types,
            exclude_scopes=cfg.int8.exclude_scopes,
            include_scopes=cfg.int8.include_scopes,
            per_channel=True,
            activation_type="QInt8",
            symmetric_activations=True,
        )
    calib_sha = sha256_tree(calib_dir) if int8_mode == "implicit" and calib_dir else ""
    key = cache_key(trt.__version__, precision, arch, sha256_file(src), int8_mode, calib_sha)
    cache_dir = Path(os.path.expanduser(cfg.tensorrt.cache_dir)) / key
    cache_dir.mkdir(parents=True, exist_ok=True)
    tlogger = trt.Logger(trt.Logger.WARNING)
    builder = trt.Builder(tlogger)
    network = builder.create_network(0)
    parser = trt.OnnxParser(network, tlogger)
    if not parser.parse_from_file(str(src)):
        errs = "; ".join(str(parser.get_error(i)) for i in range(parser.num_errors))
        raise DataError(f"{src}: TensorRT cannot parse it ({errs[:200]}); re-export with a supported opset")
    config = builder.create_builder_config()
    config.set_memory_pool_limit(trt.MemoryPoolType.WORKSPACE, cfg.tensorrt.workspace_mb << 20)
    config.builder_optimization_level = cfg.tensorrt.optimization_level
    config.profiling_verbosity = trt.ProfilingVerbosity.DETAILED
    for flag in builder_flags(precision, int8_mode):
        config.set_flag(getattr(trt.BuilderFlag, flag))
    timing_file = cache_dir / "timing.cache"
    timing = config.create_timing_cache(timing_file.read_bytes() if timing_file.is_file() else b"")
    config.set_timing_cache(timing, ignore_mismatch=False)
    if int8_mode == "implicit":
        arrays = load_calibration_set(calib_dir, export["inputs"])
        config.int8_calibrator = make_entropy_calibrator(
            arrays, [i["name"] for i in export["inputs"]], cache_dir / "calibration.cache"
        )
    plan = builder.build_serialized_network(network, config)
    if plan is None:
        raise DataError(f"TensorRT failed to build the {precision} engine (see its log above)")
    (out / PLAN_FILE).write_bytes(bytes(plan))
    write_bytes_atomic(timing_file, bytes(config.get_timing_cache().serialize()))
    runtime = trt.Runtime(tlogger)
    engine = runtime.deserialize_cuda_engine(bytes(plan))
    inspector = engine.create_engine_inspector()
    info = inspector.get_engine_information(trt.LayerInformationFormat.JSON)
    (out / INSPECTOR_FILE).write_text(info, encoding="utf-8")
    if src != onnx_path:
        src.unlink()
    return {
        "model_file": PLAN_FILE,
        "report": trt_report(info),
        "versions": {"tensorrt": trt.__version__},
        "settings": {
            "tensorrt_flags": builder_flags(precision, int8_mode),
            "int8_mode": int8_mode or None,
            "gpu_arch": arch,
            "cache_key": key,
            "workspace_mb": cfg.tensorrt.workspace_mb,
        },
    }


class TrtRunner:
    """feeds → outputs for one TensorRT plan (TensorRT 10 tensor-address API)."""

    def __init__(self, plan: Path, manifest: Mapping[str, Any]) -> None:
        trt = require("tensorrt", "running a TensorRT engine")
        self._cudart = _cuda()
        self._trt = trt
        logger = trt.Logger(trt.Logger.WARNING)
        self.engine = trt.Runtime(logger).deserialize_cuda_engine(plan.read_bytes())
        if self.engine is None:
            raise DataError(
                f"{plan}: TensorRT cannot deserialize it (built by another TensorRT/GPU?); rebuild it"
            )
        self.context = self.engine.create_execution_context()
        err, self.stream = self._cudart.cudaStreamCreate()
        _check(err)
        self.specs = {s["name"]: s for s in list(manifest["inputs"]) + list(manifest["outputs"])}
        self.outputs = [o["name"] for o in manifest["outputs"]]
        self.host: dict[str, np.ndarray] = {}
        self.dev: dict[str, int] = {}
        for name, spec in self.specs.items():
            self.host[name] = np.empty(spec["shape"], np.float32)
            err, ptr = self._cudart.cudaMalloc(self.host[name].nbytes)
            _check(err)
            self.dev[name] = ptr
            self.context.set_tensor_address(name, int(ptr))

    def __call__(self, feeds: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        c = self._cudart
        h2d, d2h = c.cudaMemcpyKind.cudaMemcpyHostToDevice, c.cudaMemcpyKind.cudaMemcpyDeviceToHost
        for name, x in feeds.items():
            x = np.ascontiguousarray(x, np.float32)
            _check(c.cudaMemcpyAsync(self.dev[name], x.ctypes.data, x.nbytes, h2d, self.stream))
        if not self.context.execute_async_v3(self.stream):
            raise RuntimeError("TensorRT execution failed")
        for name in self.outputs:
            _check(
                c.cudaMemcpyAsync(
                    self.host[name].ctypes.data, self.dev[name], self.host[name].nbytes, d2h, self.stream
                )
            )
        _check(c.cudaStreamSynchronize(self.stream))
        return {n: self.host[n].copy() for n in self.outputs}


def make_runner(folder: Path, manifest: Mapping[str, Any]) -> TrtRunner:
    """Runner for a ``tensorrt`` engine folder."""
    return TrtRunner(folder / manifest["model_file"], manifest)
