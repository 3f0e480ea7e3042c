"""``edgeflow report``: build the report from any artifacts root, outside DVC.

    edgeflow report                          # artifacts/ of params.yaml → artifacts/report/
    edgeflow report --artifacts results/     # e.g. a reference run's copied outputs → results/report/

The same code as the DVC ``report`` stage (:func:`edgeflow.report.stage.report_stage`); prints the
path of ``report.html``.
"""

from __future__ import annotations

import argparse
import dataclasses


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report", help="build report.md/report.html from the stage outputs under an artifacts root"
    )
    p.add_argument("--params", default="params.yaml", help="params file (default: params.yaml)")
    p.add_argument("--artifacts", default=None, help="artifacts root to read (default: paths.artifacts)")
    p.add_argument("--no-int4-probe", action="store_true", help="skip the ONNX Runtime INT4 probes")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from edgeflow.core.config import load_stage_config
    from edgeflow.report.config import ReportStageConfig
    from edgeflow.report.stage import report_stage

    cfg = load_stage_config(ReportStageConfig, args.params)
    if args.artifacts:
        cfg = dataclasses.replace(cfg, paths=dataclasses.replace(cfg.paths, artifacts=args.artifacts))
    if args.no_int4_probe:
        cfg = dataclasses.replace(cfg, report=dataclasses.replace(cfg.report, probe_int4=False))
    out = report_stage(cfg)
    print(f"report: {(out / 'report.html').resolve()}")
    return 0
