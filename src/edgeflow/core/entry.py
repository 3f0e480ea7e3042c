"""What every entry point (stage module, CLI command) shares: logging, one-line errors, and how this
process was started."""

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


def main_module() -> str | None:
    """The module this process runs as ``python -m <module>``, None for a script."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    return spec.name if spec is not None and spec.name and spec.name != "__main__" else None


def launch_argv() -> list[str]:
    """This process's command line after the interpreter, to start it again (``accelerate launch``
    takes it as is): ``["-m", module, *args]`` for a stage module, ``sys.argv`` for a script. A module
    must not be run by its path: its folder would go first on ``sys.path``."""
    module = main_module()
    return ["-m", module, *sys.argv[1:]] if module else list(sys.argv)


BENCH_DESCRIPTION = "``edgeflow bench NAME``: benchmarks, each writing one JSON file (``<out>/<name>.json``)."


def bench_subparsers(sub: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """The sub-command table of the ``edgeflow bench`` verb, created on first use: each area adds its
    own benchmark to it from its ``add_parser``."""
    bench = sub.choices.get("bench")
    if bench is None:
        bench = sub.add_parser("bench", help="benchmarks (JSON out)", description=BENCH_DESCRIPTION)
        bench.add_subparsers(dest="bench_name", metavar="NAME", required=True)
    return next(a for a in bench._actions if isinstance(a, argparse._SubParsersAction))
