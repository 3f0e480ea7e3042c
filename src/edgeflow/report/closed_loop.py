"""Closed-loop findings from the eval stage's outputs: the precision × n_action_steps grid measured as
task success, why trials failed, fidelity beside success, and LeRobot's own evaluation as a check.

Every number comes from ``artifacts/eval/summary.json`` (per condition: its policy, chunking, trials,
successes, Wilson interval, duty cycle, held commands, outcome counts; ``lerobot_client``) and the
fidelity stage's deviation reports; a condition's policy path names the engine precision it ran.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from edgeflow.control.failures import FAILURE_MODES
from edgeflow.control.results import ConditionSummary, EvalSummary
from edgeflow.measure.results import FidelityResult
from edgeflow.report.model import EMPTY, Cell, Table, cell, num
from edgeflow.report.sources import PipelineOutputs, StageOutput, as_float, eval_summary

# The usual chunkings of the grid (columns: ensembling, then every measured n in increasing order).
CHUNKINGS = ("ensemble", 1, 10, 25, 50, 100)


def _eval(outs: PipelineOutputs) -> tuple[StageOutput | None, EvalSummary]:
    o = outs.get("eval")
    summary = eval_summary(o)
    return o, summary if summary is not None else EvalSummary(conditions={})


def policy_label(policy: str) -> str:
    """What a condition ran: ``engine <precision>`` for an engine folder, else the policy's name."""
    p = Path(str(policy))
    if p.parent.name == "build-engine":
        return f"engine {p.name}"
    if p.name == "pretrained_model":
        return f"{p.parent.name} pytorch fp32"
    return p.name


def chunking_key(s: ConditionSummary) -> Any:
    return "ensemble" if s.ensemble else s.n_action_steps


def _grid(summary: EvalSummary) -> dict[str, dict[Any, tuple[str, ConditionSummary]]]:
    grid: dict[str, dict[Any, tuple[str, ConditionSummary]]] = {}
    for name, s in summary.conditions.items():
        grid.setdefault(policy_label(s.policy), {})[chunking_key(s)] = (name, s)
    return grid


def _success(s: ConditionSummary) -> str:
    lo, hi = as_float(s.ci95_low), as_float(s.ci95_high)
    ci = f" [{100 * lo:.0f}–{100 * hi:.0f} %]" if lo is not None and hi is not None else ""
    return f"{s.successes}/{s.trials}{ci}"


def _columns(rows: Any) -> list[Any]:
    """The chunkings measured: ensembling first, then every n_action_steps in increasing order, also
    one outside :data:`CHUNKINGS` (a policy's own chunk, such as Diffusion Policy's 32), so that every
    measured condition gets its cell."""
    present = {c for row in rows for c in row}
    return [c for c in ("ensemble",) if c in present] + sorted(c for c in present if isinstance(c, int))


def chunking_table(outs: PipelineOutputs) -> Table:
    """Success of every policy/precision at each deploy-time chunking, beside its duty cycle."""
    o, summary = _eval(outs)
    grid = _grid(summary)
    cols = _columns(grid.values())
    t = Table(
        "chunking",
        "Precision × n_action_steps in real time: task success and duty cycle",
        [
            "policy",
            *[("1 + temporal ensembling" if c == "ensemble" else f"n_action_steps {c}") for c in cols],
        ],
    )
    if o is None:
        t.missing.append("eval")
        return t
    for label, row in grid.items():
        cells: list[Cell | str] = [label]
        for c in cols:
            if c not in row:
                cells.append(Cell(EMPTY))
                continue
            name, s = row[c]
            duty = as_float(s.duty_cycle_p50)
            held = s.held_steps
            extra = [
                f"duty {duty:.2f}" if duty is not None else None,
                f"held {held}" if held is not None else None,
            ]
            src = StageOutput(
                name=f"eval@{name}", folder=o.folder / name, url=o.children.get(f"eval@{name}") or o.url
            )
            cells.append(cell(_success(s) + " (" + ", ".join(x for x in extra if x) + ")", "{}", src))
        t.add(*cells)
    rate = summary.control.rate_hz if summary.control is not None else None
    t.notes.append(
        f"Each cell: successes/trials [Wilson 95 %] of paired trials on the real-time loop at {rate:g} Hz "
        "(the simulator advances one recorded frame per command, so a late chunk costs what it costs on "
        "the robot); duty = median inference time / the time its chunk covers (n_action_steps × period; "
        "one period with ensembling), above 1 the policy cannot keep up; held = commands that repeated the "
        "last one because no fresh action existed."
        if rate
        else "Paired trials on the real-time loop."
    )
    return t


