"""Real, tiny ONNX Runtime engines (fp32 / fp16 / int8) in the engine.json contract, and golden
data, for the bench tests. The graph: image → Conv 3→4 3×3 → GlobalAveragePool → concat state →
MatMul → [1, chunk, action_dim]; its FLOPs are known by hand (:func:`expected_flops`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

H, W, STATE, CHUNK, ADIM = 8, 8, 4, 5, 3
IMG = "observation.images.top"


def expected_flops() -> int:
    conv = 2 * (4 * H * W) * (3 * 3 * 3)
    matmul = 2 * 1 * (4 + STATE) * (CHUNK * ADIM)
    return conv + matmul


def fp32_model(seed: int = 0) -> onnx.ModelProto:
    rng = np.random.default_rng(seed)
    inits = [
        numpy_helper.from_array(rng.standard_normal((4, 3, 3, 3)).astype(np.float32), "conv_w"),
        numpy_helper.from_array(rng.standard_normal(4).astype(np.float32), "conv_b"),
        numpy_helper.from_array(rng.standard_normal((4 + STATE, CHUNK * ADIM)).astype(np.float32), "fc_w"),
        numpy_helper.from_array(np.array([1, CHUNK, ADIM], dtype=np.int64), "out_shape"),
    ]
    nodes = [
        helper.make_node("Conv", [IMG, "conv_w", "conv_b"], ["c"], pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["c"], ["r"]),
        helper.make_node("GlobalAveragePool", ["r"], ["g"]),
        helper.make_node("Flatten", ["g"], ["f"]),
        helper.make_node("Concat", ["f", "observation.state"], ["z"], axis=1),
        helper.make_node("MatMul", ["z", "fc_w"], ["y"]),
        helper.make_node("Reshape", ["y", "out_shape"], ["action"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_act",
        [
            helper.make_tensor_value_info(IMG, TensorProto.FLOAT, [1, 3, H, W]),
            helper.make_tensor_value_info("observation.state", TensorProto.FLOAT, [1, STATE]),
        ],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, [1, CHUNK, ADIM])],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def _manifest(precision: str) -> dict:
    from edgeflow.engines.manifest import EngineManifest

    return EngineManifest(
        backend="onnxruntime",
        precision=precision,
        model_file="model.onnx",
        policy={"type": "act", "chunk_size": CHUNK, "action_dim": ADIM, "n_action_steps": CHUNK},
        inputs=[
            {"name": "observation.state", "shape": [1, STATE], "dtype": "float32", "kind": "state"},
            {"name": IMG, "shape": [1, 3, H, W], "dtype": "float32", "kind": "image"},
        ],
        outputs=[{"name": "action", "shape": [1, CHUNK, ADIM], "dtype": "float32"}],
        normalization={
            "observation.state": {"mode": "IDENTITY"},
            IMG: {"mode": "IDENTITY"},
            "action": {"mode": "MEAN_STD", "mean": [0.1] * ADIM, "std": [2.0] * ADIM, "eps": 1e-8},
        },
        source_onnx_sha256="tiny",
        build={},
        versions={},
        # a float engine's calibration is null
        extra={"calibration_sha256": None},
    ).to_json()


def observations(n: int, seed: int = 1) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [
        {
            IMG: rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
            "observation.state": rng.standard_normal(STATE).astype(np.float32),
        }
        for _ in range(n)
    ]


def make_engines(root: Path, precisions=("fp32", "fp16", "int8")) -> dict[str, Path]:
    """Engine folders ``root/<precision>/`` built with ONNX Runtime's own tools."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    model = fp32_model()
    out = {}
    for p in precisions:
        d = root / p
        d.mkdir(parents=True, exist_ok=True)
        path = d / "model.onnx"
        if p == "fp32":
            onnx.save(model, path)
        elif p == "fp16":
            from onnxconverter_common import float16

            onnx.save(float16.convert_float_to_float16(model, keep_io_types=True), path)
        else:
            src = d / "src.onnx"
            onnx.save(model, src)

            class Reader(CalibrationDataReader):
                def __init__(self) -> None:
                    self._it = iter(
                        [
                            {
                                IMG: (o[IMG].transpose(2, 0, 1)[None] / 255.0).astype(np.float32),
                                "observation.state": o["observation.state"][None],
                            }
                            for o in observations(8)
                        ]
                    )

                def get_next(self):
                    return next(self._it, None)

            quantize_static(
                str(src),
                str(path),
                Reader(),
                quant_format=QuantFormat.QDQ,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
            )
            src.unlink()
        (d / "engine.json").write_text(json.dumps(_manifest(p)))
        out[p] = d
    return out


def make_golden(out_dir: Path, fp32_engine: Path, frames: int = 6, meta: dict | None = None) -> Path:
    """Golden data whose reference is the fp32 engine itself (the device half needs no torch)."""
    from edgeflow.engines import load_engine_policy
    from edgeflow.measure.fidelity import save_golden

    obs = observations(frames)
    pol = load_engine_policy(fp32_engine)
    ref = np.stack([pol.predict_chunk(o) for o in obs])
    out_dir.mkdir(parents=True, exist_ok=True)
    save_golden(out_dir, obs, ref, [-2.0] * ADIM, [2.0] * ADIM, meta or {"checkpoint": None})
    return out_dir
