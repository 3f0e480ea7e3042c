"""Which policy a path names, for ``deploy`` and ``eval``: an engine folder, a PyTorch checkpoint, or
a bare ONNX graph.

- ``artifacts/build-engine/<precision>/`` (holds ``engine.json``): :func:`edgeflow.engines.load_engine_policy`
  (device side: numpy + ONNX Runtime or TensorRT).
- ``artifacts/train/<policy>/pretrained_model/`` (LeRobot's ``save_pretrained`` layout, or its parent):
  :func:`edgeflow.training.policy.load_torch_policy` — the PyTorch reference, host only.
- ``*.onnx``: :class:`OnnxGraphPolicy`, a graph that takes the raw observation and returns the chunk
  in robot units (inputs named by observation key: ``observation.state`` float32 ``[1, S]``,
  ``observation.images.<cam>`` uint8 ``[1, H, W, 3]``; output ``[1, chunk, A]``). The loop's tests
  and its benchmark use small graphs of this kind (:func:`build_mlp_policy_onnx`) where no trained
  engine exists.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from edgeflow.core.errors import DataError, EdgeflowError
from edgeflow.core.optional import require
from edgeflow.core.policy import ChunkPolicy, Observation

log = logging.getLogger(__name__)


def policy_kind(path: str | os.PathLike[str]) -> str:
    """``engine``, ``torch`` or ``onnx`` for ``path``; a path that is none of them is a DataError."""
    p = Path(path)
    if p.is_file() and p.suffix == ".onnx":
        return "onnx"
    if p.is_dir() and (p / "engine.json").is_file():
        return "engine"
    if p.is_dir() and ((p / "config.json").is_file() or (p / "pretrained_model" / "config.json").is_file()):
        return "torch"
    if not p.exists():
        raise DataError(
            f"{p}: no such policy; give an engine folder (artifacts/build-engine/<precision>), a "
            "checkpoint (artifacts/train/<policy>/pretrained_model) or a .onnx file"
        )
    raise DataError(
        f"{p}: not a policy: expected engine.json (engine folder), config.json (LeRobot checkpoint) "
        "or a .onnx file"
    )


def load_policy(
    path: str | os.PathLike[str],
    *,
    device: str = "cpu",
    threads: int | None = None,
    allow_unverified: bool = False,
) -> ChunkPolicy:
    """The :class:`~edgeflow.core.policy.ChunkPolicy` at ``path`` (see the module docstring), checked
    against its manifest first (:func:`edgeflow.core.integrity.verify_artifact`)."""
    kind = policy_kind(path)
    p = Path(path)
    if kind == "onnx":
        from edgeflow.core.integrity import verify_artifact

        record = verify_artifact(p, what="ONNX graph", allow_unverified=allow_unverified)
        policy = OnnxGraphPolicy(p, threads=threads)
        policy.integrity = record
        return policy
    if kind == "engine":
        try:
            from edgeflow.engines import load_engine_policy
        except ImportError as exc:
            raise EdgeflowError(
                f"{p}: engine folders need edgeflow.engines.load_engine_policy, which this "
                f"install lacks ({exc})"
            ) from exc
        return load_engine_policy(p, threads=threads, allow_unverified=allow_unverified)
    if (p / "pretrained_model" / "config.json").is_file():
        p = p / "pretrained_model"
    try:
        from edgeflow.training.policy import load_torch_policy
    except ImportError as exc:
        raise EdgeflowError(
            f"{p}: PyTorch checkpoints need edgeflow.training (host side: pip install "
            f"'edgeflow[host]'); on the device deploy an engine folder instead ({exc})"
        ) from exc
    return load_torch_policy(p, device=device, allow_unverified=allow_unverified)


class OnnxGraphPolicy:
    """A bare ONNX graph as a ChunkPolicy (ONNX Runtime, CPU)."""

    def __init__(self, path: str | os.PathLike[str], threads: int | None = None) -> None:
        ort = require("onnxruntime", "running an ONNX policy")
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = int(threads)
            opts.inter_op_num_threads = 1
        self.path = Path(path)
        try:
            self.session = ort.InferenceSession(
                str(self.path), sess_options=opts, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # ORT raises its own exception types for a damaged graph
            first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
            raise DataError(
                f"{self.path}: not a loadable ONNX graph ({first}); the file is truncated or damaged — "
                "export or copy it again"
            ) from None
        self.inputs = {i.name: i for i in self.session.get_inputs()}
        out = self.session.get_outputs()[0]
        self.output_name = out.name
        shape = out.shape
        if len(shape) != 3 or not all(isinstance(d, int) for d in shape[1:]):
            raise DataError(
                f"{self.path}: output '{out.name}' must be [1, chunk, action_dim] with fixed sizes, got {shape}"
            )
        self.chunk_size, self.action_dim = int(shape[1]), int(shape[2])

    def reset(self) -> None:
        pass

    def predict_chunk(self, obs: Observation) -> np.ndarray:
        feed = {}
        for name, spec in self.inputs.items():
            if name not in obs:
                raise DataError(
                    f"{self.path}: input '{name}' is not in the observation ({', '.join(sorted(obs))})"
                )
            dtype = np.uint8 if "uint8" in spec.type else np.float32
            feed[name] = np.ascontiguousarray(obs[name], dtype=dtype)[None]
        return self.session.run([self.output_name], feed)[0][0].astype(np.float32, copy=False)


def build_mlp_policy_onnx(
    path: str | os.PathLike[str],
    *,
    state_dim: int,
    action_dim: int,
    chunk_size: int,
    hidden: int = 64,
    image_key: str | None = None,
    image_hw: tuple[int, int] | None = None,
    conv_channels: int = 8,
    scale: float = 0.05,
    seed: int = 0,
) -> Path:
    """Write a small real ONNX policy: ``chunk[t] = state[:A] + scale · tanh(MLP(state, image features))``.

    Random weights (not a trained policy): real compute through ONNX Runtime, actions near the
    current joints, for the loop's tests and benchmark where no trained engine exists. With
    ``image_key`` the image (uint8 HWC) goes through a 3×3 stride-2 convolution and a global
    average pool into the MLP, so the cost grows with the image size like a real encoder's first layer.
    """
    onnx = require("onnx", "building an ONNX policy")
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(seed)
    inits, nodes = [], []
    inputs = [helper.make_tensor_value_info("observation.state", TensorProto.FLOAT, [1, state_dim])]

    def const(name: str, arr: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(np.asarray(arr, dtype=np.float32), name))
        return name

    feat, feat_dim = "observation.state", state_dim
    if image_key is not None:
        if image_hw is None:
            raise ValueError("image_hw is required with image_key")
        h, w = image_hw
        inputs.append(helper.make_tensor_value_info(image_key, TensorProto.UINT8, [1, h, w, 3]))
        nodes += [
            helper.make_node("Cast", [image_key], ["img_f"], to=TensorProto.FLOAT),
            helper.make_node("Transpose", ["img_f"], ["img_chw"], perm=[0, 3, 1, 2]),
            helper.make_node("Mul", ["img_chw", const("inv255", np.array(1 / 255.0))], ["img_n"]),
            helper.make_node(
                "Conv",
                [
                    "img_n",
                    const("conv_w", rng.normal(0, 0.3, (conv_channels, 3, 3, 3))),
                    const("conv_b", np.zeros(conv_channels)),
                ],
                ["conv"],
                kernel_shape=[3, 3],
                strides=[2, 2],
                pads=[1, 1, 1, 1],
            ),
            helper.make_node("Relu", ["conv"], ["conv_r"]),
            helper.make_node("GlobalAveragePool", ["conv_r"], ["pool"]),
            helper.make_node("Flatten", ["pool"], ["img_feat"], axis=1),
            helper.make_node("Concat", ["observation.state", "img_feat"], ["feat"], axis=1),
        ]
        feat, feat_dim = "feat", state_dim + conv_channels
    out_dim = chunk_size * action_dim
    keep = np.zeros((state_dim, action_dim), dtype=np.float32)
    keep[np.arange(min(state_dim, action_dim)), np.arange(min(state_dim, action_dim))] = 1.0
    nodes += [
        helper.make_node(
            "Gemm",
            [
                feat,
                const("w1", rng.normal(0, 1 / np.sqrt(feat_dim), (feat_dim, hidden))),
                const("b1", np.zeros(hidden)),
            ],
            ["h1"],
        ),
        helper.make_node("Tanh", ["h1"], ["a1"]),
        helper.make_node(
            "Gemm",
            [
                "a1",
                const("w2", rng.normal(0, 1 / np.sqrt(hidden), (hidden, out_dim))),
                const("b2", np.zeros(out_dim)),
            ],
            ["h2"],
        ),
        helper.make_node("Tanh", ["h2"], ["a2"]),
        helper.make_node("Mul", ["a2", const("scale", np.array(scale))], ["delta"]),
        helper.make_node("Reshape", ["delta", "shape"], ["delta3"]),
        helper.make_node("MatMul", ["observation.state", const("keep", keep)], ["base"]),
        helper.make_node("Unsqueeze", ["base", "axis1"], ["base3"]),
        helper.make_node("Add", ["base3", "delta3"], ["action"]),
    ]
    inits.append(numpy_helper.from_array(np.array([1, chunk_size, action_dim], dtype=np.int64), "shape"))
    inits.append(numpy_helper.from_array(np.array([1], dtype=np.int64), "axis1"))
    graph = helper.make_graph(
        nodes,
        "edgeflow_mlp_policy",
        inputs,
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, [1, chunk_size, action_dim])],
        initializer=inits,
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="edgeflow.control"
    )
    model.ir_version = 8
    onnx.checker.check_model(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path
