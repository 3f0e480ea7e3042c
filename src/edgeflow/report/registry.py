"""The report's recommended engine, registered in the MLflow Model Registry.

The engine of the recommended precision (``artifacts/build-engine/<precision>``) becomes a version of
``report.registered_model``, tagged with what it was chosen on, and ``report.registry_alias`` moves to
it. Promoting or rolling back what runs on a robot is then MLflow's own workflow: point another alias
(``@deployed``) at a version, and ``edgeflow deploy --engine models:/<name>@deployed`` runs it.
"""

from __future__ import annotations

import logging
from typing import Any

from edgeflow.report.config import ReportConfig
from edgeflow.report.rules import Choice, chunkings
from edgeflow.report.sections.trials import conditions
from edgeflow.report.sources import PipelineOutputs, as_float, dotted, engine_manifest

log = logging.getLogger(__name__)


def version_tags(outs: PipelineOutputs, choices: list[Choice], precision: str) -> dict[str, str]:
    """The registered version's tags: precision, backend, fidelity, latency, success and the loop setting."""
    by_item = {c.item: c for c in choices}
    engine = outs.items("build-engine").get(precision)
    meta = engine_manifest(engine)
    fid = outs.items("fidelity").get(precision)
    bench = outs.items("benchmark").get(precision)
    tags = {
        "precision": precision,
        "backend": meta.backend if meta else "",
        "fidelity_worst_dim_max_pct": as_float(
            dotted(fid.metrics if fid else None, "fidelity.worst_dim_max_pct")
        ),
        "latency_p50_ms": as_float(dotted(bench.metrics if bench else None, "benchmark.engine.p50_ms")),
        "speedup_vs_eager": as_float(
            dotted(bench.metrics if bench else None, "benchmark.engine.speedup_vs_eager")
        ),
        "success": by_item["task success"].value if "task success" in by_item else None,
        "n_action_steps": by_item["n_action_steps"].value if "n_action_steps" in by_item else None,
        "policy": by_item["policy"].value if "policy" in by_item else None,
    }
    out = {}
    for k, v in tags.items():
        if v is None or v == "":
            continue
        out[k] = f"{v:.4g}" if isinstance(v, float) else str(v)
    return out


def engine_results(outs: PipelineOutputs, choices: list[Choice]) -> dict[str, tuple[dict, dict]]:
    """Per engine precision: (metrics, params) to attach to its MLflow LoggedModel — fidelity, latency
    and speed-up from its own stages, and closed-loop success at the recommended n_action_steps (else
    at the engine's first evaluated chunking), with the n_action_steps it was measured at as a param."""
    by_item = {c.item: c for c in choices}
    n_value = by_item["n_action_steps"].value if "n_action_steps" in by_item else None
    chunks = chunkings(outs)
    conds = conditions(outs)
    out = {}
    for precision in outs.items("build-engine"):
        fid = outs.items("fidelity").get(precision)
        bench = outs.items("benchmark").get(precision)
        bm = bench.metrics if bench else None
        metrics = {
            "fidelity_worst_dim_max_pct": as_float(
                dotted(fid.metrics if fid else None, "fidelity.worst_dim_max_pct")
            ),
            "latency_p50_ms": as_float(dotted(bm, "benchmark.engine.p50_ms")),
            "latency_mean_ms": as_float(dotted(bm, "benchmark.engine.mean_ms")),
            "speedup_vs_eager": as_float(dotted(bm, "benchmark.engine.speedup_vs_eager")),
        }
        params: dict[str, str] = {}
        mine = {k: c for k, c in chunks.items() if c.precision == precision}
        name = None
        if mine and n_value is not None:
            n = int(n_value.split()[0])
            want_ens = "temporal ensembling" in n_value
            name = next(
                (k for k, c in mine.items() if c.n_action_steps == n and c.ensemble == want_ens), None
            )
        name = name or next(iter(mine), None)
        if name is not None and name in conds and conds[name].rate is not None:
            c, ch = conds[name], mine[name]
            metrics["success_rate"] = c.rate
            params["success_condition"] = name
            params["n_action_steps"] = f"{ch.n_action_steps}" + (
                " (temporal ensembling)" if ch.ensemble else ""
            )
        out[precision] = ({k: v for k, v in metrics.items() if v is not None}, params)
    return out


def log_engine_models(outs: PipelineOutputs, choices: list[Choice], tracker: Any) -> dict[str, str]:
    """Attach each engine's measured results to its LoggedModel (see :func:`engine_results`) as model
    metrics of the report's run; returns precision → model id for the engines some run had logged."""
    if tracker.run_id is None:
        return {}
    from edgeflow.tracking.models import log_engine_results

    done = {}
    for precision, (metrics, params) in engine_results(outs, choices).items():
        folder = outs.items("build-engine")[precision].folder
        model_id = log_engine_results(tracker.run_id, folder, metrics, params)
        if model_id is not None:
            done[precision] = model_id
    return done


def register_recommended(
    outs: PipelineOutputs, choices: list[Choice], cfg: ReportConfig, tracker: Any
) -> Any | None:
    """Register the recommended precision's engine; returns the ModelVersion (None: nothing to register)."""
    if not cfg.registered_model or tracker.run_id is None:
        return None
    precision = next((c.value for c in choices if c.item == "precision"), None)
    if precision is None:
        log.warning("report: no precision recommended, so no engine registered in MLflow")
        return None
    engine = outs.items("build-engine").get(precision)
    if engine is None:
        log.warning("report: build-engine@%s not found, so no engine registered in MLflow", precision)
        return None
    import mlflow

    from edgeflow.tracking.models import register_engine

    run = mlflow.MlflowClient().get_run(tracker.run_id)
    tags = version_tags(outs, choices, precision)
    tags["report_run_id"] = tracker.run_id
    for key in ("git_commit", "dvc_experiment"):
        if key in run.data.tags:
            tags[key] = run.data.tags[key]
    mv = register_engine(
        engine.folder,
        registered_name=cfg.registered_model,
        alias=cfg.registry_alias or None,
        tags=tags,
        run_id=tracker.run_id,
        experiment_id=run.info.experiment_id,
    )
    tracker.set_tags({"registered_model": f"{mv.name}/{mv.version}"})
    return mv
