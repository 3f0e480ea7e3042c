"""Assemble the report from the stage outputs under the artifacts root (pure: no files written)."""

from __future__ import annotations

import datetime as dt
import logging
from collections.abc import Callable

from edgeflow.report.closed_loop import (
    chunking_table,
    fidelity_success_table,
    lerobot_client_table,
    outcomes_table,
)
from edgeflow.report.config import ReportConfig
from edgeflow.report.int4 import int4_audit
from edgeflow.report.model import Plot, Report, Section
from edgeflow.report.plots import (
    camera_cpu_plot,
    deviation_plot,
    duty_plot,
    latency_plot,
    loss_plot,
    success_plot,
)
from edgeflow.report.rules import recommend, recommendation_table
from edgeflow.report.sections.build import build_table
from edgeflow.report.sections.camera import camera_table
from edgeflow.report.sections.convergence import convergence_table
from edgeflow.report.sections.export import export_table
from edgeflow.report.sections.feasibility import feasibility_table
from edgeflow.report.sections.fidelity import fidelity_rows, fidelity_table
from edgeflow.report.sections.health import health_table
from edgeflow.report.sections.inference import inference_table
from edgeflow.report.sections.layers import layers_table
from edgeflow.report.sections.select import select_table
from edgeflow.report.sections.system import system_table
from edgeflow.report.sections.trials import trials_table
from edgeflow.report.sources import PipelineOutputs, RunLinker

log = logging.getLogger(__name__)


def build_report(
    outs: PipelineOutputs,
    cfg: ReportConfig,
    linker: RunLinker | None = None,
    profile: str | None = None,
    draw_plots: bool = True,
) -> Report:
    """Every section of the report, from whatever subset of the pipeline has run.

    Args:
        outs: the discovered stage outputs, their ``url`` already filled (see ``link_outputs``).
        cfg: the report's settings.
        linker: for the runs' tags (git commit); None skips them.
        profile: the profile the report itself was composed with.
        draw_plots: False leaves every plot undrawn (tables only, for speed).
    """

    def draw(fn: Callable[[PipelineOutputs, ReportConfig], Plot]) -> Plot:
        if draw_plots:
            return fn(outs, cfg)
        blank = fn.__name__.removesuffix("_plot")
        return Plot(blank, blank, None, missing=["(plots not drawn)"])

    any_run = next((o.run_id for o in outs.outputs.values() if o.run_id), None)
    tags = linker.tags(any_run) if linker and any_run else {}
    choices = recommend(outs, cfg)
    layers, sentence = layers_table(outs)
    int4, _ = int4_audit(outs, run_probes=cfg.probe_int4)
    sel, chosen = select_table(outs)
    sections = [
        Section(
            "summary",
            "Recommended on-device configuration",
            "Derived by the rule beside each choice from this run's measured numbers.",
            tables=[recommendation_table(choices)],
        ),
        Section("system", "System configuration", tables=[system_table(outs, tags)]),
        Section("sensing", "Camera pipeline", tables=[camera_table(outs)], plots=[draw(camera_cpu_plot)]),
        Section(
            "training",
            "Training and selection: ACT vs Diffusion Policy",
            tables=[convergence_table(outs), health_table(outs), sel],
            plots=[draw(loss_plot)],
        ),
        Section(
            "trials",
            "Closed-loop trial results",
            tables=[trials_table(outs, cfg), lerobot_client_table(outs)],
            plots=[draw(success_plot)],
        ),
        Section(
            "chunking",
            "Whether quantization is needed depends on n_action_steps: measured as task success",
            tables=[chunking_table(outs)],
        ),
        Section("outcomes", "Why trials failed", tables=[outcomes_table(outs)]),
        Section(
            "inference",
            "Inference performance",
            tables=[inference_table(outs)],
            plots=[draw(latency_plot)],
        ),
        Section("engines", "Export and engine builds", tables=[export_table(outs), build_table(outs)]),
        Section("layers", "Layer-level INT8 outcome", intro=sentence or "", tables=[layers]),
        Section(
            "fidelity",
            "Action-output deviation vs FP32",
            tables=[fidelity_table(outs, cfg), fidelity_success_table(outs, fidelity_rows(outs))],
            plots=[draw(deviation_plot)],
        ),
        Section(
            "feasibility",
            "Control-loop feasibility",
            tables=[feasibility_table(outs)],
            plots=[draw(duty_plot)],
        ),
        Section("int4", "INT4 feasibility audit", tables=[int4]),
    ]
    now = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    context = [
        f"Built {now} from {len(outs.outputs)} stage outputs under `{outs.root}`"
        + (f", profile `{profile}`" if profile else "")
        + "."
    ]
    if tags.get("git_commit"):
        context.append(f"Code: git {tags['git_commit']}.")
    if outs.missing:
        context.append("Not run (their tables are empty or partial): " + ", ".join(outs.missing) + ".")
    else:
        context.append("Every stage of the pipeline has run.")
    return Report("edgeflow report", context, sections, list(outs.missing))
