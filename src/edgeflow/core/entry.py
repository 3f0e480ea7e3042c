"""What every entry point (stage script, CLI command) shares: logging, and one-line errors."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable

from edgeflow.core.errors import EdgeflowError
from edgeflow.core.logging import setup_logging

log = logging.getLogger("edgeflow")


def run_main(fn: Callable[[], int | None], prog: str = "edgeflow") -> None:
    """Run ``fn`` and exit: 0 on success, 2 with one ``prog: error: …`` line on an EdgeflowError,
    130 on Ctrl-C. Any other exception is a bug and keeps its traceback."""
    setup_logging()
    try:
        code = fn()
    except EdgeflowError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(code or 0)


BENCH_DESCRIPTION = "``edgeflow bench NAME``: benchmarks, each writing one JSON file (``<out>/<name>.json``)."


def bench_subparsers(sub: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """The sub-command table of the ``edgeflow bench`` verb, created on first use: each area adds its
    own benchmark to it from its ``add_parser``."""
    bench = sub.choices.get("bench")
    if bench is None:
        bench = sub.add_parser("bench", help="benchmarks (JSON out)", description=BENCH_DESCRIPTION)
        bench.add_subparsers(dest="bench_name", metavar="NAME", required=True)
    return next(a for a in bench._actions if isinstance(a, argparse._SubParsersAction))
