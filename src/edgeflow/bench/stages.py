"""Stage bodies of ``fidelity@precision``, ``benchmark@precision`` and ``feasibility``.

Device-bound: importing this module (and running ``fidelity``/``benchmark`` with an engine) needs
numpy and an engine runtime only — no torch, lerobot or mlflow (the PyTorch baseline runs in a
worker process of its own, and only when ``benchmark.baseline=pytorch``).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.bench.config import (
    PRECISIONS,
    BenchmarkStageConfig,
    FeasibilityStageConfig,
    FidelityStageConfig,
    check_precision,
)
from edgeflow.core.artifacts import read_json, write_json
from edgeflow.core.errors import DataError

log = logging.getLogger(__name__)

VERDICT_CODES = {"feasible": 2, "needs quantization": 1, "infeasible": 0}


def _engine_dir(cfg: Any, precision: str) -> Path:
    return cfg.paths.stage_dir("build-engine", precision)


def fidelity_stage(cfg: FidelityStageConfig, args: Any) -> None:
    """``fidelity@<precision>``: the engine against the golden FP32 reference."""
    from edgeflow.bench.fidelity import engine_fidelity, load_golden, markdown_fidelity
    from edgeflow.core.stage import run_stage

    precision = check_precision(args.precision)
    engine_dir = _engine_dir(cfg, precision)
    golden_dir = cfg.paths.stage_dir("fidelity-golden")
    golden = load_golden(golden_dir)

    def body(cfg: FidelityStageConfig, ctx: Any) -> None:
        from edgeflow.engines import load_engine_policy

        policy = load_engine_policy(engine_dir, threads=cfg.fidelity.threads or None)
        rep = engine_fidelity(policy, golden, cfg.fidelity.max_dim_deviation_pct)
        rep.update(precision=precision, backend=policy.manifest["backend"], engine=str(engine_dir))
        write_json(ctx.out_dir / "fidelity.json", rep)
        (ctx.out_dir / "fidelity.md").write_text(markdown_fidelity({f"{rep['backend']} {precision}": rep}))
        scalars = {
            k: rep[k]
            for k in (
                "max_abs_diff",
                "mean_abs_diff",
                "avg_dim_max_pct",
                "avg_dim_mean_pct",
                "worst_dim",
                "worst_dim_max_pct",
                "frames",
            )
        }
        scalars["within_tolerance"] = int(rep["within_tolerance"])
        ctx.tracker.log_metrics({"fidelity": scalars})
        ctx.tracker.log_artifact(ctx.out_dir / "fidelity.md")
        log.info(
            "fidelity %s: worst dim %d at %.3g %% of range (%s)",
            precision,
            rep["worst_dim"],
            rep["worst_dim_max_pct"],
            "within tolerance" if rep["within_tolerance"] else "OUT of tolerance",
        )

    run_stage(
        f"fidelity@{precision}",
        cfg,
        body,
        out_dir=cfg.paths.stage_dir("fidelity", precision),
        inputs={"engine": engine_dir, "golden": golden_dir},
        experiment=cfg.base.experiment,
    )


def benchmark_stage(cfg: BenchmarkStageConfig, args: Any) -> None:
    """``benchmark@<precision>``: the engine and the eager baseline, measured in the same run."""
    from edgeflow.bench.fidelity import GOLDEN_JSON
    from edgeflow.bench.inference import benchmark_engines, headline, markdown_benchmark
    from edgeflow.core.stage import run_stage

    precision = check_precision(args.precision)
    engine_dir = _engine_dir(cfg, precision)
    golden_dir = cfg.paths.stage_dir("fidelity-golden")
    if not (golden_dir / GOLDEN_JSON).is_file():
        raise DataError(f"{golden_dir}: no golden inputs; run 'dvc repro fidelity-golden' first")
    checkpoint = read_json(golden_dir / GOLDEN_JSON).get("checkpoint")

    def body(cfg: BenchmarkStageConfig, ctx: Any) -> None:
        name = f"engine_{precision}"
        engines = {name: engine_dir}
        if cfg.benchmark.with_fp32_engine and precision != "fp32":
            engines["engine_fp32"] = _engine_dir(cfg, "fp32")
        source = cfg.paths.stage_dir("export-onnx", "model.onnx")
        report = benchmark_engines(
            engines, golden_dir, cfg.benchmark, checkpoint, source_onnx=source if source.is_file() else None
        )
        report["precision"] = precision
        write_json(ctx.out_dir / "benchmark.json", report)
        (ctx.out_dir / "benchmark.md").write_text(markdown_benchmark(report))
        head = headline(report)
        metrics: dict[str, Any] = {"engine": head[name]}
        if "pytorch_fp32" in head:
            metrics["eager"] = head["pytorch_fp32"]
        if "engine_fp32" in head and name != "engine_fp32":
            metrics["fp32_engine"] = head["engine_fp32"]
        eff = report["effects"]
        if "compilation_speedup" in eff:
            metrics["compilation_speedup"] = eff["compilation_speedup"]["mean"]
        if name in eff.get("precision_speedup_vs_fp32_engine", {}):
            metrics["precision_speedup"] = eff["precision_speedup_vs_fp32_engine"][name]["mean"]
        metrics["machine_loadavg_1m"] = report["machine_load_before"]["loadavg_1m"]
        ctx.tracker.log_metrics({"benchmark": metrics})
        ctx.tracker.log_artifact(ctx.out_dir / "benchmark.md")

    run_stage(
        f"benchmark@{precision}",
        cfg,
        body,
        out_dir=cfg.paths.stage_dir("benchmark", precision),
        inputs={"engine": engine_dir, "golden": golden_dir},
        experiment=cfg.base.experiment,
    )


def engine_latencies(benchmark_json: dict[str, Any]) -> tuple[np.ndarray, int]:
    """All measured latencies (ms) of the engine in a benchmark@p report, and its chunk size."""
    res = benchmark_json["results"][f"engine_{benchmark_json['precision']}"]
    return np.concatenate([np.asarray(x) for x in res["latencies_ms"]]), int(res["output_shape"][0])


def feasibility_stage(cfg: FeasibilityStageConfig, args: Any) -> None:
    """``feasibility``: verdicts per (precision, n_action_steps) from every benchmark@p."""
    from edgeflow.bench.feasibility import feasibility_point, feasibility_table, markdown_table
    from edgeflow.core.stage import run_stage

    f = cfg.feasibility
    reports = {}
    for p in PRECISIONS:
        path = cfg.paths.stage_dir("benchmark", p, "benchmark.json")
        if path.is_file():
            reports[p] = read_json(path)
    if not reports:
        raise DataError(
            f"{cfg.paths.stage_dir('benchmark')}: no benchmark.json; run 'dvc repro benchmark' first"
        )
    if f.precision not in reports:
        raise DataError(
            f"feasibility.precision={f.precision} has no benchmark (measured: {', '.join(reports)}); "
            "build and benchmark that engine first"
        )

    def body(cfg: FeasibilityStageConfig, ctx: Any) -> None:
        lat, chunks = {}, {}
        for p, rep in reports.items():
            lat[p], chunks[p] = engine_latencies(rep)
        rows = feasibility_table(
            lat,
            control_rate_hz=f.control_rate_hz,
            n_action_steps_grid=f.n_action_steps_grid,
            execution=f.execution,
            max_miss_fraction=f.max_miss_fraction,
            budget_fraction=f.budget_fraction,
        )
        n_dep = f.n_action_steps or chunks[f.precision]
        if n_dep > chunks[f.precision]:
            raise DataError(
                f"feasibility.n_action_steps={n_dep} exceeds the engine's chunk of {chunks[f.precision]}"
            )
        deployed_rows = feasibility_table(
            lat,
            control_rate_hz=f.control_rate_hz,
            n_action_steps_grid=[n_dep],
            execution=f.execution,
            max_miss_fraction=f.max_miss_fraction,
            budget_fraction=f.budget_fraction,
        )
        deployed = next(r for r in deployed_rows if r["precision"] == f.precision)
        eager = {}
        for p, rep in reports.items():
            base = rep["results"].get("pytorch_fp32")
            if base:
                x = np.concatenate([np.asarray(v) for v in base["latencies_ms"]])
                eager[p] = [
                    {
                        "n_action_steps": n,
                        **feasibility_point(
                            x,
                            control_rate_hz=f.control_rate_hz,
                            n_action_steps=n,
                            execution=f.execution,
                            max_miss_fraction=f.max_miss_fraction,
                            budget_fraction=f.budget_fraction,
                        ),
                    }
                    for n in f.n_action_steps_grid
                ]
        from edgeflow.bench.feasibility import temporal_ensembling_precisions

        out = {
            "control_rate_hz": f.control_rate_hz,
            "budget_fraction": f.budget_fraction,
            "execution": f.execution,
            "max_miss_fraction": f.max_miss_fraction,
            "rows": rows,
            "deployed": deployed,
            "temporal_ensembling_affordable_with": temporal_ensembling_precisions(rows),
            "pytorch_eager_fp32_measured_with": eager,
        }
        write_json(ctx.out_dir / "feasibility.json", out)
        md = markdown_table(rows, f.control_rate_hz, f.execution)
        md += (
            f"\nDeployed point: {f.precision}, n_action_steps = {n_dep}: **{deployed['verdict']}** "
            f"(duty cycle {deployed['duty_cycle']:.3f}, missed {100 * deployed['missed_fraction']:.2f} %).\n"
        )
        (ctx.out_dir / "feasibility.md").write_text(md)
        metrics: dict[str, Any] = {
            "deployed": {
                "n_action_steps": n_dep,
                "duty_cycle": deployed["duty_cycle"],
                "missed_fraction": deployed["missed_fraction"],
                "worst_overrun_ms": deployed["worst_overrun_ms"],
                "max_rate_hz": deployed["max_rate_hz"],
                "verdict_code": VERDICT_CODES[deployed["verdict"]],
                "sustainable": int(deployed["sustainable"]),
            }
        }
        for r in rows:
            metrics.setdefault(r["precision"], {})[f"n{r['n_action_steps']}"] = {
                "duty_cycle": r["duty_cycle"],
                "missed_fraction": r["missed_fraction"],
                "max_rate_hz": r["max_rate_hz"],
                "verdict_code": VERDICT_CODES[r["verdict"]],
            }
        ctx.tracker.log_metrics({"feasibility": metrics})
        ctx.tracker.set_tags({"feasibility.deployed": f"{f.precision} n={n_dep}: {deployed['verdict']}"})
        ctx.tracker.log_artifact(ctx.out_dir / "feasibility.md")
        ctx.tracker.log_artifact(ctx.out_dir / "feasibility.json")

    inputs = {f"benchmark_{p}": cfg.paths.stage_dir("benchmark", p) for p in reports}
    run_stage(
        "feasibility",
        cfg,
        body,
        out_dir=cfg.paths.stage_dir("feasibility"),
        inputs=inputs,
        experiment=cfg.base.experiment,
    )
