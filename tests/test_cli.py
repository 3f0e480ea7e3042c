"""`edgeflow --help` and every sub-command's help carry one example that the real parser accepts; a
mistyped verb names the nearest one."""

from __future__ import annotations

import pytest

from edgeflow.cli import build_parser
from edgeflow.cli_help import EXAMPLES, example_argv, walk
from tests.conftest import REPO, run_cmd


def test_every_command_has_an_example_that_parses():
    parser = build_parser()
    paths = [path for path, _ in walk(parser)]
    assert sorted(paths) == sorted(EXAMPLES), "commands without an example / examples without a command"
    for path, p in walk(parser):
        assert f"example:\n  edgeflow {EXAMPLES[path]}" in p.format_help(), path
        args = parser.parse_args(example_argv(path))  # raises SystemExit if the example drifted
        if path:
            assert getattr(args, "func", None) is not None or path in ("bench", "config", "device", "model")


@pytest.mark.parametrize(
    ("argv", "hint"),
    [(["deplyo"], "did you mean 'deploy'?"), (["bench", "infrence"], "did you mean 'inference'?")],
)
def test_unknown_verb_suggests_the_nearest(argv, hint):
    proc = run_cmd(["edgeflow", *argv], cwd=REPO, check=False)
    assert proc.returncode == 2 and hint in proc.stderr and "Traceback" not in proc.stderr
