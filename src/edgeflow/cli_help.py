"""What ``edgeflow … --help`` shows beyond the options: one example per command, and the nearest verb
when one is mistyped.

The examples live here, in one table, rather than in each area's ``add_parser``: a test parses every
one of them with the real parser (so an example cannot drift from its command) and checks that no
command is left without one.
"""

from __future__ import annotations

import argparse
import difflib
import shlex
from collections.abc import Iterator

# Command path ("" = edgeflow itself) -> one example, as typed (without the leading "edgeflow").
EXAMPLES: dict[str, str] = {
    "": "deploy --engine artifacts/build-engine/int8 --robot sim --episodes 3",
    "bench": "bench inference --size small",
    "bench all": "bench all --out artifacts/bench",
    "bench camera": "bench camera --frames 600 --runs 3",
    "bench collect": "bench collect --quick",
    "bench control": "bench control --engines artifacts/build-engine",
    "bench eval": "bench eval --episodes 5",
    "bench expert": "bench expert --quick",
    "bench inference": "bench inference --size paper",
    "bench train": "bench train --policy act --quick --repeats 5",
    "config": "config compose profile=smoke collect.episodes=5",
    "config check": "config check --params params.yaml",
    "config compose": "config compose profile=smoke collect.episodes=5",
    "config show": "config show collect",
    "exp": "exp show",
    "exp show": "exp show -n 3",
    "deploy": "deploy --engine models:/edgeflow-engine@recommended --robot sim --episodes 3",
    "device": "device check --host jetson",
    "device check": "device check --host jetson",
    "device gc": "device gc --host jetson --keep-runs 3 --dry-run",
    "device setup": "device setup --host jetson --wheelhouse .wheels/device",
    "model": "model list",
    "model fetch": "model fetch models:/edgeflow-engine@recommended --host jetson",
    "model list": "model list --name edgeflow-engine",
    "report": "report --artifacts artifacts",
    "stages": "stages --dvc-yaml dvc.yaml",
    "ui": "ui --port 5001",
}


class ExampleHelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, except that a paragraph with indented lines (an example) is kept as written."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        paragraphs = []
        for para in text.split("\n\n"):
            if any(line.startswith(" ") for line in para.splitlines()):
                paragraphs.append("\n".join(indent + line for line in para.splitlines()))
            else:
                paragraphs.append(super()._fill_text(para, width, indent))
        return "\n\n".join(paragraphs)


class SuggestingArgumentParser(argparse.ArgumentParser):
    """An ArgumentParser whose "invalid choice" error for a sub-command names the nearest one.

    Sub-parsers inherit the class (``add_subparsers`` uses the parent's), so every verb and action of
    ``edgeflow`` suggests: ``edgeflow deplyo`` → ``invalid choice: 'deplyo' — did you mean 'deploy'?``.
    """

    def _check_value(self, action: argparse.Action, value: object) -> None:
        choices = action.choices
        if isinstance(action, argparse._SubParsersAction) and choices is not None and value not in choices:
            names = [str(c) for c in choices]
            close = difflib.get_close_matches(str(value), names, n=1, cutoff=0.5)
            hint = f"did you mean '{close[0]}'?" if close else "choose from " + ", ".join(names)
            raise argparse.ArgumentError(action, f"invalid choice: {value!r} — {hint}")
        super()._check_value(action, value)


def walk(
    parser: argparse.ArgumentParser, path: tuple[str, ...] = ()
) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """Every (command path, parser) below ``parser``, itself first (path "")."""
    yield " ".join(path), parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from walk(sub, (*path, name))


def add_examples(parser: argparse.ArgumentParser) -> None:
    """Append each command's example to its help (its epilog), keeping any epilog it has."""
    for path, p in walk(parser):
        example = EXAMPLES.get(path)
        if example is None:
            continue
        text = f"example:\n  edgeflow {example}"
        p.epilog = f"{p.epilog.rstrip()}\n\n{text}" if p.epilog else text
        if p.formatter_class is argparse.HelpFormatter:
            p.formatter_class = ExampleHelpFormatter


def example_argv(path: str) -> list[str]:
    """The example of ``path`` as an argv (for parsing it in tests)."""
    return shlex.split(EXAMPLES[path])
