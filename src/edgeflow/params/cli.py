"""``edgeflow config``: compose params.yaml from conf/ and inspect it."""

from __future__ import annotations

import argparse

import yaml


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="compose params.yaml from conf/ and inspect it")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    c = csub.add_parser("compose", help="write params.yaml from conf/ (what `dvc exp run` does)")
    c.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. profile=smoke collect.episodes=5")
    c.add_argument("-o", "--output", default="params.yaml", help="file to write (default: params.yaml)")
    c.add_argument("--check", action="store_true", help="exit 1 if the file differs from the composition")
    c.set_defaults(func=_compose)
    k = csub.add_parser(
        "check",
        help="validate params.yaml as every stage would at its start (make run does this before dvc repro)",
    )
    k.add_argument("--params", default="params.yaml")
    k.add_argument(
        "overrides",
        nargs="*",
        help="check conf/ with these overrides instead (what `dvc exp run -S <override>` would run), "
        "writing nothing; e.g. collect.episodes=30",
    )
    k.set_defaults(func=_check)
    s = csub.add_parser("show", help="print one section of params.yaml")
    s.add_argument("section", help="top-level section, e.g. collect")
    s.add_argument("--params", default="params.yaml")
    s.set_defaults(func=_show)


def _compose(args: argparse.Namespace) -> int:
    from pathlib import Path

    from edgeflow.params.compose import compose_params, write_params

    if args.check:
        current = Path(args.output).read_text(encoding="utf-8") if Path(args.output).exists() else ""
        composed = compose_params(args.overrides)
        if current != composed:
            keys = differing_keys(yaml.safe_load(current) or {}, yaml.safe_load(composed) or {})
            where = f"at {shown_keys(keys)}" if keys else "in formatting only"
            print(
                f"{args.output} differs from conf/'s composition {where}; to keep it, put the values in "
                f"conf/ (or run it as it is); to recompose it from conf/, run 'edgeflow config compose'"
            )
            return 1
        return 0
    print(write_params(args.output, args.overrides))
    return 0


def differing_keys(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two params dicts (a section only one has: its name)."""
    out = []
    for k in sorted(set(a) | set(b), key=str):
        x, y = a.get(k), b.get(k)
        if isinstance(x, dict) and isinstance(y, dict):
            out += differing_keys(x, y, f"{prefix}{k}.")
        elif k not in a or k not in b or x != y:
            out.append(f"{prefix}{k}")
    return out


def shown_keys(keys: list[str], most: int = 6) -> str:
    return ", ".join(keys[:most]) + (f" (and {len(keys) - most} more)" if len(keys) > most else "")


def _check(args: argparse.Namespace) -> int:
    from edgeflow.core.config import read_params
    from edgeflow.params.compose import compose_params, validate_params

    if args.overrides:  # DVC composes `dvc exp run -S …` with no edgeflow check: check it here first
        validate_params(yaml.safe_load(compose_params(args.overrides)))
        print(
            f"conf/ with {' '.join(args.overrides)}: valid for every stage (dvc exp run -S would compose it)"
        )
        return 0
    validate_params(read_params(args.params))
    print(f"{args.params}: valid for every stage")
    return 0


def _show(args: argparse.Namespace) -> int:
    from edgeflow.core.config import read_params
    from edgeflow.core.errors import ConfigError

    params = read_params(args.params)
    if args.section not in params:
        raise ConfigError(f"section '{args.section}' not in {args.params}; sections: {', '.join(params)}")
    print(yaml.safe_dump({args.section: params[args.section]}, sort_keys=False), end="")
    return 0
