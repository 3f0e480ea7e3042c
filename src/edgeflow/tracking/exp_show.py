"""``edgeflow exp show``: DVC's experiments table cut to the columns a person compares.

    edgeflow exp show                    # workspace, HEAD and their experiments, about ten columns
    edgeflow exp show -n 5               # the last five commits' too

``dvc exp show`` has one column per param and metric (hundreds); this prints, per experiment, the
point it deployed (``precision.name``, ``control.n_action_steps``) and that point's headline numbers
(:mod:`edgeflow.tracking.headline`): the selected policy's held-out success, the deployed engine's
closed-loop success, p50 latency, speed-up over eager, worst per-dimension deviation, duty cycle and
feasibility verdict, in at most 160 columns. The rows come from DVC itself (``dvc.api.exp_show``).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Mapping
from typing import Any

# Widest table a terminal must show (the issue's and most editors' 160 columns).
MAX_WIDTH = 160
VERDICTS = {2: "feasible", 1: "needs quant", 0: "infeasible"}


def _get(row: Mapping[str, Any], key: str) -> Any:
    """A row's value for ``key``; DVC prefixes a key two files share with the file (``path:key``)."""
    if key in row:
        return row[key]
    return next((v for k, v in row.items() if k.endswith(f":{key}")), None)


def _num(value: Any, fmt: str) -> str:
    try:
        return fmt.format(float(value))
    except (TypeError, ValueError):
        return "-"


def headline_row(row: Mapping[str, Any]) -> dict[str, str]:
    """One DVC ``exp show`` row as the headline columns (strings; ``-`` where not measured)."""
    prec = str(_get(row, "precision.name") or "-")
    n = _get(row, "control.n_action_steps")
    name = str(row.get("Experiment") or "")
    rev = str(row.get("rev") or "")
    label = rev[:7] if (not name or name == rev) and len(rev) == 40 else (name or rev)
    verdict = _get(row, "feasibility.verdict_code")
    return {
        "experiment": label or "workspace",
        "created": str(row.get("Created") or "-"),
        "profile": str(_get(row, "base.profile") or "-"),
        "precision": prec,
        "n_steps": "chunk" if str(n) in ("None", "", "null") else str(n),
        "select act": _num(_get(row, "select.act.success_rate"), "{:.0%}"),
        "eval engine": _num(_get(row, f"eval.engine_{prec}.success_rate"), "{:.0%}"),
        "p50 ms": _num(_get(row, f"benchmark.{prec}.p50_ms"), "{:.3g}"),
        "speedup": _num(_get(row, f"benchmark.{prec}.speedup_vs_eager"), "{:.2f}x"),
        "worst dev %": _num(_get(row, f"fidelity.{prec}.worst_dim_max_pct"), "{:.3g}"),
        "duty": _num(_get(row, "feasibility.duty_cycle"), "{:.3f}"),
        "verdict": VERDICTS.get(int(verdict), "-") if isinstance(verdict, (int, float)) else "-",
    }


def format_table(rows: Iterable[Mapping[str, str]]) -> str:
    """Fixed-width text table of headline rows (first column left-aligned, the rest right)."""
    rows = list(rows)
    if not rows:
        return "no experiments (run dvc repro or dvc exp run first)"
    cols = list(rows[0])
    width = {c: max(len(c), *(len(r[c]) for r in rows)) for c in cols}

    def line(values: Mapping[str, str]) -> str:
        cells = [
            values[c].ljust(width[c]) if i < 4 else values[c].rjust(width[c]) for i, c in enumerate(cols)
        ]
        return "  ".join(cells).rstrip()

    header = line({c: c for c in cols})
    return "\n".join([header, "-" * len(header), *(line(r) for r in rows)])


def exp_rows(num: int = 1) -> list[dict[str, Any]]:
    """DVC's own experiment rows: the workspace and the last ``num`` commits, with their experiments."""
    from edgeflow.core.optional import require

    require("dvc", "edgeflow exp show")
    import dvc.api

    return list(dvc.api.exp_show(num=num))


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("exp", help="DVC experiments, cut to the headline columns")
    esub = p.add_subparsers(dest="exp_command", metavar="ACTION", required=True)
    show = esub.add_parser(
        "show",
        help="dvc exp show with about ten headline columns (fits 160 columns)",
        description=__doc__.splitlines()[0],
    )
    show.add_argument("-n", "--num", type=int, default=1, help="commits back from HEAD to show (default: 1)")
    show.set_defaults(func=_show)


def _show(args: argparse.Namespace) -> int:
    print(format_table(headline_row(r) for r in exp_rows(args.num)))
    return 0
