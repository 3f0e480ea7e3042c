"""Pack a trained policy's inference weights small enough to come back from a leased machine.

A leased GPU machine returns at most 64 MiB per call and can be taken back at any moment, so every
call that trains ends by packing the newest checkpoint. The pack holds what inference needs:

- the float32 tensors rounded to bfloat16 (round to nearest even), stored as two byte planes
  (sign/exponent bytes compress well, mantissa bytes hardly) each zlib-compressed;
- other tensors unchanged; ACT's VAE encoder (training only: at inference the latent is zero) dropped,
  and ``use_vae`` set false in the unpacked ``config.json`` so LeRobot builds the same inference model;
- every other file of ``pretrained_model/`` (config, processors and their statistics) as is.

The unpacked float32 weights are exactly the bf16 values: the FP32 reference of everything measured
from such a policy is those weights, not the unrounded ones (``pack.json`` records the rounding error).

``python -m edgeflow.reference.pack pack SRC OUT --name act`` (SRC: a ``pretrained_model/`` folder, a
checkpoint step folder, or a run folder with ``last.json``) writes ``OUT/act.partNNN`` and
``OUT/act.slices.json``; ``unpack PARTS_DIR DEST --name act`` rebuilds a loadable ``pretrained_model/``;
``adopt PARTS_DIR --policy act`` publishes it as the ``train@act`` stage's output (with the lease's
``train.json`` and loss curve, through the stage frame: manifest, MLflow run), after which
``dvc commit train@act`` records it and ``dvc repro`` goes on from there without retraining.
Pack and unpack are pure numpy and safetensors: no torch on either side.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np

from edgeflow.core.errors import DataError, EdgeflowError
from edgeflow.reference import slices

WEIGHTS = "model.safetensors"
META = "pack.json"
# Parameter-name prefixes used only in training (ACT's conditional VAE encoder).
TRAINING_ONLY_PREFIXES = ("model.vae_encoder",)
FORMAT = 1


def round_to_bf16(x: np.ndarray) -> np.ndarray:
    """float32 -> bfloat16 bit patterns (uint16), round to nearest even; NaN stays NaN."""
    bits = np.ascontiguousarray(x, dtype=np.float32).view(np.uint32)
    rounded = ((bits + np.uint32(0x7FFF) + ((bits >> 16) & np.uint32(1))) >> 16).astype(np.uint16)
    nan = np.isnan(x)
    if nan.any():
        rounded[nan] = np.uint16(0x7FC0)
    return rounded


def bf16_to_f32(bits: np.ndarray) -> np.ndarray:
    """bfloat16 bit patterns (uint16) -> float32, exact."""
    return (bits.astype(np.uint32) << 16).view(np.float32)


def resolve_pretrained(src: str | os.PathLike[str]) -> tuple[Path, int | None]:
    """The ``pretrained_model/`` folder behind ``src`` and, for a checkpoint, its step."""
    src = Path(src)
    if (src / "last.json").is_file():
        last = json.loads((src / "last.json").read_text())
        if not isinstance(last, dict) or "dir" not in last:
            raise DataError(f"{src / 'last.json'}: not a checkpoint index; expected {{'step', 'dir'}}")
        src = src / str(last["dir"])
    if (src / "pretrained_model" / WEIGHTS).is_file():
        step = int(src.name) if src.name.isdigit() else None
        return src / "pretrained_model", step
    if (src / WEIGHTS).is_file():
        return src, None
    raise DataError(
        f"{src}: no {WEIGHTS} found; pass a pretrained_model folder, a checkpoint or a run folder"
    )


def pack(src: str | os.PathLike[str], out: str | os.PathLike[str], name: str, part_mib: float = 15.0) -> dict:
    """Pack the inference weights under ``src`` into ``out`` (parts + slices manifest); returns the meta."""
    from safetensors.numpy import load_file, save_file

    pretrained, step = resolve_pretrained(src)
    tensors = load_file(str(pretrained / WEIGHTS))
    kept = {k: v for k, v in tensors.items() if not k.startswith(TRAINING_ONLY_PREFIXES)}
    dropped = sorted(set(tensors) - set(kept))
    floats = sorted(k for k, v in kept.items() if v.dtype == np.float32)
    others = {k: kept[k] for k in sorted(kept) if kept[k].dtype != np.float32}
    flat = np.concatenate([kept[k].ravel() for k in floats]) if floats else np.zeros(0, np.float32)
    bits = round_to_bf16(flat)
    back = bf16_to_f32(bits)
    finite = np.isfinite(flat)
    if not finite.all():
        raise DataError(
            f"{pretrained / WEIGHTS}: {int((~finite).sum())} non-finite weights; not packing a diverged policy"
        )
    rel_err = np.abs(back - flat) / np.maximum(np.abs(flat), np.finfo(np.float32).tiny)
    meta = {
        "format": FORMAT,
        "name": name,
        "step": step,
        "source_sha256": hashlib.sha256((pretrained / WEIGHTS).read_bytes()).hexdigest(),
        "dtype": "bfloat16",
        "float_tensors": [[k, list(kept[k].shape)] for k in floats],
        "other_tensors": sorted(others),
        "dropped_training_only": dropped,
        "n_float_values": int(flat.size),
        "max_abs_rounding_error": float(np.abs(back - flat).max()) if flat.size else 0.0,
        "max_rel_rounding_error": float(rel_err.max()) if flat.size else 0.0,
    }
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp, name)
        (folder / "files").mkdir(parents=True)
        planes = bits.view(np.uint8).reshape(
            -1, 2
        )  # little-endian: [:, 0] mantissa byte, [:, 1] sign/exponent
        (folder / "lo.zlib").write_bytes(zlib.compress(np.ascontiguousarray(planes[:, 0]).tobytes(), 6))
        (folder / "hi.zlib").write_bytes(zlib.compress(np.ascontiguousarray(planes[:, 1]).tobytes(), 6))
        if others:
            save_file(others, str(folder / "other.safetensors"))
        for p in sorted(pretrained.iterdir()):
            if p.is_file() and p.name != WEIGHTS:
                shutil.copy2(p, folder / "files" / p.name)
        (folder / META).write_text(json.dumps(meta, indent=1))
        manifest = slices.split(folder, out, part_mib=part_mib)
    meta["packed_bytes"] = manifest["bytes"]
    meta["parts"] = manifest["parts"]
    return meta


def unpack(parts_dir: str | os.PathLike[str], dest: str | os.PathLike[str], name: str) -> Path:
    """Rebuild a loadable ``pretrained_model/`` at ``dest`` (float32 weights equal to the bf16 values)."""
    from safetensors.numpy import load_file, save_file

    dest = Path(dest)
    with tempfile.TemporaryDirectory() as tmp:
        folder = slices.join(parts_dir, Path(tmp, name), name=name)
        meta = json.loads((folder / META).read_text())
        if meta.get("format") != FORMAT:
            raise DataError(
                f"{folder / META}: pack format {meta.get('format')!r}, this edgeflow reads {FORMAT}"
            )
        lo = np.frombuffer(zlib.decompress((folder / "lo.zlib").read_bytes()), np.uint8)
        hi = np.frombuffer(zlib.decompress((folder / "hi.zlib").read_bytes()), np.uint8)
        if lo.size != meta["n_float_values"] or hi.size != lo.size:
            raise DataError(f"{name}: pack holds {lo.size} values, its meta says {meta['n_float_values']}")
        bits = np.stack([lo, hi], axis=1).reshape(-1).view(np.uint16)
        flat = bf16_to_f32(bits)
        tensors: dict[str, np.ndarray] = {}
        at = 0
        for key, shape in meta["float_tensors"]:
            n = int(np.prod(shape, dtype=np.int64))
            tensors[key] = flat[at : at + n].reshape(shape).copy()
            at += n
        if (folder / "other.safetensors").is_file():
            tensors.update(load_file(str(folder / "other.safetensors")))
        tmp_dest = dest.with_name(f".{dest.name}.tmp-{os.getpid()}")
        shutil.rmtree(tmp_dest, ignore_errors=True)
        shutil.copytree(folder / "files", tmp_dest)
        save_file(tensors, str(tmp_dest / WEIGHTS))
        cfg_path = tmp_dest / "config.json"
        if meta["dropped_training_only"] and cfg_path.is_file():
            cfg = json.loads(cfg_path.read_text())
            if "use_vae" in cfg:
                cfg["use_vae"] = False  # the VAE encoder is training-only; inference uses a zero latent
                cfg_path.write_text(json.dumps(cfg, indent=4))
        (tmp_dest / "edgeflow_pack.json").write_text(json.dumps(meta, indent=1))
        if dest.exists():
            shutil.rmtree(dest)
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp_dest, dest)
    return dest


def adopt(
    parts_dir: str | os.PathLike[str], policy: str, params: str | os.PathLike[str] = "params.yaml"
) -> Path:
    """Publish a packed policy (``<policy>.part*`` + ``<policy>.train.json`` + ``<policy>.loss.csv``
    in ``parts_dir``, as ``lease.sh pack`` writes them) as ``artifacts/train/<policy>/``."""
    from edgeflow.core.artifacts import read_json, write_json
    from edgeflow.core.config import load_stage_config, read_params
    from edgeflow.stage import StageContext, run_stage
    from edgeflow.training.config import TrainStageConfig, policy_config
    from edgeflow.training.results import TRAIN_JSON, TrainSummary
    from edgeflow.training.train import TrainRunConfig, dataset_inputs

    parts_dir = Path(parts_dir)
    train_json, loss_csv = parts_dir / f"{policy}.train.json", parts_dir / f"{policy}.loss.csv"
    for p in (train_json, loss_csv):
        if not p.is_file():
            raise DataError(f"{p}: missing; fetch it with the pack ('lease.sh pack {policy}' writes it)")
    trained = TrainSummary.from_json(read_json(train_json), str(train_json))
    if trained.policy != policy:
        raise DataError(f"{train_json}: not the train.json of policy {policy!r}")
    cfg = load_stage_config(TrainStageConfig, params)
    run = TrainRunConfig(
        base=cfg.base, paths=cfg.paths, train=cfg.train, policy=policy_config(policy, read_params(params))
    )

    def body(_: TrainRunConfig, ctx: StageContext) -> None:
        unpack(parts_dir, ctx.out_dir / "pretrained_model", policy)
        meta = read_json(ctx.out_dir / "pretrained_model" / "edgeflow_pack.json")
        shutil.copy2(loss_csv, ctx.out_dir / "loss.csv")
        adopted = {
            "adopted_from": str(parts_dir),
            "weights_dtype": meta["dtype"],
            "weights_note": "inference weights rounded to bfloat16 for transfer; the FP32 reference "
            "is these rounded weights in FP32",
            "source_weights_sha256": meta["source_sha256"],
        }
        summary = replace(trained, extra={**trained.extra, **adopted}).to_json()
        write_json(ctx.out_dir / TRAIN_JSON, summary)
        ctx.tracker.set_tags({"device": trained.device, "policy": policy, "adopted": "true"})
        ctx.tracker.log_metrics({"train": {k: v for k, v in summary.items() if isinstance(v, (int, float))}})

    return run_stage(
        f"train@{policy}",
        run,
        body,
        out_dir=cfg.paths.stage_dir("train", policy),
        inputs=dataset_inputs(cfg.paths),
        experiment=cfg.base.experiment,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m edgeflow.reference.pack", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("pack", help="pack the newest inference weights under SRC into OUT")
    s.add_argument("src")
    s.add_argument("out")
    s.add_argument("--name", required=True)
    s.add_argument("--part-mib", type=float, default=15.0)
    u = sub.add_parser("unpack", help="rebuild a pretrained_model folder from the parts in PARTS_DIR")
    u.add_argument("parts_dir")
    u.add_argument("dest")
    u.add_argument("--name", required=True)
    d = sub.add_parser("adopt", help="publish the packed policy in PARTS_DIR as the train@POLICY output")
    d.add_argument("parts_dir")
    d.add_argument("--policy", required=True, choices=("act", "diffusion"))
    d.add_argument("--params", default="params.yaml")
    a = p.parse_args(argv)
    try:
        if a.cmd == "pack":
            meta = pack(a.src, a.out, a.name, a.part_mib)
            print(
                json.dumps(
                    {k: meta[k] for k in ("name", "step", "parts", "packed_bytes", "max_rel_rounding_error")}
                )
            )
        elif a.cmd == "unpack":
            print(unpack(a.parts_dir, a.dest, a.name))
        else:
            print(adopt(a.parts_dir, a.policy, a.params))
    except EdgeflowError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
