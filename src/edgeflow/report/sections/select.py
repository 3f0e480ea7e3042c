"""Policy selection: select's decision (``selected.json``, edgeflow.training.select), each candidate,
whether it qualified, its numbers and every reason."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from edgeflow.report.model import Table, cell, num, text
from edgeflow.report.sections.common import yes_no
from edgeflow.report.sources import PipelineOutputs, StageOutput, dotted


def selected(outs: PipelineOutputs) -> tuple[StageOutput | None, Mapping[str, Any]]:
    o = outs.get("select")
    if o is None:
        return None, {}
    return o, o.json.get("selected.json") or {}


def select_table(outs: PipelineOutputs) -> tuple[Table, str | None]:
    """The select decision (``selected.json``, edgeflow.training.select): each candidate, whether it
    qualified, its numbers and every reason."""
    o, sel = selected(outs)
    t = Table(
        "select",
        "Policy selection",
        [
            "policy",
            "qualifies",
            "held-out success",
            "loss flattened",
            "inference memory (MiB)",
            "fits memory budget",
            "reasons",
        ],
    )
    if o is None:
        t.missing.append("select")
        return t, None
    chosen = sel.get("selected")
    for name, c in (sel.get("candidates") or {}).items():
        ci = c.get("success_ci95") or [None, None]
        succ = (
            (
                f"{c.get('successes')}/{c.get('episodes')} ({100 * c['success_rate']:.0f} %, 95 % CI "
                f"{100 * ci[0]:.0f}–{100 * ci[1]:.0f} %)"
            )
            if c.get("success_rate") is not None and ci[0] is not None
            else None
        )
        t.add(
            name + (" (selected)" if name == chosen else ""),
            text(yes_no(c.get("qualifies"))),
            cell(succ, "{}", o),
            text(yes_no(c.get("loss_flattened"))),
            num(dotted(c, "memory.inference_mb"), "{:.1f}", o),
            text(yes_no(c.get("fits_memory"))),
            text("; ".join(map(str, c.get("reasons") or []))),
        )
    crit = sel.get("criterion") or {}
    t.notes.append(f"Decision: {sel.get('message', chosen or 'none')}.")
    if crit:
        t.notes.append(
            f"Criterion: held-out closed-loop success ≥ {100 * crit.get('min_success_rate', 0):.0f} % over "
            f"{len(crit.get('seeds', []))} seeds, loss falling < {100 * crit.get('max_relative_drop', 0):.1f} % "
            f"across the last {100 * crit.get('flat_window_fraction', 0):.0f} % of its curve, inference memory "
            f"(weights + activation peak) ≤ {crit.get('memory_budget_mb', 0):.0f} MiB; ties broken on success."
        )
    if sel.get("fallback"):
        t.notes.append(
            "No policy qualified: select.allow_unqualified let the best one continue — downstream numbers "
            "describe a policy that did NOT converge."
        )
    return t, chosen