def outcomes_table(outs: PipelineOutputs) -> Table:
    """Why every trial ended as it did, per condition (edgeflow.control.failures)."""
    o, summary = _eval(outs)
    t = Table(
        "outcomes", "Trial outcomes from the simulator's privileged state", ["condition", *FAILURE_MODES]
    )
    if o is None:
        t.missing.append("eval")
        return t
    for name, s in summary.conditions.items():
        counts = s.outcomes
        if not counts:
            continue
        t.add(name, *[num(counts.get(m, 0), "{:.0f}", o) for m in FAILURE_MODES])
    t.notes.append(
        "Rules in order (edgeflow.control.failures): safety_stop = the loop's fault path ended the trial; "
        "stale_inference = ≥ 10 % of commands held for want of a fresh action; never_grasped = gym-aloha's "
        "reward never reached 'lifted'; dropped = lifted, back on the table at the end; timeout = still "
        "lifted when time ran out."
    )
    return t


def fidelity_success_table(
    outs: PipelineOutputs, fidelity: Mapping[str, tuple[StageOutput, FidelityResult]]
) -> Table:
    """Per engine precision: deviation from FP32 on held-out frames beside closed-loop success."""
    o, summary = _eval(outs)
    grid = _grid(summary)
    cols = _columns(row for label, row in grid.items() if label.startswith("engine "))
    t = Table(
        "fidelity_success",
        "Fidelity vs task success",
        [
            "engine",
            "worst dim max (% range)",
            "avg dim mean (% range)",
            *[("success, ensembling" if c == "ensemble" else f"success, n={c}") for c in cols],
        ],
    )
    if not fidelity:
        t.missing.append("fidelity")
    if o is None:
        t.missing.append("eval")
    for precision, (fo, rep) in fidelity.items():
        row = grid.get(f"engine {precision}", {})
        cells: list[Cell | str] = [
            precision,
            num(rep.worst_dim_max_pct, "{:.3g}", fo),
            num(rep.avg_dim_mean_pct, "{:.3g}", fo),
        ]
        for c in cols:
            cells.append(cell(_success(row[c][1]), "{}", o) if c in row else Cell(EMPTY))
        t.add(*cells)
    t.notes.append(
        "Deviation: |engine − FP32 PyTorch| / the dimension's dataset range on the golden held-out frames; "
        "success: the eval stage's paired trials. The seed's INT8 worst dimension was 16.98 % of range."
    )
    return t


def lerobot_client_table(outs: PipelineOutputs) -> Table:
    """LeRobot's own eval_policy on the same seeds against the eval stage's trials of that checkpoint."""
    o, summary = _eval(outs)
    t = Table(
        "lerobot_client",
        "LeRobot as a client: its own evaluation of the trained checkpoint",
        ["evaluator", "episodes", "successes", "success rate", "Wilson 95 %", "seeds"],
    )
    lr = summary.lerobot_client
    if o is None or not lr:
        t.missing.append("eval (eval.lerobot_client_episodes)")
        return t
    ours = lr.get("ours", {})
    seeds = lr.get("seeds") or []
    seed_text = f"{seeds[0]}–{seeds[-1]}" if seeds else EMPTY
    for label, r in (
        (f"edgeflow eval ({lr.get('condition')}, real-time loop)", ours),
        ("LeRobot eval_policy (lockstep, gym-aloha env)", lr),
    ):
        n, k = r.get("trials", r.get("episodes")), r.get("successes")
        t.add(
            label,
            num(n, "{:.0f}", o),
            num(k, "{:.0f}", o),
            num(None if not n else 100 * k / n, "{:.0f} %", o),
            cell(f"[{100 * r['ci95_low']:.0f} %, {100 * r['ci95_high']:.0f} %]", "{}", o),
            seed_text,
        )
    t.notes.append(
        f"{lr.get('env', '')}. LeRobot's rate inside edgeflow's interval: "
        f"{'yes' if lr.get('inside_our_interval') else 'no'}; edgeflow's inside LeRobot's: "
        f"{'yes' if lr.get('ours_inside_theirs') else 'no'}."
    )
    return t
