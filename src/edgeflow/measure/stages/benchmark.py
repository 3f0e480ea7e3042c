"""DVC stage ``benchmark@<precision>`` (device-bound): the timing protocol on the engine and, in the same run,
the PyTorch eager baseline and the peak matrix-multiply rate (artifacts/benchmark/<precision>/).

    python -m edgeflow.measure.stages.benchmark {fp32,fp16,bf16,int8} [--params params.yaml]

Device side: the PyTorch baseline runs in a worker process of its own, and only when
``benchmark.baseline=pytorch``.
"""

from __future__ import annotations

import logging
from typing import Any

from edgeflow.core.artifacts import read_json, write_json
from edgeflow.core.errors import DataError
from edgeflow.measure.config import BenchmarkStageConfig as Config
from edgeflow.measure.config import check_precision
from edgeflow.stage import stage_main

STAGE = "benchmark"

log = logging.getLogger(__name__)


def run(cfg: Config, args: Any) -> None:
    """``benchmark@<precision>``: the engine and the eager baseline, measured in the same run."""
    from edgeflow.measure.fidelity import GOLDEN_JSON
    from edgeflow.measure.inference import benchmark_engines, headline, markdown_benchmark
    from edgeflow.measure.results import BENCHMARK_JSON, BenchmarkResult
    from edgeflow.stage import run_stage

    precision = check_precision(args.precision)
    engine_dir = cfg.paths.stage_dir("build-engine", precision)
    golden_dir = cfg.paths.stage_dir("fidelity-golden")
    if not (golden_dir / GOLDEN_JSON).is_file():
        raise DataError(f"{golden_dir}: no golden inputs; run 'dvc repro fidelity-golden' first")
    checkpoint = read_json(golden_dir / GOLDEN_JSON).get("checkpoint")

    def body(cfg: Config, ctx: Any) -> None:
        from edgeflow.engines.manifest import carry_unsupported

        if (u := carry_unsupported(engine_dir, ctx.out_dir, "benchmark")) is not None:
            log.warning("benchmark@%s: %s (recorded, not measured)", precision, u.message())
            ctx.tracker.log_metrics({"benchmark": {"supported": 0}})
            return
        name = f"engine_{precision}"
        engines = {name: engine_dir}
        if cfg.benchmark.with_fp32_engine and precision != "fp32":
            engines["engine_fp32"] = cfg.paths.stage_dir("build-engine", "fp32")
        source = cfg.paths.stage_dir("export-onnx", "model.onnx")
        report = benchmark_engines(
            engines, golden_dir, cfg.benchmark, checkpoint, source_onnx=source if source.is_file() else None
        )
        report["precision"] = precision
        result = BenchmarkResult.from_json(report, f"benchmark@{precision}")
        write_json(ctx.out_dir / BENCHMARK_JSON, result.to_json())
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


def main() -> None:
    stage_main(STAGE, Config, run, item_arg="precision")


if __name__ == "__main__":
    main()
