"""Training LeRobot's ACT and Diffusion Policy (host side), and selecting one.

- :func:`edgeflow.training.policy.load_torch_policy` — a trained ``pretrained_model/`` folder as a
  ChunkPolicy.
- :func:`edgeflow.training.loop.train_policy` — the resumable, tracked training loop.
- :mod:`edgeflow.training.select` — the select criterion and stage.
- :mod:`edgeflow.training.results` — the typed ``train.json`` and ``selected.json``.

This package module imports nothing: a reader of the typed results (export-onnx, the report)
depends on ``results.py`` alone, not on the training code. torch and lerobot are imported only when a
function needs them.
"""
