"""The frame every DVC stage entry point shares: typed config in, one atomic output folder out,
one MLflow run recorded.

A stage script (``stages/<name>.py``) is about this much::

    from edgeflow.core.stage import stage_main
    from edgeflow.data.collect import CollectStageConfig, collect_stage

    if __name__ == "__main__":
        stage_main("collect", CollectStageConfig, collect_stage)

and ``collect_stage(cfg, ctx)`` writes only into ``ctx.out_dir`` (a temporary sibling of the real
output, renamed into place on success) and reports metrics through ``ctx.tracker``.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from edgeflow.core.artifacts import stage_output
from edgeflow.core.config import PARAMS_FILE, load_stage_config, to_dict
from edgeflow.core.entry import run_main

C = TypeVar("C")


@dataclass
class StageContext:
    """What a stage body gets besides its config."""

    # The DVC stage name, with the matrix item if any (``build-engine@int8``).
    stage: str
    # Temporary output folder; becomes the stage's output folder when the body returns.
    out_dir: Path
    # Records metrics (MLflow + metrics.json). See edgeflow.tracking.StageRun.
    tracker: Any
    # The final output folder (for messages; write into out_dir).
    final_dir: Path


def run_stage(
    stage: str,
    cfg: Any,
    body: Callable[[Any, StageContext], None],
    *,
    out_dir: str | os.PathLike[str],
    inputs: Mapping[str, str | os.PathLike[str]] | None = None,
    experiment: str = "edgeflow",
) -> Path:
    """Run ``body(cfg, ctx)`` inside an atomic output folder and an MLflow run; returns ``out_dir``."""
    from edgeflow.tracking import stage_run
    from edgeflow.tracking.models import log_stage_models

    params = to_dict(cfg)
    out_dir = Path(out_dir)
    # The MLflow run encloses the output's publication: a failure anywhere up to and including the
    # rename into place (a full disk while writing the manifest) marks the run FAILED, never FINISHED
    # without an output.
    with (
        stage_run(stage, experiment=experiment, params=params, inputs=inputs) as tracker,
        stage_output(out_dir, stage=stage, inputs=dict(inputs or {}), params=params) as tmp,
    ):
        body(cfg, StageContext(stage=stage, out_dir=tmp, tracker=tracker, final_dir=out_dir))
        log_stage_models(tracker, stage, tmp)  # the policy / engine folder as an MLflow model
        tracker.set_tags({"mlflow_run_id_file": "mlflow_run.json"})
        if tracker.run_id:
            (tmp / "mlflow_run.json").write_text(f'{{"run_id": "{tracker.run_id}"}}\n', encoding="utf-8")
        tracker.write_metrics(tmp / "metrics.json")
    return out_dir


def stage_main(
    stage: str,
    cfg_cls: type[C],
    fn: Callable[[C, argparse.Namespace], None],
    *,
    item_arg: str | None = None,
    device_bound: bool | None = None,
) -> None:
    """Entry point for ``stages/<name>.py``: parse ``--params`` (and a matrix item), load the typed
    config, call ``fn(cfg, args)``, and turn EdgeflowErrors into one line and exit code 2.

    A device-bound stage (``device_bound``, default: listed in ``edgeflow.pipeline.DEVICE_STAGES``)
    runs on the device instead when ``device.kind`` is remote (``edgeflow.remote.dispatch``)."""

    def _main() -> None:
        p = argparse.ArgumentParser(
            prog=f"stages/{stage.replace('-', '_')}.py", description=f"DVC stage {stage}"
        )
        p.add_argument("--params", default=PARAMS_FILE, help="params file (default: params.yaml)")
        if item_arg:
            p.add_argument(item_arg, help=f"matrix item of {stage}")
        p.add_argument(
            "--allow-unverified",
            action="store_true",
            help="load engines/checkpoints even if they differ from their manifest (logged and recorded)",
        )
        args = p.parse_args()
        if args.allow_unverified:
            from edgeflow.core.integrity import allow_unverified_everywhere

            allow_unverified_everywhere()
        cfg = load_stage_config(cfg_cls, args.params)
        if device_bound if device_bound is not None else _is_device_stage(stage):
            from edgeflow.remote.dispatch import maybe_run_on_device

            if maybe_run_on_device(stage, cfg, args):
                return
        fn(cfg, args)

    run_main(_main, prog=stage)


def _is_device_stage(stage: str) -> bool:
    try:
        from edgeflow.pipeline import DEVICE_STAGES
    except ImportError:
        return False
    return stage.split("@")[0] in DEVICE_STAGES
