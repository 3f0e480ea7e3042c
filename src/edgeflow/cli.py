"""edgeflow's command line: one verb per task a robotics engineer does.

    edgeflow config compose [OVERRIDE ...]   write params.yaml from conf/ (Hydra override syntax)
    edgeflow config show SECTION             print one resolved section of params.yaml
    edgeflow stages                          list the pipeline's stages (module, device, params, matrix)

Other verbs (bench, deploy, device, …) register themselves from their area's ``cli`` module;
``edgeflow --help`` lists them all. The pipeline itself runs with ``dvc repro`` / ``dvc exp run``.
"""

from __future__ import annotations

import argparse
import importlib

from edgeflow import __version__
from edgeflow.cli_help import SuggestingArgumentParser, add_examples
from edgeflow.core.entry import run_main

# Modules that add subcommands: each defines add_parser(subparsers). Keep their imports light.
COMMAND_MODULES = [
    "edgeflow.data.bench",
    # "bench train" and "bench eval" under the data area's "bench" verb.
    "edgeflow.training.bench",
    "edgeflow.params.cli",
    # "stages": the stage table (edgeflow.pipeline.STAGES).
    "edgeflow.pipeline",
    "edgeflow.remote.cli",
    "edgeflow.control.deploy",
    # Adds "control" under an existing "bench" verb (or creates it): keep it after other bench modules.
    "edgeflow.control.bench",
    # "bench inference" (and "bench all" when no other dispatcher adds it).
    "edgeflow.measure.bench",
    # Adds "camera" under an existing "bench" verb (or creates it): keep it after other bench modules.
    "edgeflow.sensing.cli",
    "edgeflow.report.cli",
    "edgeflow.tracking.cli",
    # "ui": links into the MLflow store, then its UI; "exp show": DVC's experiments, headline columns.
    "edgeflow.tracking.ui",
    "edgeflow.tracking.exp_show",
]


def build_parser() -> argparse.ArgumentParser:
    parser = SuggestingArgumentParser(
        prog="edgeflow",
        description="From demonstrations to a quantized policy on an 8 GB Jetson. "
        "The pipeline runs with `dvc repro`; these verbs are for everything around it.",
    )
    parser.add_argument("--version", action="version", version=f"edgeflow {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    add_examples(parser)
    return parser


def _dispatch(argv: list[str] | None) -> int | None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    return args.func(args)


def main(argv: list[str] | None = None) -> None:
    """Console entry point (``edgeflow``)."""
    run_main(lambda: _dispatch(argv))
