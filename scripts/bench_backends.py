"""ONNX Runtime against OpenVINO on a trained pipeline's own engines, side by side in one run.

What ``build_engine.backend=auto`` should pick on this CPU, measured on a real policy rather than
random weights: from a project whose export-onnx, calibrate, fidelity-golden and train@act have run,
build every (backend, precision) pair this CPU runs (a pair it cannot run is recorded, not built),
then time them all with the benchmark's own protocol beside PyTorch eager (interleaved repeats, one
process per candidate, byte-identical inputs) and measure each one's fidelity on the golden
held-out frames.

    python scripts/bench_backends.py --project /path/to/project --out results/bench/backends-NAME \\
        [--precisions fp32 int8] [--min-duration-s 5 --repeats 3]

Writes ``backends.json`` and ``backends.md`` (CPU model and flags first) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--project", required=True, help="project folder (its artifacts/ has export-onnx, calibrate, …)"
    )
    p.add_argument("--out", required=True, help="output folder (backends.json, backends.md)")
    p.add_argument(
        "--precisions", nargs="+", default=["fp32", "int8"], help="precisions to build per backend"
    )
    p.add_argument("--backends", nargs="+", default=["onnxruntime", "openvino"])
    p.add_argument("--min-duration-s", type=float, default=5.0, help="measured seconds per repeat")
    p.add_argument("--repeats", type=int, default=3, help="interleaved repeats per candidate")
    p.add_argument("--warmup-iters", type=int, default=5)
    p.add_argument("--threads", type=int, default=0, help="intra-op threads (0: each runtime's default)")
    args = p.parse_args(argv)

    from edgeflow.core.artifacts import read_json, write_json
    from edgeflow.core.logging import setup_logging
    from edgeflow.engines import load_engine_policy
    from edgeflow.engines.build import BuildEngineConfig, build_engine, unsupported_engine
    from edgeflow.engines.build_openvino import OpenVINOConfig, OpenVINOInt8Config
    from edgeflow.engines.cpu import cpu_info, resolve_backend
    from edgeflow.measure.config import BenchmarkSectionConfig, PeakConfig
    from edgeflow.measure.fidelity import GOLDEN_JSON, engine_fidelity, load_golden
    from edgeflow.measure.inference import benchmark_engines, headline, machine_load

    setup_logging()
    # the project's own files name each other relative to its folder (golden.json's checkpoint)
    out = Path(args.out).resolve()
    os.chdir(args.project)
    art = Path("artifacts")
    export_dir, calib, golden_dir = art / "export-onnx", art / "calibrate", art / "fidelity-golden"
    for need in (export_dir / "model.onnx", calib / "calibration.json", golden_dir / GOLDEN_JSON):
        if not need.is_file():
            print(
                f"bench_backends: {need} not found; run 'dvc repro fidelity-golden calibrate' in --project",
                file=sys.stderr,
            )
            return 2
    export = read_json(export_dir / "export.json")
    # the project's own NNCF settings (its params.yaml), so OpenVINO int8 is the engine the pipeline builds
    import yaml

    params_file = Path("params.yaml")
    params = yaml.safe_load(params_file.read_text()) if params_file.is_file() else {}
    ov_int8 = ((params.get("build_engine") or {}).get("openvino") or {}).get("int8") or {}
    # the float layers of OpenVINO's int8: auto (bf16 where the CPU has it, else fp32), whatever an older
    # params.yaml fixed, so the pair is the one this CPU runs
    ov_int8 = {**ov_int8, "float_precision": "auto"}
    cpu = cpu_info()
    started, load_start = time.time(), machine_load()
    not_supported: dict[str, str] = {}
    builds: dict[str, dict] = {}
    golden = load_golden(golden_dir)
    checkpoint = read_json(golden_dir / GOLDEN_JSON).get("checkpoint")
    with tempfile.TemporaryDirectory(prefix="edgeflow-backends-") as tmp:
        engines: dict[str, Path] = {}
        for backend in args.backends:
            cfg = BuildEngineConfig(
                backend=backend,
                openvino=OpenVINOConfig(int8=OpenVINOInt8Config(**ov_int8)) if ov_int8 else OpenVINOConfig(),
            )
            for prec in args.precisions:
                name = f"{backend}_{prec}"
                if (u := unsupported_engine(backend, prec)) is not None:
                    not_supported[name] = u.reason
                    continue
                t0 = time.perf_counter()
                m = build_engine(
                    export_dir / "model.onnx", prec, Path(tmp) / name, export=export, cfg=cfg, calib_dir=calib
                )
                builds[name] = {
                    "build_s": round(time.perf_counter() - t0, 1),
                    "headline": m["layers"].get("headline"),
                }
                engines[name] = Path(tmp) / name
        fidelity = {
            n: engine_fidelity(load_engine_policy(d, threads=args.threads or None), golden, 5.0)
            for n, d in engines.items()
        }
        protocol = BenchmarkSectionConfig(
            baseline="pytorch" if checkpoint else "none",
            warmup_iters=args.warmup_iters,
            min_duration_s=args.min_duration_s,
            min_iters=5,
            repeats=args.repeats,
            threads=args.threads,
            peak=PeakConfig(sizes=[512, 1024]),
        )
        report = benchmark_engines(
            engines, golden_dir, protocol, checkpoint, source_onnx=export_dir / "model.onnx"
        )
    head = headline(report)
    result = {
        "cpu": {**cpu.as_dict(), "label": cpu.label()},
        "backend_selection_auto": resolve_backend("auto"),
        "project": str(Path.cwd()),
        "policy": export.get("policy"),
        "headline": head,
        "fidelity_worst_dim_max_pct": {n: r["worst_dim_max_pct"] for n, r in fidelity.items()},
        "builds": builds,
        "not_supported": not_supported,
        "effects": report.get("effects"),
        "machine_load_at_start": load_start,
        "machine_load_at_end": machine_load(),
        "wall_s": round(time.time() - started, 1),
        "command": "python scripts/bench_backends.py " + " ".join(sys.argv[1:] if argv is None else argv),
    }
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "backends.json", result)
    md = [
        f"# ONNX Runtime vs OpenVINO on {export.get('policy', {}).get('type', 'the')} policy's own engines",
        "",
        f"Measured on {cpu.label()}; 1-minute load {load_start['loadavg_1m']:.1f} at the start, "
        f"{result['machine_load_at_end']['loadavg_1m']:.1f} at the end; `auto` picks "
        f"{result['backend_selection_auto']['backend']} here ({result['backend_selection_auto']['reason']}).",
        "",
        "| candidate | p50 (ms) | speed-up vs eager (95 % interval) | worst dim (% of range) |",
        "| --- | ---: | --- | ---: |",
    ]
    for n, h in head.items():
        sp = h.get("speedup_vs_eager")
        ci = f" [{h['speedup_95_lo']:.2f}, {h['speedup_95_hi']:.2f}]" if "speedup_95_lo" in h else ""
        fid = result["fidelity_worst_dim_max_pct"].get(n)
        md.append(
            f"| {n} | {h.get('p50_ms', float('nan')):.3g} | "
            f"{'' if sp is None else f'{sp:.2f}×'}{ci} | {'' if fid is None else f'{fid:.3g}'} |"
        )
    for n, why in not_supported.items():
        md.append(f"| {n} | not supported on this CPU | | ({why}) |")
    (out / "backends.md").write_text("\n".join(md) + "\n")
    print(json.dumps({"out": str(out), "headline": {n: h.get("p50_ms") for n, h in head.items()}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
