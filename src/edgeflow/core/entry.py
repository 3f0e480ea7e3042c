"""What every entry point (stage script, CLI command) shares: logging, and one-line errors."""

from __future__ import annotations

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
