"""Benchmark engines against the PyTorch eager baseline in one run (device-safe at import).

One call measures, with the timing protocol of :mod:`edgeflow.measure.timing`: the eager FP32
baseline (when asked), every engine given, this machine's peak matrix-multiply rate for each
precision involved, and each graph's FLOPs — so speed-ups, fraction of peak and dispersion all come
from the same run on the same load.
"""

from __future__ import annotations

import logging
import os
import platform
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from edgeflow.core.errors import MissingDependencyError
from edgeflow.core.optional import is_available
from edgeflow.measure.config import BenchmarkSectionConfig
from edgeflow.measure.flops import graph_flops
from edgeflow.measure.peak import measure_peak
from edgeflow.measure.timing import (
    BenchmarkError,
    Candidate,
    Protocol,
    file_size,
    measure_candidates,
    speedups,
)

log = logging.getLogger(__name__)

BASELINE = "pytorch_fp32"
TORCH_FACTORY = "edgeflow.measure.torch_ref:load_torch_reference"
ENGINE_FACTORY = "edgeflow.engines:load_engine_policy"


def machine_load() -> dict[str, Any]:
    """Load average and CPU facts, recorded beside every timing (a shared machine is noisy)."""
    la = os.getloadavg()
    return {
        "loadavg_1m": la[0],
        "loadavg_5m": la[1],
        "loadavg_15m": la[2],
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "processor": platform.processor(),
    }


