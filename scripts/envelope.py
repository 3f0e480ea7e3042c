"""The deployability envelope of a trained project's ACT on simulated time, outside DVC (a bounded run).

    .venv/bin/python scripts/envelope.py --project /work/ref/reference-small --trials 6 \\
        --out results/reference/reference-small/envelope

Reads the project's ``params.yaml`` (task, control, render: the eval it was trained for), runs the
eval stage's library (:func:`edgeflow.control.trials.eval_conditions`) on simulated time with one
grid: the PyTorch FP32 checkpoint at fixed latencies ``--latency-ms`` x ``--n-action-steps`` (1 runs
with temporal ensembling), plus each precision at the paper's Jetson Orin Nano latency. Without
``--engines`` the paper cells run the FP32 checkpoint's actions at each precision's latency (the
latency's effect alone, labelled so); with it, each precision's own engine. Every cell is paired on
the same initial states; writes the eval outputs and ``envelope.md`` (the report's envelope, paper
latency and non-inferiority tables) under ``--out``. The same run inside the pipeline is
``dvc exp run -S profile=reference-small -S eval.grid.trials=N eval report``.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--project", required=True, help="a pipeline checkout with artifacts/train/act")
    p.add_argument("--out", required=True, help="folder for eval/ and envelope.md")
    p.add_argument("--trials", type=int, default=6, help="paired trials per cell")
    p.add_argument("--latency-ms", type=float, nargs="+", default=[0, 20, 50, 100, 200, 400])
    p.add_argument("--n-action-steps", type=int, nargs="+", default=[1, 10, 25, 50, 100])
    p.add_argument(
        "--engines", action="store_true", help="paper cells run artifacts/build-engine/<precision>"
    )
    p.add_argument("--workers", type=int, default=1)
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO)

    import yaml

    from edgeflow.control.trials import EvalStageConfig, eval_conditions
    from edgeflow.core.artifacts import write_json
    from edgeflow.core.config import load_stage_config
    from edgeflow.report.config import ReportConfig
    from edgeflow.report.model import Report, Section
    from edgeflow.report.render import to_markdown
    from edgeflow.report.sections.envelope import decisions_table, envelope_table, paper_latency_table
    from edgeflow.report.sources import discover

    project = Path(args.project).resolve()
    art = project / "artifacts"
    params = yaml.safe_load((project / "params.yaml").read_text(encoding="utf-8"))
    ck = str(art / "train" / "act" / "pretrained_model")
    params["paths"]["artifacts"] = str(art)
    params["control"]["safety"]["stats_path"] = str(art / "dataset" / "stats.json")
    params["control"]["rate_hz"] = params["task"]["record_fps"]
    ev = params["eval"]
    ev.update(
        conditions={},
        clock="sim",
        workers=args.workers,
        videos_per_condition=0,
        lerobot_client_episodes=0,
    )
    ev.pop("grid", None)
    fixed = {"policies": {"fp32": ck}, "latency_ms": args.latency_ms, "n_action_steps": args.n_action_steps}
    precs = ("fp32", "fp16", "int8")
    paper_pol = {q: (str(art / "build-engine" / q) if args.engines else ck) for q in precs}
    out = Path(args.out).resolve()
    root = out / "artifacts"
    started = time.perf_counter()
    runs = []
    for name, grid in (
        ("fixed", {**fixed, "paper": False, "trials": args.trials}),
        (
            "paper",
            {
                "policies": paper_pol,
                "latency_ms": [],
                "paper": True,
                "n_action_steps": args.n_action_steps,
                "trials": args.trials,
            },
        ),
    ):
        ev["grid"] = grid
        cfg = load_stage_config(EvalStageConfig, params)
        d = root / ("eval" if name == "fixed" else "eval-paper")
        d.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        eval_conditions(cfg, d)
        write_json(d / "metrics.json", {"wall_s": time.perf_counter() - t0})
        runs.append(d)
    # One eval output for the report's sections: the paper cells' records appended to the fixed run's.
    import csv
    import json

    fixed_dir, paper_dir = runs

    def read_rows(path: Path) -> list[dict[str, str]]:
        with open(path, encoding="utf-8", newline="") as f:
            return list(csv.DictReader(f))

    rows, extra = read_rows(fixed_dir / "trials.csv"), read_rows(paper_dir / "trials.csv")
    with open(fixed_dir / "trials.csv", "w", encoding="utf-8", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in [*rows, *extra]:
            w.writerow(r)
    fs, ps = (
        json.loads((fixed_dir / "summary.json").read_text()),
        json.loads((paper_dir / "summary.json").read_text()),
    )
    fs["conditions"].update(ps["conditions"])
    (fixed_dir / "summary.json").write_text(json.dumps(fs, indent=2), encoding="utf-8")
    outs = discover(root)
    # The reference of the decisions: FP32 at L = 0 with the longest n_action_steps (the lockstep actions).
    ref = f"grid_fp32_l0_{max(args.n_action_steps)}"
    cfg = ReportConfig(reference_condition=ref)
    report = Report(
        title="Deployability envelope",
        context=[f"Project {project}; reference of the decisions: {ref}."],
        missing=[],
        sections=[
            Section(
                "envelope",
                f"{project.name}: success against latency on simulated time ({args.trials} paired trials a cell)",
                tables=[
                    envelope_table(outs, cfg),
                    paper_latency_table(outs, cfg),
                    decisions_table(outs, cfg),
                ],
            )
        ],
    )
    note = (
        ""
        if args.engines
        else "\n\nPaper-latency cells run the FP32 checkpoint's actions at each precision's Jetson latency.\n"
    )
    (out / "envelope.md").write_text(
        to_markdown(report) + note + f"\nWall time: {time.perf_counter() - started:.0f} s.\n",
        encoding="utf-8",
    )
    print(out / "envelope.md")


if __name__ == "__main__":
    main()
