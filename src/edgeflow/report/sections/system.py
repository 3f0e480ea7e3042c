"""System configuration: machine, backend, profile, dataset, seeds and versions, from the stages'
manifests (host, versions, params) and their small results."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from edgeflow.report import paper
from edgeflow.report.model import Table, cell, text
from edgeflow.report.sections.trials import eval_outputs
from edgeflow.report.sources import (
    PipelineOutputs,
    as_float,
    dotted,
    engine_manifest,
    metric_root,
    trial_records,
)

_VERSION_KEYS = (
    "python",
    "edgeflow",
    "torch",
    "lerobot",
    "onnx",
    "onnxruntime",
    "tensorrt",
    "mujoco",
    "gym-aloha",
    "opencv-python-headless",
    "dvc",
    "mlflow",
    "hydra-core",
    "numpy",
)


def system_table(outs: PipelineOutputs, tags: Mapping[str, str]) -> Table:
    """Machine, backend, profile, dataset, seeds and versions, from the stages' manifests."""
    t = Table("system", "System configuration", ["item", "this run", "seed"])
    manifests = [o for o in outs.outputs.values() if o.manifest]
    if not manifests:
        t.missing.append("any stage (no manifest.json under the artifacts root)")
    first = manifests[0] if manifests else None
    host = (first.manifest or {}).get("host", {}) if first else {}
    machine = None
    if host:
        machine = (
            f"{host.get('hostname', '?')} · {host.get('platform', '?')} · {host.get('cpu_count', '?')} CPUs"
        )
    t.add("machine", cell(machine, "{}", first), paper.SYSTEM["machine"])
    engines = outs.items("build-engine")
    built = [m for m in map(engine_manifest, engines.values()) if m is not None]
    backends = sorted({m.backend for m in built} - {""})
    eng = next(iter(engines.values()), None)
    t.add("inference backend", cell(", ".join(backends) or None, "{}", eng), paper.SYSTEM["backend"])
    reasons = sorted({m.backend_reason or "" for m in built} - {""})
    if reasons:
        t.add("backend choice", cell("; ".join(reasons), "{}", eng), "—")
    params = first.params if first else {}
    t.add("profile", cell(dotted(params, "base.profile"), "{}", first), "—")
    collect = outs.get("collect")
    task = dotted(collect.params if collect else params, "task") or {}
    if task:
        cams = ", ".join(task.get("cameras", []))
        ds = (
            f"{task.get('name')} ({task.get('env_id') or task.get('robot')}); cameras {cams} at "
            f"{task.get('image_height_px')}×{task.get('image_width_px')}, {task.get('record_fps')} Hz"
        )
    else:
        ds = None
    t.add(
        "task and cameras",
        cell(ds, "{}", collect or first),
        f"{paper.SYSTEM['robot']}; {paper.SYSTEM['cameras']}",
    )
    dataset = outs.get("dataset")
    split = (dataset.json.get("split.json") if dataset else None) or {}
    dm = metric_root(dataset) if dataset else {}
    cm = metric_root(collect) if collect else {}
    parts = []
    episodes = as_float(dm.get("episodes", cm.get("episodes")))
    if episodes is not None:
        parts.append(f"{episodes:g} episodes")
    if split:
        parts.append(
            f"{len(split.get('train_episodes', []))} train / {len(split.get('heldout_episodes', []))} held out"
        )
    frames = as_float(dm.get("frames", cm.get("frames")))
    if frames is not None:
        parts.append(f"{frames:g} frames")
    expert = as_float(cm.get("expert_success_rate"))
    if expert is not None:
        parts.append(f"scripted expert success {100 * expert:.0f} %")
    dtext = ", ".join(parts) or None
    t.add("dataset", cell(dtext, "{}", dataset or collect), "—")
    t.add("seeds", cell(_seeds(outs, params), "{}", outs.get("eval") or first), "—")
    versions: dict[str, str] = {}
    for o in manifests:
        for k, v in (o.manifest or {}).get("versions", {}).items():
            versions.setdefault(k, v)
    vtext = ", ".join(f"{k} {versions[k]}" for k in _VERSION_KEYS if k in versions) or None
    t.add("versions", cell(vtext, "{}", first), "JetPack 6, TensorRT 10.x")
    t.add("git commit", text(tags.get("git_commit")), "—")
    t.notes.append("From each stage's manifest.json (host, versions, params) and its MLflow run's tags.")
    return t


def _seeds(outs: PipelineOutputs, params: Mapping[str, Any]) -> str | None:
    base = dotted(params, "base.seed")
    parts = [f"base.seed = {base}"] if base is not None else []
    for o in eval_outputs(outs).values():
        seeds = sorted({r.seed for r in trial_records(o) if r.seed is not None})
        if seeds:
            parts.append(f"eval initial states: {len(seeds)} seeds ({seeds[0]}…{seeds[-1]})")
            break
    return "; ".join(parts) or None