def benchmark_engines(
    engines: Mapping[str, str | os.PathLike[str]],
    golden_dir: str | os.PathLike[str],
    cfg: BenchmarkSectionConfig,
    checkpoint: str | os.PathLike[str] | None,
    progress: bool = True,
    source_onnx: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """Time the eager baseline (if ``cfg.baseline == "pytorch"``) and each engine folder.

    Args:
        engines: result name → engine folder (engine.json + model file).
        golden_dir: folder with golden.npz (the byte-identical inputs of every candidate).
        cfg: the protocol.
        checkpoint: the LeRobot checkpoint of the eager baseline (required with baseline=pytorch).
        source_onnx: the exported FP32 graph every engine was built from; its FLOPs are every
            candidate's arithmetic (an ORT-optimized fp32 engine holds fused contrib ops whose
            shapes ONNX cannot infer). Without it, each engine's own graph is counted.
    """
    from edgeflow.engines import read_engine_manifest
    from edgeflow.engines.manifest import engine_bytes

    if cfg.baseline == "pytorch":
        if checkpoint is None:
            raise BenchmarkError(
                "benchmark.baseline=pytorch needs the reference checkpoint; none was recorded"
            )
        if not is_available("torch"):
            raise MissingDependencyError(
                "benchmark.baseline=pytorch but torch is not installed here; install "
                "'edgeflow[host]' or set benchmark.baseline=none"
            )
    from edgeflow.core.integrity import verify_artifact

    manifests = {name: read_engine_manifest(folder) for name, folder in engines.items()}
    # Verified here, in the stage's own process, before any worker starts: a changed engine or
    # checkpoint stops the benchmark at once with one line, and the stage's manifest records what the
    # workers load (with hashes; --allow-unverified reaches them through the environment).
    for name, folder in engines.items():
        verify_artifact(folder, what=f"engine ({name})")
    if cfg.baseline == "pytorch":
        verify_artifact(checkpoint, what="checkpoint (the eager baseline)")
    load_before = machine_load()
    candidates: list[Candidate] = []
    if cfg.baseline == "pytorch":
        candidates.append(
            Candidate(
                BASELINE,
                TORCH_FACTORY,
                (str(checkpoint),),
                {"device": cfg.torch_device},
                cuda_stream=cfg.torch_device == "cuda",
                file_size_bytes=file_size(Path(checkpoint) / "model.safetensors")
                if (Path(checkpoint) / "model.safetensors").exists()
                else 0,
            )
        )
    flops: dict[str, dict[str, Any]] = {}
    for name, folder in engines.items():
        m = manifests[name]
        model = Path(folder) / m["model_file"]
        candidates.append(
            Candidate(
                name,
                ENGINE_FACTORY,
                (str(folder),),
                {"threads": cfg.threads or None},
                file_size_bytes=engine_bytes(folder, m),  # model.bin, external data included
            )
        )
        if source_onnx is None and model.suffix == ".onnx":
            flops[name] = graph_flops(model)
    if source_onnx is not None:
        src_flops = graph_flops(source_onnx)
        src_flops["source"] = str(source_onnx)
        flops = {name: src_flops for name in engines}
    # The baseline does the fp32 engine's arithmetic.
    fp32_flops = next((flops[n] for n in flops if manifests[n]["precision"] == "fp32"), None)
    if BASELINE in {c.name for c in candidates}:
        src = fp32_flops or next(iter(flops.values()), None)
        if src is not None:
            flops[BASELINE] = src
    precisions = sorted(
        {m["precision"] for m in manifests.values()} | ({"fp32"} if cfg.baseline == "pytorch" else set())
    )
    peaks = {}
    for p in precisions:
        peaks[p] = measure_peak(
            p, sizes=cfg.peak.sizes, min_duration_s=cfg.peak.min_duration_s, threads=cfg.threads
        )
    protocol = Protocol(
        warmup_iters=cfg.warmup_iters,
        min_duration_s=cfg.min_duration_s,
        min_iters=cfg.min_iters,
        repeats=cfg.repeats,
        threads=cfg.threads,
    )
    results = measure_candidates(candidates, golden_dir, protocol, progress=progress)
    shapes = {name: tuple(r["output_shape"]) for name, r in results.items()}
    if len(set(shapes.values())) != 1:
        raise BenchmarkError(f"output shapes differ across backends: {shapes}")
    ratios = speedups(results, BASELINE) if BASELINE in results else {}
    for name, r in results.items():
        prec = manifests[name]["precision"] if name in manifests else "fp32"
        r["precision"] = prec
        r["backend"] = manifests[name]["backend"] if name in manifests else "pytorch"
        f = flops.get(name)
        r["flops"] = f["total_flops"] if f else None
        peak = peaks[prec]["peak_gflops"]
        r["peak_gflops"] = peak
        if f:
            achieved = f["total_flops"] / (r["summary"]["p50_ms"] / 1000.0) / 1e9
            r["achieved_gflops"] = achieved
            r["fraction_of_peak"] = achieved / peak
        else:
            r["achieved_gflops"] = r["fraction_of_peak"] = None
        if name in ratios:
            r["speedup_vs_eager"] = ratios[name]
        policy = manifests[name]["policy"] if name in manifests else {}
        steps = policy.get("num_inference_steps")
        if policy.get("type") == "diffusion" and steps:
            # The engine is one denoising step; a full action is the scheduler's steps of it.
            r["full_action_latency_ms"] = {
                k: steps * r["summary"][k] for k in ("mean_ms", "p50_ms", "p99_ms")
            }
            r["num_inference_steps"] = int(steps)
    # The fp32 engine separates what compiling the graph buys (eager → fp32 engine) from what the
    # lower precision buys (fp32 engine → fp16/int8 engine), both paired within this run.
    effects: dict[str, Any] = {}
    fp32_engine = next((n for n in engines if manifests[n]["precision"] == "fp32"), None)
    if fp32_engine is not None:
        if BASELINE in results:
            effects["compilation_speedup"] = ratios[fp32_engine]
        effects["precision_speedup_vs_fp32_engine"] = {
            n: v for n, v in speedups(results, fp32_engine).items() if n != BASELINE
        }
    return {
        "effects": effects,
        "golden_sha256": next(iter(results.values()))["golden_sha256"],
        "protocol": {
            "warmup_iters": cfg.warmup_iters,
            "min_duration_s": cfg.min_duration_s,
            "min_iters": cfg.min_iters,
            "repeats": cfg.repeats,
            "threads": cfg.threads,
            "interleaved": True,
            "process_per_candidate": True,
            "torch_device": cfg.torch_device,
        },
        "baseline": BASELINE if BASELINE in results else None,
        "peak": peaks,
        "flops": {n: f for n, f in flops.items() if n != BASELINE},
        "results": results,
        "machine_load_before": load_before,
        "machine_load_after": machine_load(),
    }


def headline(report: Mapping[str, Any]) -> dict[str, Any]:
    """The numbers a person reads first, per candidate (no raw samples)."""
    out = {}
    for name, r in report["results"].items():
        s = r["summary"]
        row = {k: s[k] for k in ("mean_ms", "p50_ms", "p95_ms", "p99_ms", "max_ms", "throughput_per_s")}
        row["p50_ms_95_lo"], row["p50_ms_95_hi"] = r["p50_ms_95"]["lo"], r["p50_ms_95"]["hi"]
        row["file_size_mb"] = r["file_size_bytes"] / 2**20
        row["peak_rss_mb"] = r["peak_rss_mb"]
        row["runtime_memory_mb"] = r["runtime_memory_mb"]
        if r.get("fraction_of_peak") is not None:
            row["fraction_of_peak"] = r["fraction_of_peak"]
            row["achieved_gflops"] = r["achieved_gflops"]
        row["peak_gflops"] = r["peak_gflops"]
        if "speedup_vs_eager" in r:
            sp = r["speedup_vs_eager"]
            row["speedup_vs_eager"], row["speedup_95_lo"], row["speedup_95_hi"] = (
                sp["mean"],
                sp["lo"],
                sp["hi"],
            )
        if "full_action_latency_ms" in r:
            row["full_action_p50_ms"] = r["full_action_latency_ms"]["p50_ms"]
        out[name] = row
    return out


def markdown_benchmark(report: Mapping[str, Any]) -> str:
    """The benchmark table as Markdown."""
    rows = headline(report)
    lines = [
        "| candidate | p50 ms (95 % CI over repeats) | mean | p95 | p99 | max | throughput /s | speed-up vs eager "
        "| fraction of peak | file MB | peak RSS MB |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: |",
    ]
    for name, r in rows.items():
        ci = f"{r['p50_ms']:.2f} [{r['p50_ms_95_lo']:.2f}, {r['p50_ms_95_hi']:.2f}]"
        sp = (
            f"{r['speedup_vs_eager']:.2f}× [{r['speedup_95_lo']:.2f}, {r['speedup_95_hi']:.2f}]"
            if "speedup_vs_eager" in r
            else "baseline"
            if name == report.get("baseline")
            else "–"
        )
        fop = f"{100 * r['fraction_of_peak']:.1f} %" if "fraction_of_peak" in r else "–"
        lines.append(
            f"| {name} | {ci} | {r['mean_ms']:.2f} | {r['p95_ms']:.2f} | {r['p99_ms']:.2f} | {r['max_ms']:.2f} "
            f"| {r['throughput_per_s']:.2f} | {sp} | {fop} | {r['file_size_mb']:.1f} | {r['peak_rss_mb']:.0f} |"
        )
    eff = report.get("effects", {})
    if "compilation_speedup" in eff:
        c = eff["compilation_speedup"]
        lines += [
            "",
            f"Compilation effect (eager → fp32 engine): {c['mean']:.2f}× [{c['lo']:.2f}, {c['hi']:.2f}].",
        ]
    for n, v in eff.get("precision_speedup_vs_fp32_engine", {}).items():
        lines.append(
            f"Precision effect (fp32 engine → {n}): {v['mean']:.2f}× [{v['lo']:.2f}, {v['hi']:.2f}]."
        )
    ld = report["machine_load_before"]
    lines += [
        "",
        f"Machine load (1-min average) before: {ld['loadavg_1m']:.2f} on {ld['cpu_count']} CPUs; "
        f"after: {report['machine_load_after']['loadavg_1m']:.2f}.",
    ]
    return "\n".join(lines) + "\n"
