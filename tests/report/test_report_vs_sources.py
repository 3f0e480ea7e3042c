"""Every number of the rendered report, and of its ``dvc plots`` series, against the stage files.

The checks here read the stage outputs with plain ``json``/``csv`` (never the report's readers or the
areas' typed results) and the report as the Markdown a reader sees, so a report that shows one
engine's numbers under another's name, or a success measured at another chunking, fails. They run on
the smoke pipeline's outputs and on both committed reference results: on a report rebuilt from each
committed folder by today's code, and on the committed ``report.md`` itself (so a republish is due
whenever the code's output changes).
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from edgeflow.report.build import build_report
from edgeflow.report.config import ReportConfig
from edgeflow.report.dvc_plots import plot_series
from edgeflow.report.render import to_markdown
from edgeflow.report.sources import discover

REPO = Path(__file__).resolve().parents[2]
REFERENCES = ("reference-small", "reference-cpu")
Z95 = 1.959963984540054


# ---- plain readers ---------------------------------------------------------------------------------


def _json(path: Path) -> dict:
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f))


def md_tables(md: str) -> list[tuple[list[str], list[list[str]]]]:
    """Every Markdown table as (header, rows), links reduced to their text."""
    out: list[tuple[list[str], list[list[str]]]] = []
    lines = md.splitlines()

    def cells(line: str) -> list[str]:
        parts = re.split(r"(?<!\\)\|", line.strip())[1:-1]
        return [re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", p.strip()).replace("\\|", "|") for p in parts]

    i = 0
    while i < len(lines) - 1:
        if lines[i].startswith("|") and re.match(r"^\|( --- \|)+$", lines[i + 1].strip()):
            header, rows = cells(lines[i]), []
            i += 2
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(cells(lines[i]))
                i += 1
            out.append((header, rows))
        else:
            i += 1
    return out


def table(md: str, *first_columns: str) -> dict[str, list[str]]:
    """The table whose header starts with ``first_columns``, by its first cell."""
    found = [rows for header, rows in md_tables(md) if header[: len(first_columns)] == list(first_columns)]
    assert len(found) == 1, f"{len(found)} tables start with {first_columns}"
    return {r[0]: r for r in found[0]}


def wilson(k: int, n: int) -> tuple[float, float]:
    p = k / n
    d = 1 + Z95**2 / n
    mid = (p + Z95**2 / (2 * n)) / d
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n)) / d
    return max(0.0, mid - half), min(1.0, mid + half)


def g3(x: float) -> str:
    return f"{x:.3g}"


# ---- the checks -------------------------------------------------------------------------------------


def check_inference(md: str, root: Path) -> None:
    rows = table(md, "engine", "timed calls", "mean (ms)")
    benches = {p.name: _json(p / "benchmark.json") for p in sorted((root / "benchmark").iterdir())}
    fp32 = benches["fp32"]["results"]["engine_fp32"]
    for prec, bench in benches.items():
        e = bench["results"][f"engine_{prec}"]  # the engine this benchmark@<prec> benchmarks
        row = rows[f"{e['backend']} {prec}"]
        s = e["summary"]
        mean = e["mean_ms_95"]["mean"] if e.get("mean_ms_95") else s["mean_ms"]
        assert row[1] == f"{s['n']:.0f}", (prec, row)
        assert row[2].split(" ")[0] == g3(mean), (prec, row)
        assert row[3] == g3(s["p95_ms"]) and row[4] == g3(s["max_ms"]), (prec, row)
        assert row[5] == g3(s["throughput_per_s"]), (prec, row)
        if e.get("speedup_vs_eager"):
            assert row[6].startswith(f"{e['speedup_vs_eager']['mean']:.2f}×"), (prec, row)
            ratio = e["speedup_vs_eager"]["mean"] / fp32["speedup_vs_eager"]["mean"]
            assert row[7] == f"{ratio:.2f}×", (prec, row)
        if e.get("file_size_bytes") is not None:
            assert row[9] == f"{float(e['file_size_bytes']) / 2**20:.1f}", (prec, row)
    eager = benches["fp32"]["results"][benches["fp32"]["baseline"]]
    assert rows["PyTorch eager fp32"][1] == f"{eager['summary']['n']:.0f}"


def check_latency_series(series: dict[str, list[dict]], root: Path) -> None:
    for bench_dir in sorted((root / "benchmark").iterdir()):
        prec = bench_dir.name
        e = _json(bench_dir / "benchmark.json")["results"][f"engine_{prec}"]
        x = np.asarray([v for run in e["latencies_ms"] for v in run], dtype=float)
        q = np.linspace(0.0, 1.0, min(200, x.size))
        got = series[f"latency_cdf_{prec}.csv"]
        assert [float(r["latency_ms"]) for r in got] == [round(float(v), 4) for v in np.quantile(x, q)], prec


def check_fidelity(md: str, series: dict[str, list[dict]], root: Path) -> None:
    rows = table(md, "engine", "frames", "max abs diff")
    dev = series.get("deviation.csv")
    for d in sorted((root / "fidelity").iterdir()):
        f = _json(d / "fidelity.json")
        row = rows[d.name]
        assert row[1] == f"{f['frames']:.0f}" and row[2] == g3(f["max_abs_diff"]), (d.name, row)
        assert row[4] == g3(f["avg_dim_max_pct"]) and row[5] == g3(f["avg_dim_mean_pct"]), (d.name, row)
        assert row[6] == f"{f['worst_dim']:.0f}" and row[7] == g3(f["worst_dim_max_pct"]), (d.name, row)
        if dev is not None and f.get("per_dim_max_pct") is not None:
            assert [float(r[d.name]) for r in dev] == [round(v, 6) for v in f["per_dim_max_pct"]]


def check_trials(md: str, series: dict[str, list[dict]], root: Path) -> dict:
    summary = _json(root / "eval" / "summary.json")
    records = _csv(root / "eval" / "trials.csv")
    rows = table(md, "condition", "trials", "successes")
    success_csv = {r["condition"]: r for r in series["success.csv"]}
    for name, c in summary["conditions"].items():
        mine = [r for r in records if r["condition"] == name]
        wins = sum(r["success"].strip().lower() in ("1", "true") for r in mine)
        assert (len(mine), wins) == (c["trials"], c["successes"]), name
        row = rows[name]
        assert row[1:4] == [
            str(c["trials"]),
            str(c["successes"]),
            f"{100 * c['successes'] / c['trials']:.0f} %",
        ]
        lo, hi = wilson(c["successes"], c["trials"])
        assert row[4] == f"[{100 * lo:.0f} %, {100 * hi:.0f} %]", (name, row)
        s = success_csv[name]
        assert float(s["success_pct"]) == round(100 * c["successes"] / c["trials"], 2)
        assert (float(s["wilson_lo_pct"]), float(s["wilson_hi_pct"])) == (
            round(100 * lo, 2),
            round(100 * hi, 2),
        )
    return summary


def check_recommendation(md: str, root: Path, summary: dict) -> None:
    rows = table(md, "setting", "choice", "rule", "basis")
    prec = rows["precision"][1]
    n_text = rows["n_action_steps"][1]
    if prec.startswith("—"):
        return
    # The basis' latencies are each precision's own engine.
    for p, ms in re.findall(
        r"\b(fp32|fp16|bf16|int8):? (?:mean latency )?([0-9.]+) ms", rows["precision"][3]
    ):
        e = _json(root / "benchmark" / p / "benchmark.json")["results"][f"engine_{p}"]
        assert ms == g3(e["summary"]["mean_ms"]), (p, ms)
    # Task success and the achieved rate describe the recommended precision at the recommended n.
    cond = re.search(r"condition (\S+?)[;,]", rows["task success"][3] + ";").group(1)
    c = summary["conditions"][cond]
    assert Path(c["policy"]).name == prec and Path(c["policy"]).parent.name == "build-engine", (cond, prec)
    assert str(c["n_action_steps"]) == n_text.split(" ")[0], (cond, n_text)
    assert bool(c.get("ensemble")) == ("temporal ensembling" in n_text), (cond, n_text)
    assert rows["task success"][1].startswith(f"{c['successes']}/{c['trials']} ("), rows["task success"]
    if c.get("achieved_rate_hz_mean") is not None:
        assert rows["achieved control rate"][1] == f"{c['achieved_rate_hz_mean']:.3g} Hz"
    feas = _json(root / "feasibility" / "feasibility.json")
    row = next(
        r for r in feas["rows"] if r["precision"] == prec and str(r["n_action_steps"]) == n_text.split(" ")[0]
    )
    assert row["verdict"] == "feasible", row


def check_training(md: str, root: Path) -> None:
    rows = table(md, "policy", "budget (steps)", "steps run", "final loss")
    selected = _json(root / "select" / "selected.json")
    bar = selected["criterion"]["min_success_rate"]
    for d in sorted((root / "train").iterdir()):
        t = _json(d / "train.json")
        row = rows[d.name]
        assert row[2] == f"{t['steps']:.0f}" and row[3] == f"{t['final_loss']:.4g}", (d.name, row)
        c = selected["candidates"][d.name]
        label = row[5]
        if c["success_rate"] >= bar:
            assert label.startswith("competent ("), label
        elif c["success_ci95"][1] < bar:
            assert label.startswith("not competent ("), label
        assert f"{c['successes']}/{c['episodes']} = " in label


def check_feasibility_series(series: dict[str, list[dict]], root: Path) -> None:
    feas = _json(root / "feasibility" / "feasibility.json")
    duty = {int(r["n_action_steps"]): r for r in series["duty_cycle.csv"]}
    for r in feas["rows"]:
        assert float(duty[r["n_action_steps"]][r["precision"]]) == round(float(r["duty_cycle"]), 6)


def check_chunking(md: str, summary: dict) -> None:
    found = [r for h, r in md_tables(md) if h[0] == "policy" and any("n_action_steps" in x for x in h[1:])]
    assert len(found) == 1
    rows = {r[0]: r for r in found[0]}
    for name, c in summary["conditions"].items():
        p = Path(c["policy"])
        label = f"engine {p.name}" if p.parent.name == "build-engine" else f"{p.parent.name} pytorch fp32"
        lo, hi = c["ci95_low"], c["ci95_high"]
        cell = f"{c['successes']}/{c['trials']} [{100 * lo:.0f}–{100 * hi:.0f} %]"
        assert any(x.startswith(cell) for x in rows[label][1:]), (name, cell, rows[label])


def check_all(md: str, series: dict[str, list[dict]], root: Path) -> None:
    check_inference(md, root)
    check_latency_series(series, root)
    check_fidelity(md, series, root)
    summary = check_trials(md, series, root)
    check_chunking(md, summary)
    check_recommendation(md, root, summary)
    check_training(md, root)
    check_feasibility_series(series, root)


def _rebuilt(root: Path) -> tuple[str, dict[str, list[dict]]]:
    outs = discover(root)
    report = build_report(outs, ReportConfig(probe_int4=False), None, draw_plots=False)
    series = plot_series(outs)
    # The series as dvc plots reads them: through the CSV files the stage writes.
    text = {n: [{k: str(v) for k, v in r.items()} for r in rows] for n, rows in series.items()}
    return to_markdown(report), text


@pytest.mark.parametrize("name", REFERENCES)
def test_rebuilt_reference_report_equals_its_sources(name: str) -> None:
    root = REPO / "results" / "reference" / name
    md, series = _rebuilt(root)
    check_all(md, series, root)


@pytest.mark.parametrize("name", REFERENCES)
def test_committed_reference_report_equals_its_sources(name: str) -> None:
    root = REPO / "results" / "reference" / name
    md = (root / "report" / "report.md").read_text(encoding="utf-8")
    series = {p.name: _csv(p) for p in sorted((root / "report" / "series").glob("*.csv"))}
    check_all(md, series, root)


def test_smoke_report_equals_its_sources(smoke_artifacts: Path) -> None:
    md, series = _rebuilt(smoke_artifacts)
    check_all(md, series, smoke_artifacts)


def test_the_checks_catch_another_engines_numbers(tmp_path: Path) -> None:
    """The bf16 row must be engine_bf16's: the same report with fp32's row under bf16's name fails."""
    root = REPO / "results" / "reference" / "reference-small"
    md, _ = _rebuilt(root)
    bench = _json(root / "benchmark" / "bf16" / "benchmark.json")["results"]
    right = f"| openvino bf16 | {bench['engine_bf16']['summary']['n']:.0f} |"
    wrong = f"| openvino bf16 | {bench['engine_fp32']['summary']['n']:.0f} |"
    assert right in md
    with pytest.raises(AssertionError):
        check_inference(md.replace(right, wrong), root)
