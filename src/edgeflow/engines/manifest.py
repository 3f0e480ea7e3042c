"""``engine.json``: what an engine folder holds and how to feed it (see :mod:`edgeflow.engines`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from edgeflow.core.artifacts import read_json
from edgeflow.core.errors import DataError

ENGINE_MANIFEST = "engine.json"
SCHEMA_VERSION = 1
BACKEND_NAMES = ("onnxruntime", "openvino", "tensorrt")
PRECISION_NAMES = ("fp32", "fp16", "bf16", "int8")
_REQUIRED = ("schema", "backend", "precision", "model_file", "policy", "inputs", "outputs", "normalization")


def read_engine_manifest(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and validate ``<folder>/engine.json``; one-line DataError naming the problem otherwise."""
    folder = Path(folder)
    path = folder / ENGINE_MANIFEST
    if not path.is_file():
        raise DataError(f"{path}: not found; build the engine first (dvc repro build-engine)")
    try:
        manifest = read_json(path)
    except ValueError as exc:
        raise DataError(f"{path}: not valid JSON ({exc}); rebuild the engine") from exc
    missing = [k for k in _REQUIRED if k not in manifest]
    if missing:
        raise DataError(f"{path}: missing keys {', '.join(missing)}; rebuild the engine with this edgeflow")
    if manifest["schema"] != SCHEMA_VERSION:
        raise DataError(
            f"{path}: schema {manifest['schema']} but this edgeflow reads {SCHEMA_VERSION}; rebuild it"
        )
    if manifest["backend"] not in BACKEND_NAMES:
        raise DataError(f"{path}: unknown backend '{manifest['backend']}'; known: {', '.join(BACKEND_NAMES)}")
    if not (folder / manifest["model_file"]).is_file():
        raise DataError(
            f"{folder / manifest['model_file']}: model file named by engine.json is missing; rebuild"
        )
    return manifest
