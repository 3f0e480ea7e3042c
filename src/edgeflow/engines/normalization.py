"""LeRobot's normalization, in numpy, from the statistics an engine folder carries.

The exported graph is the network alone (normalized inputs in, normalized action chunk out); the
checkpoint's normalization travels in ``engine.json`` (``normalization``) so that an engine folder
is self-contained and the device needs no torch. The arithmetic mirrors LeRobot 0.6.1's
``_NormalizationMixin._apply_transform`` exactly (same eps, same zero-range guard), so the engine
and the PyTorch policy see the same numbers.

``normalization`` maps each feature key to ``{"mode": MODE, "eps": float, <stat>: [..]}`` where MODE
is one of ``MEAN_STD`` (``mean``, ``std``), ``MIN_MAX`` (``min``, ``max``), ``QUANTILES``
(``q01``, ``q99``), ``QUANTILE10`` (``q10``, ``q90``) or ``IDENTITY``. Image statistics are per
channel (``[3]``) and broadcast over ``[3, H, W]``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from edgeflow.core.errors import DataError

_RANGE_KEYS = {"MIN_MAX": ("min", "max"), "QUANTILES": ("q01", "q99"), "QUANTILE10": ("q10", "q90")}
MODES = ("MEAN_STD", "MIN_MAX", "QUANTILES", "QUANTILE10", "IDENTITY")


def _stat(spec: Mapping[str, Any], name: str, key: str, ndim: int) -> np.ndarray:
    if name not in spec:
        raise DataError(f"normalization of '{key}' lacks '{name}'; re-export the engine (export-onnx)")
    arr = np.asarray(spec[name], dtype=np.float32)
    if ndim == 3 and arr.ndim == 1:  # per-channel image stats → [C, 1, 1]
        arr = arr.reshape(-1, 1, 1)
    return arr


def normalize(x: np.ndarray, key: str, spec: Mapping[str, Any] | None) -> np.ndarray:
    """Map ``x`` (robot units; images float in [0, 1], CHW) to the network's normalized space."""
    x = np.asarray(x, dtype=np.float32)
    if spec is None or spec.get("mode", "IDENTITY") == "IDENTITY":
        return x
    mode, eps = spec["mode"], np.float32(spec.get("eps", 1e-8))
    if mode == "MEAN_STD":
        mean, std = _stat(spec, "mean", key, x.ndim), _stat(spec, "std", key, x.ndim)
        return ((x - mean) / (std + eps)).astype(np.float32)
    if mode in _RANGE_KEYS:
        lo_k, hi_k = _RANGE_KEYS[mode]
        lo, hi = _stat(spec, lo_k, key, x.ndim), _stat(spec, hi_k, key, x.ndim)
        denom = np.where(hi - lo == 0, eps, hi - lo).astype(np.float32)
        return (np.float32(2.0) * (x - lo) / denom - np.float32(1.0)).astype(np.float32)
    raise DataError(f"normalization mode '{mode}' of '{key}' is not supported; valid: {', '.join(MODES)}")


def unnormalize(y: np.ndarray, key: str, spec: Mapping[str, Any] | None) -> np.ndarray:
    """Inverse of :func:`normalize` (for the action chunk)."""
    y = np.asarray(y, dtype=np.float32)
    if spec is None or spec.get("mode", "IDENTITY") == "IDENTITY":
        return y
    mode, eps = spec["mode"], np.float32(spec.get("eps", 1e-8))
    if mode == "MEAN_STD":
        return (y * _stat(spec, "std", key, 1) + _stat(spec, "mean", key, 1)).astype(np.float32)
    if mode in _RANGE_KEYS:
        lo_k, hi_k = _RANGE_KEYS[mode]
        lo, hi = _stat(spec, lo_k, key, 1), _stat(spec, hi_k, key, 1)
        denom = np.where(hi - lo == 0, eps, hi - lo).astype(np.float32)
        return ((y + np.float32(1.0)) / np.float32(2.0) * denom + lo).astype(np.float32)
    raise DataError(f"normalization mode '{mode}' of '{key}' is not supported; valid: {', '.join(MODES)}")


def image_to_chw_float(img: np.ndarray) -> np.ndarray:
    """HWC uint8 RGB (the camera contract) → CHW float32 in [0, 1] (what LeRobot's policies read)."""
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[-1] != 3:
        raise DataError(f"image must be HWC with 3 channels, got shape {tuple(img.shape)}")
    if img.dtype == np.uint8:
        return np.ascontiguousarray(img.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)
    return np.ascontiguousarray(img.transpose(2, 0, 1), dtype=np.float32)
