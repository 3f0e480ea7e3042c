"""What an engine build reads from the host stages, checked device-side (numpy + onnx only):
the ONNX export and its ``export.json``, and the calibrate stage's set and table."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.artifacts import read_json
from edgeflow.core.errors import DataError
from edgeflow.core.optional import require

EXPORT_JSON = "export.json"
MODEL_ONNX = "model.onnx"
CALIB_SET = "calib_set.npz"
CALIB_JSON = "calibration.json"
CALIB_TABLE = "calibration_table.json"


def check_onnx_file(path: str | os.PathLike[str]) -> None:
    """``onnx.checker`` on a model file; a missing, corrupt or truncated file is a one-line DataError."""
    onnx = require("onnx", "checking an ONNX model")
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: ONNX file not found; run export-onnx first")
    try:
        onnx.checker.check_model(str(path))  # by path: no 2 GB protobuf limit, reads external data
    except Exception as exc:  # DecodeError, ValidationError, …: all mean "not a usable model"
        msg = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise DataError(f"{path}: not a valid ONNX model ({msg}); re-run export-onnx") from exc


def read_export_json(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """``export.json`` of an export-onnx output (one-line error when absent)."""
    path = Path(folder) / EXPORT_JSON
    if not path.is_file():
        raise DataError(f"{path}: not found; run export-onnx first")
    return read_json(path)


def load_calibration_set(
    folder: str | os.PathLike[str], inputs: list[dict[str, Any]] | None = None
) -> dict[str, np.ndarray]:
    """Read ``calib_set.npz`` and check it against a graph's input specs (names, shapes, float32)."""
    folder = Path(folder)
    path = folder / CALIB_SET
    if not path.is_file():
        raise DataError(f"{path}: calibration set not found; run the calibrate stage (int8 needs it)")
    try:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a readable .npz ({exc}); re-run the calibrate stage") from exc
    if inputs is not None:
        for spec in inputs:
            name, shape = spec["name"], list(spec["shape"][1:])
            if name not in arrays:
                raise DataError(f"{path}: lacks input '{name}'; re-run calibrate for this export")
            got = list(arrays[name].shape[1:])
            if got != shape or arrays[name].dtype != np.float32:
                raise DataError(
                    f"{path}: '{name}' is {arrays[name].dtype} {got} per sample but the graph takes "
                    f"float32 {shape}; re-run calibrate for this export"
                )
    return arrays
