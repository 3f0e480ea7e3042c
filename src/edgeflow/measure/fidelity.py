"""Numerical fidelity of an engine against the FP32 PyTorch reference (the device half: no torch).

The host saves *golden* data once (:mod:`edgeflow.measure.golden`): real held-out observations, as the
camera and the robot deliver them, and the reference policy's action chunks for each, in one
``golden.npz`` with a ``golden.json`` carrying its sha256, the frames it came from and the
dataset's per-dimension action range. The device side loads it, runs the engine's own
``predict_chunk`` (its frozen pre/post-processing included) on the same observations, and compares
— the way Polygraphy saves inputs and outputs on one machine and compares on another.

Deviation of action dimension ``d``: ``|engine - reference| / (max_d - min_d)`` in percent, over
every frame and every chunk step. Reported: overall max and mean absolute difference (robot units),
per-dimension max and mean (% of range), their averages over dimensions, and the worst dimension.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.artifacts import read_json, sha256_file, write_json
from edgeflow.core.errors import DataError
from edgeflow.core.policy import Observation

log = logging.getLogger(__name__)

GOLDEN_NPZ = "golden.npz"
GOLDEN_JSON = "golden.json"
_OBS_PREFIX = "obs/"
REFERENCE_KEY = "reference_actions"
# A range narrower than this (robot units) is treated as a constant dimension: its deviation is
# reported in absolute units over a unit range rather than divided by ~0.
MIN_RANGE = 1e-6


@dataclass(frozen=True)
class Golden:
    """Saved FP32 reference inputs and outputs."""

    # Observation arrays stacked over frames: key → [N, ...] (LeRobot keys, HWC uint8 images).
    observations: dict[str, np.ndarray]
    # Reference action chunks [N, chunk_size, action_dim], robot units.
    reference: np.ndarray
    # Per-dimension action minimum and maximum from the dataset statistics, [action_dim] each.
    action_min: np.ndarray
    action_max: np.ndarray
    # sha256 of golden.npz (recorded by every consumer: inputs are byte-identical across backends).
    sha256: str
    # Sidecar metadata (frames, reference policy, versions).
    meta: dict[str, Any]

    @property
    def frames(self) -> int:
        return int(self.reference.shape[0])

    def observation(self, i: int) -> Observation:
        """Frame ``i`` as a policy observation (no batch dim)."""
        return {k: v[i] for k, v in self.observations.items()}

    def iter_observations(self) -> Iterator[Observation]:
        for i in range(self.frames):
            yield self.observation(i)


def save_golden(
    out_dir: str | os.PathLike[str],
    observations: Sequence[Observation],
    reference: np.ndarray,
    action_min: Sequence[float],
    action_max: Sequence[float],
    meta: dict[str, Any],
) -> Path:
    """Write ``golden.npz`` + ``golden.json`` into ``out_dir`` (a stage's temporary output folder)."""
    out_dir = Path(out_dir)
    if not observations:
        raise DataError("golden: no observations to save; the held-out split is empty")
    reference = np.asarray(reference, dtype=np.float32)
    if reference.ndim != 3 or reference.shape[0] != len(observations):
        raise DataError(f"golden: reference must be [frames, chunk, action_dim]; got {reference.shape}")
    keys = sorted(observations[0])
    arrays = {f"{_OBS_PREFIX}{k}": np.stack([np.asarray(o[k]) for o in observations]) for k in keys}
    arrays[REFERENCE_KEY] = reference
    arrays["action_min"] = np.asarray(action_min, dtype=np.float64)
    arrays["action_max"] = np.asarray(action_max, dtype=np.float64)
    if arrays["action_min"].shape != (reference.shape[2],) or arrays["action_max"].shape != (
        reference.shape[2],
    ):
        raise DataError(
            f"golden: action min/max must have {reference.shape[2]} entries (the action dimension)"
        )
    npz = out_dir / GOLDEN_NPZ
    with open(npz, "wb") as f:
        np.savez(f, **arrays)
    write_json(
        out_dir / GOLDEN_JSON,
        {
            **meta,
            "sha256": sha256_file(npz),
            "frames": len(observations),
            "observation_keys": keys,
            "observation_shapes": {k: list(arrays[f"{_OBS_PREFIX}{k}"].shape[1:]) for k in keys},
            "observation_dtypes": {k: str(arrays[f"{_OBS_PREFIX}{k}"].dtype) for k in keys},
            "reference_shape": list(reference.shape),
        },
    )
    return npz


def load_golden(folder: str | os.PathLike[str]) -> Golden:
    """Load golden data; a missing, corrupt or altered file is a one-line DataError."""
    folder = Path(folder)
    npz, side = folder / GOLDEN_NPZ, folder / GOLDEN_JSON
    if not npz.is_file() or not side.is_file():
        raise DataError(f"{folder}: no {GOLDEN_NPZ}/{GOLDEN_JSON}; run 'dvc repro fidelity-golden' first")
    meta = read_json(side)
    digest = sha256_file(npz)
    if digest != meta.get("sha256"):
        raise DataError(
            f"{npz}: sha256 {digest[:12]}… differs from {GOLDEN_JSON}; regenerate it (dvc repro fidelity-golden)"
        )
    try:
        with np.load(npz, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:
        raise DataError(
            f"{npz}: unreadable ({type(exc).__name__}); regenerate it (dvc repro fidelity-golden)"
        ) from exc
    obs = {k[len(_OBS_PREFIX) :]: v for k, v in data.items() if k.startswith(_OBS_PREFIX)}
    return Golden(
        observations=obs,
        reference=data[REFERENCE_KEY],
        action_min=data["action_min"],
        action_max=data["action_max"],
        sha256=digest,
        meta=meta,
    )


def deviation_report(
    reference: np.ndarray, candidate: np.ndarray, action_min: Sequence[float], action_max: Sequence[float]
) -> dict[str, Any]:
    """Per-dimension deviation of ``candidate`` from ``reference`` normalized by the dataset range.

    Args:
        reference: ``[frames, chunk, action_dim]`` (or ``[frames, action_dim]``) FP32 reference.
        candidate: same shape, the engine's output.
        action_min, action_max: per-dimension range from the dataset statistics.

    Returns a JSON-able dict (percentages are of the dimension's range).
    """
    ref = np.asarray(reference, dtype=np.float64)
    cand = np.asarray(candidate, dtype=np.float64)
    if ref.shape != cand.shape:
        raise DataError(f"output shape {list(cand.shape)} differs from the reference's {list(ref.shape)}")
    if not np.all(np.isfinite(cand)):
        raise DataError("engine output holds NaN or inf")
    lo, hi = np.asarray(action_min, dtype=np.float64), np.asarray(action_max, dtype=np.float64)
    d = ref.shape[-1]
    if lo.shape != (d,) or hi.shape != (d,):
        raise DataError(f"action range has {lo.shape} entries, the action dimension is {d}")
    rng = hi - lo
    constant = rng < MIN_RANGE
    rng = np.where(constant, 1.0, rng)
    diff = np.abs(cand - ref).reshape(-1, d)
    pct = 100.0 * diff / rng
    per_max, per_mean = pct.max(axis=0), pct.mean(axis=0)
    worst = int(np.argmax(per_max))
    return {
        "frames": int(ref.shape[0]),
        "output_shape": list(ref.shape[1:]),
        "max_abs_diff": float(diff.max()),
        "mean_abs_diff": float(diff.mean()),
        "per_dim_max_pct": per_max.tolist(),
        "per_dim_mean_pct": per_mean.tolist(),
        "avg_dim_max_pct": float(per_max.mean()),
        "avg_dim_mean_pct": float(per_mean.mean()),
        "worst_dim": worst,
        "worst_dim_max_pct": float(per_max[worst]),
        "constant_dims": np.flatnonzero(constant).tolist(),
    }


def run_on_golden(
    predict_chunk: Callable[[Observation], np.ndarray], golden: Golden, progress: bool = True
) -> np.ndarray:
    """Run a policy's ``predict_chunk`` on every golden observation; returns ``[frames, chunk, dim]``."""
    from tqdm import tqdm

    outs = []
    for i in tqdm(range(golden.frames), desc="fidelity", unit="frame", disable=not progress, leave=False):
        out = np.asarray(predict_chunk(golden.observation(i)), dtype=np.float32)
        outs.append(out)
    shapes = {o.shape for o in outs}
    if len(shapes) != 1:
        raise DataError(f"engine returned chunks of varying shapes {sorted(shapes)}")
    return np.stack(outs)


def engine_fidelity(policy: Any, golden: Golden, max_dim_deviation_pct: float) -> dict[str, Any]:
    """Fidelity of a ChunkPolicy (an engine) on golden data, with a pass flag against the tolerance."""
    if hasattr(policy, "reset"):
        policy.reset()
    cand = run_on_golden(policy.predict_chunk, golden)
    rep = deviation_report(golden.reference, cand, golden.action_min, golden.action_max)
    rep["golden_sha256"] = golden.sha256
    rep["max_dim_deviation_pct_allowed"] = max_dim_deviation_pct
    rep["within_tolerance"] = bool(rep["worst_dim_max_pct"] <= max_dim_deviation_pct)
    return rep


def markdown_fidelity(rows: dict[str, dict[str, Any]]) -> str:
    """A fidelity table (one row per engine) as Markdown."""
    lines = [
        "| engine | frames | max abs diff | mean abs diff | avg dim max (% range) | avg dim mean (% range) "
        "| worst dim | worst dim max (% range) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, r in rows.items():
        lines.append(
            f"| {name} | {r['frames']} | {r['max_abs_diff']:.3g} | {r['mean_abs_diff']:.3g} | {r['avg_dim_max_pct']:.3g} "
            f"| {r['avg_dim_mean_pct']:.3g} | {r['worst_dim']} | {r['worst_dim_max_pct']:.3g} |"
        )
    return "\n".join(lines) + "\n"
