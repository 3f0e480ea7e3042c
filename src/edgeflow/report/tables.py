"""The seed's tables, filled from this pipeline's stage outputs.

Every builder takes the discovered :class:`~edgeflow.report.sources.PipelineOutputs` and returns a
:class:`~edgeflow.report.model.Table`; a value a stage did not produce is ``—`` and the stage is
named in ``Table.missing``. Numbers link to the MLflow run of the stage output they came from.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from edgeflow.bench.results import (
    CandidateResult,
    FidelityResult,
)
from edgeflow.evaluation.stats import mcnemar_exact, paired_table, two_sided_z, wilson_interval
from edgeflow.report import seed
from edgeflow.report.config import ReportConfig
from edgeflow.report.model import EMPTY, Cell, Table, cell, num, text
from edgeflow.report.series import trial_records
from edgeflow.report.sources import (
    PipelineOutputs,
    StageOutput,
    as_float,
    benchmark_result,
    fidelity_result,
    lookup,
    metric_root,
)

PRECISIONS = ("fp32", "fp16", "bf16", "int8")


def _order(names: list[str]) -> list[str]:
    """Precisions first in fp32 → fp16 → bf16 → int8 order, then the rest alphabetically."""

    def key(n: str) -> tuple[int, str]:
        for i, p in enumerate(PRECISIONS):
            if n == p or n.endswith(f"-{p}") or n.endswith(f"_{p}"):
                return i, n
        return len(PRECISIONS), n

    return sorted(names, key=key)


def _pm(value: Any, fmt: str = "{:.3g}") -> str | None:
    """``mean ± half-width`` (or ± std) of a metric that is a dict of repeated-run statistics."""
    mean = as_float(value)
    if mean is None:
        return None
    s = fmt.format(mean)
    if isinstance(value, Mapping):
        spread = as_float(value.get("half_width"))
        label = "95 % CI"
        lo, hi = as_float(value.get("lo")), as_float(value.get("hi"))
        if spread is None and lo is not None and hi is not None:
            return f"{s} [{fmt.format(lo)}, {fmt.format(hi)}]"
        if spread is None:
            spread, label = as_float(value.get("std")), "sd"
        if spread is not None and spread > 0:
            s += f" ± {fmt.format(spread)} ({label})"
    return s


def spread_cell(value: Any, src: StageOutput | None, fmt: str = "{:.3g}") -> Cell:
    s = _pm(value, fmt)
    return cell(s, "{}", src) if s is not None else Cell(EMPTY)


# ---- system configuration ----------------------------------------------------------------------------

_VERSION_KEYS = (
    "python",
    "edgeflow",
    "torch",
    "lerobot",
    "onnx",
    "onnxruntime",
    "tensorrt",
    "mujoco",
    "gym-aloha",
    "opencv-python-headless",
    "dvc",
    "mlflow",
    "hydra-core",
    "numpy",
)


def system_table(outs: PipelineOutputs, tags: Mapping[str, str]) -> Table:
    """Machine, backend, profile, dataset, seeds and versions, from the stages' manifests."""
    t = Table("system", "System configuration", ["item", "this run", "seed"])
    manifests = [o for o in outs.outputs.values() if o.manifest]
    if not manifests:
        t.missing.append("any stage (no manifest.json under the artifacts root)")
    first = manifests[0] if manifests else None
    host = (first.manifest or {}).get("host", {}) if first else {}
    machine = None
    if host:
        machine = (
            f"{host.get('hostname', '?')} · {host.get('platform', '?')} · {host.get('cpu_count', '?')} CPUs"
        )
    t.add("machine", cell(machine, "{}", first), seed.SYSTEM["machine"])
    engines = outs.items("build-engine")
    backends = sorted(
        {str(lookup(o.json.get("engine.json"), "backend") or "") for o in engines.values()} - {""}
    )
    eng = next(iter(engines.values()), None)
    t.add("inference backend", cell(", ".join(backends) or None, "{}", eng), seed.SYSTEM["backend"])
    reasons = sorted(
        {str(lookup(o.json.get("engine.json"), "backend_selection.reason") or "") for o in engines.values()}
        - {""}
    )
    if reasons:
        t.add("backend choice", cell("; ".join(reasons), "{}", eng), "—")
    params = first.params if first else {}
    t.add("profile", cell(lookup(params, "base.profile"), "{}", first), "—")
    collect = outs.get("collect")
    task = lookup(collect.params if collect else params, "task") or {}
    if task:
        cams = ", ".join(task.get("cameras", []))
        ds = (
            f"{task.get('name')} ({task.get('env_id') or task.get('robot')}); cameras {cams} at "
            f"{task.get('image_height_px')}×{task.get('image_width_px')}, {task.get('record_fps')} Hz"
        )
    else:
        ds = None
    t.add(
        "task and cameras",
        cell(ds, "{}", collect or first),
        f"{seed.SYSTEM['robot']}; {seed.SYSTEM['cameras']}",
    )
    dataset = outs.get("dataset")
    split = (dataset.json.get("split.json") if dataset else None) or {}
    dm = metric_root(dataset) if dataset else {}
    cm = metric_root(collect) if collect else {}
    parts = []
    episodes = as_float(dm.get("episodes", cm.get("episodes")))
    if episodes is not None:
        parts.append(f"{episodes:g} episodes")
    if split:
        parts.append(
            f"{len(split.get('train_episodes', []))} train / {len(split.get('heldout_episodes', []))} held out"
        )
    frames = as_float(dm.get("frames", cm.get("frames")))
    if frames is not None:
        parts.append(f"{frames:g} frames")
    expert = as_float(cm.get("expert_success_rate"))
    if expert is not None:
        parts.append(f"scripted expert success {100 * expert:.0f} %")
    dtext = ", ".join(parts) or None
    t.add("dataset", cell(dtext, "{}", dataset or collect), "—")
    t.add("seeds", cell(_seeds(outs, params), "{}", outs.get("eval") or first), "—")
    versions: dict[str, str] = {}
    for o in manifests:
        for k, v in (o.manifest or {}).get("versions", {}).items():
            versions.setdefault(k, v)
    vtext = ", ".join(f"{k} {versions[k]}" for k in _VERSION_KEYS if k in versions) or None
    t.add("versions", cell(vtext, "{}", first), "JetPack 6, TensorRT 10.x")
    t.add("git commit", text(tags.get("git_commit")), "—")
    t.notes.append("From each stage's manifest.json (host, versions, params) and its MLflow run's tags.")
    return t


def _seeds(outs: PipelineOutputs, params: Mapping[str, Any]) -> str | None:
    base = lookup(params, "base.seed")
    parts = [f"base.seed = {base}"] if base is not None else []
    for o in _eval_outputs(outs).values():
        recs = trial_records(o)
        seeds = sorted(
            {int(float(r["seed"])) for r in recs if "seed" in r and as_float(r["seed"]) is not None}
        )
        if seeds:
            parts.append(f"eval initial states: {len(seeds)} seeds ({seeds[0]}…{seeds[-1]})")
            break
    return "; ".join(parts) or None


# ---- camera pipeline comparison -----------------------------------------------------------------------

# (label, metric key in camera-bench's summary, format, scale, seed key) in the seed's order:
# frames, memory, CPU, latency (edgeflow.sensing.bench.TABLE_ROWS). Each value is {mean, std, min, max}
# across the bench's runs.
CAMERA_ROWS: tuple[tuple[str, str, str, float, str | None], ...] = (
    ("frames attempted", "frames_attempted", "{:.0f}", 1.0, None),
    ("frames received", "frames_received", "{:.0f}", 1.0, None),
    ("drop rate (%)", "drop_rate_pct", "{:.2f}", 1.0, None),
    ("avg system RAM (MB)", "ram_used_mb.mean", "{:.0f}", 1.0, None),
    ("peak system RAM (MB)", "ram_used_mb.peak", "{:.0f}", 1.0, None),
    ("avg swap (MB)", "swap_used_mb.mean", "{:.0f}", 1.0, None),
    ("peak swap (MB)", "swap_used_mb.peak", "{:.0f}", 1.0, None),
    ("avg process RSS (MB)", "rss_mb.mean", "{:.1f}", 1.0, None),
    ("peak process RSS (MB)", "rss_mb.peak", "{:.1f}", 1.0, None),
    ("avg CPU, all-core (%)", "cpu_all_core_pct.mean", "{:.1f}", 1.0, None),
    ("peak CPU, all-core (%)", "cpu_all_core_pct.peak", "{:.1f}", 1.0, "cpu_peak_all_core_pct"),
    ("peak single-core CPU (%)", "cpu_single_core_pct.peak", "{:.1f}", 1.0, "cpu_peak_single_core_pct"),
    ("avg capture-process CPU (% of one core)", "process_cpu_pct.mean", "{:.1f}", 1.0, None),
    ("avg paced-source CPU (% of one core, all cameras)", "source_cpu_pct.mean", "{:.1f}", 1.0, None),
    ("avg hand-off latency (ms)", "handoff_ms.mean", "{:.3f}", 1.0, None),
    ("p95 hand-off latency (ms)", "handoff_ms.p95", "{:.3f}", 1.0, None),
    ("max hand-off latency (ms)", "handoff_ms.max", "{:.3f}", 1.0, None),
    ("avg pipeline latency, blocking read (ms)", "pipeline_latency_ms.mean", "{:.2f}", 1.0, None),
    ("p95 pipeline latency, blocking read (ms)", "pipeline_latency_ms.p95", "{:.2f}", 1.0, None),
    ("worst-case pipeline latency (ms)", "pipeline_latency_ms.max", "{:.2f}", 1.0, "pipeline_latency_max_ms"),
    ("avg capture-to-available latency (ms)", "delivery_latency_ms.mean", "{:.2f}", 1.0, None),
    ("avg capture-to-hand-off age (ms)", "frame_age_ms.mean", "{:.2f}", 1.0, None),
    ("max capture-to-hand-off age (ms)", "frame_age_ms.max", "{:.2f}", 1.0, None),
)


def _flat_stats(node: Mapping[str, Any], prefix: str = "") -> dict[str, Mapping[str, Any]]:
    """``{"handoff_ms": {"p95": {"mean": …}}}`` → ``{"handoff_ms.p95": {"mean": …}}``."""
    out: dict[str, Mapping[str, Any]] = {}
    for k, v in node.items():
        if not isinstance(v, Mapping):
            continue
        if "mean" in v and not isinstance(v["mean"], Mapping):
            out[f"{prefix}{k}"] = v
        else:
            out.update(_flat_stats(v, f"{prefix}{k}."))
    return out


def camera_summary(o: StageOutput | None) -> dict[str, Mapping[str, Any]]:
    """metric → {mean, std, min, max} across runs: ``runs.json``'s summary, else metrics.json's."""
    if o is None:
        return {}
    runs = o.json.get("runs.json")
    if isinstance(runs, Mapping) and isinstance(runs.get("summary"), Mapping):
        return dict(runs["summary"])
    return _flat_stats(metric_root(o))


def camera_stat(o: StageOutput | None, key: str, scale: float = 1.0) -> dict[str, float] | None:
    """``{mean, std, min, max}`` of one camera-bench metric across runs, scaled; None if absent."""
    v = camera_summary(o).get(key)
    if isinstance(v, Mapping) and as_float(v.get("mean")) is not None:
        return {k: float(x) * scale for k, x in v.items() if as_float(x) is not None}
    return None


def _delta(a: float | None, b: float | None, fmt: str) -> str:
    if a is None or b is None:
        return EMPTY
    d = b - a
    rel = f" ({100 * d / a:+.0f} %)" if a else ""
    return ("{:+" + fmt[2:]).format(d) + rel if fmt.startswith("{:") else f"{d:+g}{rel}"


def camera_table(outs: PipelineOutputs) -> Table:
    """Legacy (OpenCV) vs GStreamer capture, the seed's layout, with Delta, and the seed beside it."""
    cams = outs.items("camera-bench")
    legacy, gst = cams.get("legacy"), cams.get("gstreamer")
    t = Table(
        "camera",
        "Camera pipeline comparison",
        ["metric", "legacy (OpenCV)", "GStreamer", "Delta", "seed legacy", "seed GStreamer", "seed Delta"],
    )
    t.missing += [f"camera-bench@{n}" for n, o in (("legacy", legacy), ("gstreamer", gst)) if o is None]
    for label, key, fmt, scale, seed_key in CAMERA_ROWS:
        a, b = camera_stat(legacy, key, scale), camera_stat(gst, key, scale)
        if a is None and b is None and seed_key is None:
            continue
        s = seed.CAMERA.get(seed_key) if seed_key else None
        t.add(
            label,
            spread_cell(a, legacy, fmt),
            spread_cell(b, gst, fmt),
            _delta(a and a["mean"], b and b["mean"], fmt),
            f"{s[0]:g}" if s else EMPTY,
            f"{s[1]:g}" if s else EMPTY,
            _delta(s[0], s[1], "{:.2f}") if s else EMPTY,
        )
    runs = camera_stat(legacy or gst, "runs")
    setup = next(
        (o.json["runs.json"].get("setup", {}) for o in (legacy, gst) if o and "runs.json" in o.json), {}
    )
    where = ", ".join(
        f"{k} {setup[k]}" for k in ("cameras", "width_px", "height_px", "fps", "frames_per_run") if k in setup
    )
    t.notes.append(
        ("Mean ± sd across {:g} runs per backend".format(runs["mean"]) if runs else "Means across runs")
        + (f" ({where})" if where else "")
        + "; Delta = GStreamer − legacy (relative change in brackets)."
    )
    t.notes.append(
        "Seed: Jetson Orin Nano, three USB cameras at 640×480 and 10 fps, GStreamer/NVMM path, tegrastats, "
        "means of five runs without dispersion."
    )
    return t


# ---- closed-loop trials --------------------------------------------------------------------------------


@dataclass
class Condition:
    """One eval condition's outcome."""

    name: str
    successes: int | None
    trials: int | None
    # Per-trial outcomes by initial-state seed (for the paired test); {} when not recorded.
    by_seed: dict[int, bool]
    src: StageOutput
    # The stage's own numbers, to cross-check ours.
    reported_rate: float | None = None
    achieved_rate_hz: float | None = None
    overruns: float | None = None

    @property
    def rate(self) -> float | None:
        if self.successes is None or not self.trials:
            return None
        return self.successes / self.trials


def _eval_outputs(outs: PipelineOutputs) -> dict[str, StageOutput]:
    items = outs.items("eval")
    if items:
        return items
    single = outs.get("eval")
    return {"eval": single} if single else {}


def conditions(outs: PipelineOutputs) -> dict[str, Condition]:
    """Every eval condition: the eval stage's ``summary.json`` (per condition: trials, successes,
    loop timing) and its per-trial records ``trials.csv`` (condition, seed, success …) for the
    paired tests (edgeflow.control.trials). Each condition links to its own MLflow run
    (``eval@<condition>``, a child of the stage's run) when there is one."""
    found: dict[str, Condition] = {}
    for o in _eval_outputs(outs).values():
        summary = o.json.get("summary.json") or {}
        per_cond = summary.get("conditions") or {}
        grouped: dict[str, list[dict[str, Any]]] = {}
        for r in trial_records(o):
            grouped.setdefault(str(r.get("condition", o.item or "eval")), []).append(r)
        for cname in [*per_cond, *(c for c in grouped if c not in per_cond)]:
            m = per_cond.get(cname, {})
            rs = grouped.get(cname, [])
            by_seed = {
                int(float(r["seed"])): bool(r["success"]) for r in rs if as_float(r.get("seed")) is not None
            }
            succ = as_float(m.get("successes"))
            trials = as_float(m.get("trials"))
            if succ is None and rs:
                succ, trials = float(sum(1 for r in rs if r["success"])), float(len(rs))
            child = o.children.get(f"eval@{cname}")
            src = StageOutput(
                name=f"eval@{cname}", folder=o.folder / cname, url=child or o.url, run_id=o.run_id
            )
            found[cname] = Condition(
                name=cname,
                successes=None if succ is None else int(succ),
                trials=None if trials is None else int(trials),
                by_seed=by_seed,
                src=src,
                reported_rate=as_float(m.get("success_rate")),
                achieved_rate_hz=as_float(lookup(m, "achieved_rate_hz_mean", "achieved_rate_hz")),
                overruns=as_float(m.get("overruns")),
            )
    return {k: found[k] for k in sorted(found, key=_condition_rank)}


def _condition_rank(name: str) -> tuple[int, int, str]:
    """PyTorch references first, then engines fp32 → fp16 → int8, other policies (diffusion) last."""
    prec = next((i for i, p in enumerate(PRECISIONS) if name.endswith(p)), len(PRECISIONS))
    group = 2 if "diffusion" in name else (0 if "torch" in name else 1)
    return group, prec, name


def mcnemar_vs(ref: Condition, cand: Condition) -> tuple[int, int, int, float] | None:
    """(pairs, b, c, p) of the exact McNemar test on the seeds both conditions ran; None unpaired."""
    common = sorted(set(ref.by_seed) & set(cand.by_seed))
    if not common:
        return None
    table = paired_table([ref.by_seed[s] for s in common], [cand.by_seed[s] for s in common])
    b, c = table["only_a"], table["only_b"]
    return len(common), b, c, mcnemar_exact(b, c)


def trials_table(outs: PipelineOutputs, cfg: ReportConfig) -> Table:
    """Closed-loop trial results: success with Wilson intervals and the paired McNemar test."""
    conds = conditions(outs)
    t = Table(
        "trials",
        "Closed-loop trial results",
        [
            "condition",
            "trials",
            "successes",
            "success rate",
            f"Wilson {100 * (1 - cfg.alpha):g} %",
            f"McNemar vs {cfg.reference_condition} (b / c, p)",
            "achieved rate (Hz)",
            "seed",
        ],
    )
    if not conds:
        t.missing.append("eval")
    ref = conds.get(cfg.reference_condition)
    for name, c in conds.items():
        if c.trials:
            lo, hi = wilson_interval(c.successes or 0, c.trials, two_sided_z(cfg.alpha))
            wil = cell(f"[{100 * lo:.0f} %, {100 * hi:.0f} %]", "{}", c.src)
        else:
            wil = Cell(EMPTY)
        test = Cell(EMPTY)
        if ref is not None and c is not ref:
            m = mcnemar_vs(ref, c)
            test = (
                cell(f"{m[1]} / {m[2]}, p = {m[3]:.3g} ({m[0]} pairs)", "{}", c.src)
                if m
                else Cell("unpaired")
            )
        elif c is ref:
            test = Cell("reference")
        s = _seed_trials(name, cfg.reference_condition)
        t.add(
            name,
            num(c.trials, "{:.0f}", c.src),
            num(c.successes, "{:.0f}", c.src),
            num(None if c.rate is None else 100 * c.rate, "{:.0f} %", c.src),
            wil,
            test,
            num(c.achieved_rate_hz, "{:.3g}", c.src),
            s,
        )
    t.notes.append(
        "Conditions interleaved by a seeded schedule over the same initial states (paired design). "
        "Wilson score interval; McNemar exact two-sided test on the discordant pairs "
        "(b: reference succeeded, candidate failed; c: the reverse)."
    )
    t.notes.append(
        "Seed: physical SO-101 trials (beanbag in the zone, both grippers released), no intervals."
    )
    return t


def _seed_trials(condition: str, reference: str) -> str:
    """The seed's trial count beside the comparable condition: ACT's reference, Diffusion Policy."""
    if "diffusion" in condition:
        s = seed.TRIALS["diffusion"]
    elif condition == reference or ("act" in condition and "torch" in condition):
        s = seed.TRIALS["act"]
    else:
        return EMPTY
    return f"{s['successes']}/{s['trials']} at {s['budget_steps'] // 1000}k steps"


# ---- inference performance -----------------------------------------------------------------------------


@dataclass
class BenchRow:
    """One candidate of a benchmark@<precision> run: its ``benchmark.json`` result, or the headline
    metrics of an older benchmark that wrote no benchmark.json."""

    name: str
    src: StageOutput
    summary: Mapping[str, Any]
    backend: str = ""
    size_mb: float | None = None
    # Speed-up over the eager baseline of the same run ({mean, lo, hi …} or a number).
    speedup: Any = None
    # The mean latency with its 95 % interval over repeats when measured, else the pooled mean.
    mean_stat: Any = None
    peak_rss_mb: Any = None

    @classmethod
    def of(cls, name: str, src: StageOutput, r: CandidateResult) -> BenchRow:
        m95 = r.mean_ms_95
        size = as_float(r.file_size_bytes)
        return cls(
            name,
            src,
            r.summary,
            r.backend,
            size_mb=size / 2**20 if size is not None else None,
            speedup=r.speedup_vs_eager,
            mean_stat=m95
            if m95 is not None and as_float(m95.get("mean")) is not None
            else r.summary.get("mean_ms"),
            peak_rss_mb=r.peak_rss_mb,
        )

    @classmethod
    def of_headline(cls, name: str, src: StageOutput, head: Mapping[str, Any]) -> BenchRow:
        return cls(
            name,
            src,
            head,
            size_mb=as_float(head.get("file_size_mb")),
            speedup=head.get("speedup_vs_eager"),
            mean_stat=head.get("mean_ms"),
        )


def bench_rows(outs: PipelineOutputs) -> tuple[dict[str, BenchRow], dict[str, BenchRow]]:
    """(engine rows by precision, PyTorch eager rows by the precision whose run measured them)."""
    engines: dict[str, BenchRow] = {}
    eager: dict[str, BenchRow] = {}
    for item, o in outs.items("benchmark").items():
        rep = benchmark_result(o)
        if rep is not None:
            for name, r in rep.results.items():
                if name == rep.baseline or r.is_eager:
                    eager[item] = BenchRow.of("PyTorch eager fp32", o, r)
                else:
                    engines[item] = BenchRow.of(name, o, r)
        else:  # an older benchmark without benchmark.json: the headline metrics only
            m = metric_root(o)
            if isinstance(m.get("engine"), Mapping):
                engines[item] = BenchRow.of_headline(item, o, m["engine"])
            if isinstance(m.get("eager"), Mapping):
                eager[item] = BenchRow.of_headline("PyTorch eager fp32", o, m["eager"])
    return {k: engines[k] for k in _order(list(engines))}, eager


def inference_table(outs: PipelineOutputs) -> Table:
    """PyTorch eager and FP32/FP16/INT8 engines: timed calls, mean/p95/max latency, throughput,
    speed-ups, latency reduction, file size and size reduction — the seed's layout plus memory."""
    engines, eager = bench_rows(outs)
    t = Table(
        "inference",
        "Inference performance",
        [
            "engine",
            "timed calls",
            "mean (ms)",
            "p95 (ms)",
            "max (ms)",
            "throughput (/s)",
            "speedup vs eager",
            "speedup vs fp32",
            "latency reduction vs fp32",
            "file size (MB)",
            "size reduction vs fp32",
            "peak RSS (MB)",
            "seed speedup vs eager",
        ],
    )
    if not engines:
        t.missing.append("benchmark")
    t.missing += [f"benchmark@{p}" for p in PRECISIONS if engines and p not in engines]
    base = eager.get("fp32") or next(iter(eager.values()), None)
    if base is not None:
        s = base.summary
        t.add(
            base.name,
            num(s.get("n"), "{:.0f}", base.src),
            spread_cell(base.mean_stat, base.src),
            num(s.get("p95_ms"), "{:.3g}", base.src),
            num(s.get("max_ms"), "{:.3g}", base.src),
            num(s.get("throughput_per_s"), "{:.3g}", base.src),
            Cell("1.00×"),
            EMPTY,
            EMPTY,
            num(base.size_mb, "{:.1f}", base.src),
            EMPTY,
            num(base.peak_rss_mb, "{:.0f}", base.src),
            "1×",
        )
    ref = engines.get("fp32")
    for prec, r in engines.items():
        s = r.summary
        mean = as_float(s.get("mean_ms"))
        sp = as_float(r.speedup)
        sp_ref = as_float(ref.speedup) if ref else None
        # Against fp32: ratio of the two speed-ups over their own run's eager baseline (cancels the
        # machine-load drift between the two runs); the plain ratio of means when no baseline ran.
        if sp is not None and sp_ref:
            vs32 = sp / sp_ref
        else:
            ref_mean = as_float(ref.summary.get("mean_ms")) if ref else None
            vs32 = ref_mean / mean if ref_mean and mean else None
        size, ref_size = r.size_mb, ref.size_mb if ref else None
        t.add(
            f"{r.backend} {prec}".strip(),
            num(s.get("n"), "{:.0f}", r.src),
            spread_cell(r.mean_stat, r.src),
            num(s.get("p95_ms"), "{:.3g}", r.src),
            num(s.get("max_ms"), "{:.3g}", r.src),
            num(s.get("throughput_per_s"), "{:.3g}", r.src),
            spread_cell(r.speedup, r.src, "{:.2f}×"),
            num(vs32, "{:.2f}×", r.src),
            num(100 * (1 - 1 / vs32) if vs32 else None, "{:.0f} %", r.src),
            num(size, "{:.1f}", r.src),
            num(100 * (1 - size / ref_size) if size and ref_size else None, "{:.0f} %", r.src),
            num(r.peak_rss_mb, "{:.0f}", r.src),
            f"{seed.SPEEDUP_VS_EAGER[prec]:g}×" if prec in seed.SPEEDUP_VS_EAGER else EMPTY,
        )
    first = next(iter(outs.items("benchmark").values()), None)
    first_rep = benchmark_result(first)
    proto = first_rep.protocol if first_rep is not None else None
    if proto:
        t.notes.append(
            f"Protocol: {proto.get('warmup_iters')} warm-up calls, ≥ {proto.get('min_duration_s')} s and "
            f"≥ {proto.get('min_iters')} calls per repeat, {proto.get('repeats')} interleaved repeats, "
            f"{proto.get('threads')} threads, one process per candidate, byte-identical golden inputs."
        )
    t.notes.append(
        "Mean ± the 95 % interval of the per-repeat means. Speed-up vs eager = eager median / engine median "
        "per repeat, paired with the PyTorch eager FP32 baseline measured in the same run, [95 % interval over "
        "the paired repeats]. "
        "Speed-up vs fp32 = the ratio of the two engines' speed-ups over their own runs' baselines, which "
        "cancels load drift between runs; eager → fp32 is the compilation effect, fp32 → fp16/int8 the "
        "precision effect."
    )
    t.notes.append("Seed: TensorRT on the Jetson; only its speed-up ratios are comparable across machines.")
    return t


# ---- layer-level INT8 outcome --------------------------------------------------------------------------


_COMPONENT_SEED = {
    "vision_backbone": seed.LAYERS["backbone"],
    "transformer_encoder": "—",
    "transformer_decoder": "—",
}


def layers_table(outs: PipelineOutputs) -> tuple[Table, str | None]:
    """Per-component layer precisions of the int8 engine (``layers.json``, edgeflow.engines.layers),
    as built (the Q/DQ graph) and as run (the kernels ORT executes after optimization), and the
    "transformer layers running INT8: X of Y" headline."""
    engines = outs.items("build-engine")
    o = next((engines[k] for k in engines if k == "int8" or k.endswith("int8")), None)
    t = Table(
        "layers",
        "Layer-level INT8 outcome",
        [
            "component",
            "layers (graph)",
            "INT8 (graph)",
            "INT8 (as run)",
            "FP16",
            "BF16",
            "FP32",
            "share INT8 (as run)",
            "seed",
        ],
    )
    if o is None or "layers.json" not in o.json:
        t.missing.append("build-engine@int8")
        return t, None
    rep = o.json["layers.json"]
    openvino = rep.get("source") == "openvino-runtime-graph"
    # OpenVINO: the compiled graph is the only graph; its matrix layers are the seed's "layers".
    graph = rep.get("matrix", {}) if openvino else rep.get("graph", {})
    run = rep.get("matrix") if openvino else rep.get("runtime")
    final = run or graph
    comps = graph.get("components", {})
    order = ("vision_backbone", "transformer_encoder", "transformer_decoder", "heads", "denoiser", "other")
    for name, c in sorted(comps.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order)):
        r = (run or {}).get("components", {}).get(name, {})
        # Share of the layers that run INT8, counted in the graph that runs (ORT's fusions merge layers).
        q, n = (r.get("int8"), r.get("layers")) if run else (c.get("int8"), c.get("layers"))
        share = 100 * q / n if q is not None and n else None
        t.add(
            name,
            num(c.get("layers"), "{:.0f}", o),
            num(c.get("int8"), "{:.0f}", o),
            num(r.get("int8") if run else None, "{:.0f}", o),
            num(c.get("fp16"), "{:.0f}", o),
            num(c.get("bf16", 0), "{:.0f}", o),
            num(c.get("fp32"), "{:.0f}", o),
            num(share, "{:.0f} %", o),
            _COMPONENT_SEED.get(name, EMPTY),
        )
    tf_q, tf_n = final.get("transformer_int8_layers"), final.get("transformer_layers")
    sentence = f"transformer layers running INT8: {tf_q} of {tf_n}" if tf_n is not None else None
    if sentence:
        t.add(
            "all transformer layers",
            num(graph.get("transformer_layers"), "{:.0f}", o),
            num(graph.get("transformer_int8_layers"), "{:.0f}", o),
            num(run.get("transformer_int8_layers") if run else None, "{:.0f}", o),
            num(final.get("transformer_fp16_layers"), "{:.0f}", o),
            num(final.get("transformer_bf16_layers", 0), "{:.0f}", o),
            Cell(EMPTY),
            num(100 * tf_q / tf_n if tf_n else None, "{:.0f} %", o),
            f"{seed.LAYERS['transformer_int8']} of {seed.LAYERS['transformer_total']}",
        )
        t.notes.append(
            f"This run: {final.get('headline', sentence)}. Seed: {seed.LAYERS['transformer_int8']} of "
            f"{seed.LAYERS['transformer_total']} transformer layers accepted INT8; ResNet18 backbone quantized."
        )
    if openvino:
        rev = rep.get("int8_reverted") or {}
        t.notes.append(
            "Source: OpenVINO's compiled runtime graph (CompiledModel.get_runtime_model()): each matrix "
            "layer (Convolution, FullyConnected, MatMul) with the precision it executes in and its kernel "
            f"({', '.join(f'{p}: {k}' for p, k in sorted(rep.get('kernels', {}).items()))})."
        )
        if rev:
            by = (
                ", ".join(f"{c} {n}" for c, n in sorted(rev.get("reverted_by_component", {}).items()))
                or "none"
            )
            kept = [b for b, v in (rev.get("blocks") or {}).items() if v.get("kept_int8")]
            t.notes.append(
                f"INT8 accuracy control ({rev.get('accuracy_control')}): {len(rev.get('reverted_layers', []))} "
                f"matrix layers reverted to float ({by}); blocks kept in INT8: {', '.join(kept) or 'none'}; "
                f"validation worst dimension {as_float(rev.get('validation_worst_dim_pct')) or 0:.2f} % of range."
            )
        return t, sentence
    t.notes.append(
        "Share INT8 counts the graph that runs (ORT's fusions merge layers, so its totals are smaller). "
        f"Source: {rep.get('source', '?')}. Graph: a compute node is INT8 when its activation inputs come "
        "from DequantizeLinear; as run: only integer kernels (QLinear*, MatMulInteger, QGemm …) in the "
        "graph ONNX Runtime executes after its optimizations"
        + (
            f" ({rep['runtime_qdq_nodes_left']} Q/DQ nodes left over)."
            if "runtime_qdq_nodes_left" in rep
            else "."
        )
    )
    return t, sentence


# ---- action-output deviation ---------------------------------------------------------------------------


def fidelity_rows(outs: PipelineOutputs) -> dict[str, tuple[StageOutput, FidelityResult]]:
    """precision → (output, deviation report) for every fidelity output."""
    rows = {name: (o, fidelity_result(o)) for name, o in outs.items("fidelity").items()}
    return {k: rows[k] for k in _order(list(rows))}


def fidelity_table(outs: PipelineOutputs, cfg: ReportConfig) -> Table:
    """Action-output deviation against FP32 per precision (the seed's protocol)."""
    t = Table(
        "fidelity",
        "Action-output deviation vs FP32",
        [
            "engine",
            "frames",
            "max abs diff",
            "mean abs diff",
            "avg dim max (% range)",
            "avg dim mean (% range)",
            "worst dim",
            "worst dim max (% range)",
            f"within {cfg.max_dim_deviation_pct:g} %",
            "seed",
        ],
    )
    rows = fidelity_rows(outs)
    if not rows:
        t.missing.append("fidelity")
    for name, (o, r) in rows.items():
        worst = as_float(r.worst_dim_max_pct)
        t.add(
            name,
            num(r.frames, "{:.0f}", o),
            num(r.max_abs_diff, "{:.3g}", o),
            num(r.mean_abs_diff, "{:.3g}", o),
            num(r.avg_dim_max_pct, "{:.3g}", o),
            num(r.avg_dim_mean_pct, "{:.3g}", o),
            num(r.worst_dim, "{:.0f}", o),
            num(worst, "{:.3g}", o),
            text(None if worst is None else ("yes" if worst <= cfg.max_dim_deviation_pct else "no")),
            EMPTY,
        )
    t.notes.append(
        "Deviation per action dimension = |engine − FP32 PyTorch| / (max − min of that dimension in the "
        "dataset statistics), over every frame and chunk step of the golden held-out observations."
    )
    return t


# ---- feasibility ---------------------------------------------------------------------------------------


def feasibility_rows(
    outs: PipelineOutputs,
) -> tuple[StageOutput | None, list[Mapping[str, Any]], dict[str, Any]]:
    """(output, rows, context) of the feasibility table, from the feasibility stage or benchmark."""
    for o in [outs.get("feasibility"), *outs.items("benchmark").values()]:
        if o is None:
            continue
        for data in o.json.values():
            rows = data.get("rows") if isinstance(data, Mapping) else data
            if isinstance(rows, list) and rows and isinstance(rows[0], Mapping) and "verdict" in rows[0]:
                ctx = dict(data) if isinstance(data, Mapping) else {}
                ctx.pop("rows", None)
                return o, rows, ctx
    return None, [], {}


def feasibility_table(outs: PipelineOutputs) -> Table:
    o, rows, ctx = feasibility_rows(outs)
    t = Table(
        "feasibility",
        "Control-loop feasibility (precision × n_action_steps)",
        [
            "precision",
            "n_action_steps",
            "duty cycle",
            "missed steps",
            "worst overrun (ms)",
            "max rate (Hz)",
            "verdict",
        ],
    )
    if o is None:
        t.missing.append("feasibility")
        return t
    for r in sorted(
        rows,
        key=lambda r: (
            int(r["n_action_steps"]),
            _order(list(PRECISIONS)).index(r["precision"]) if r["precision"] in PRECISIONS else 9,
        ),
    ):
        t.add(
            text(r["precision"]),
            text(r["n_action_steps"]),
            num(r.get("duty_cycle"), "{:.3f}", o),
            num(100 * r["missed_fraction"] if "missed_fraction" in r else None, "{:.2f} %", o),
            num(r.get("worst_overrun_ms"), "{:.1f}", o),
            num(r.get("max_rate_hz"), "{:.3g}", o),
            cell(r.get("verdict"), "{}", o),
        )
    rate = as_float(lookup(ctx, "control_rate_hz"))
    te = [r["precision"] for r in rows if int(r["n_action_steps"]) == 1 and r.get("sustainable")]
    if rate:
        t.notes.append(
            f"Control rate {rate:g} Hz (period {1000 / rate:g} ms), execution: {ctx.get('execution', '?')}."
        )
    t.notes.append(
        "Temporal ensembling (n_action_steps = 1) is affordable with: "
        + (", ".join(te) if te else "no measured precision")
        + "."
    )
    t.notes.append(
        "Verdict: feasible when duty cycle ≤ 1 and the missed fraction is within bound; needs quantization "
        "when only a lower precision is; infeasible when none is."
    )
    return t


# ---- select and convergence ----------------------------------------------------------------------------


def _selected(outs: PipelineOutputs) -> tuple[StageOutput | None, Mapping[str, Any]]:
    o = outs.get("select")
    if o is None:
        return None, {}
    return o, o.json.get("selected.json") or {}


def _yn(v: Any) -> str | None:
    return None if v is None else ("yes" if bool(v) else "no")


def select_table(outs: PipelineOutputs) -> tuple[Table, str | None]:
    """The select decision (``selected.json``, edgeflow.training.select): each candidate, whether it
    qualified, its numbers and every reason."""
    o, sel = _selected(outs)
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
    chosen = sel.get("selected") or sel.get("policy")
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
            text(_yn(c.get("qualifies"))),
            cell(succ, "{}", o),
            text(_yn(c.get("loss_flattened"))),
            num(lookup(c, "memory.inference_mb"), "{:.1f}", o),
            text(_yn(c.get("fits_memory"))),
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


def convergence_table(outs: PipelineOutputs) -> Table:
    """ACT vs Diffusion Policy at their own budgets (``train.json`` of each train@<policy>, and
    select's held-out closed-loop success)."""
    trains = outs.items("train")
    so, sel = _selected(outs)
    cands = sel.get("candidates") or {}
    t = Table(
        "convergence",
        "ACT vs Diffusion Policy at their own budgets",
        [
            "policy",
            "budget (steps)",
            "steps run",
            "final loss",
            "loss flattened",
            "steps/s",
            "device",
            "parameters",
            "held-out success at budget",
            "seed",
        ],
    )
    t.missing += [f"train@{p}" for p in ("act", "diffusion") if p not in trains]
    for name in sorted(set(trains) | set(cands)):
        o = trains.get(name)
        info = (o.json.get("train.json") if o else None) or {}
        c = cands.get(name, {})
        budget = lookup(o.params if o else {}, "policy.steps")
        s = seed.TRIALS.get(name)
        succ = (
            f"{c['successes']}/{c['episodes']} ({100 * c['success_rate']:.0f} %)"
            if c.get("success_rate") is not None
            else None
        )
        t.add(
            name,
            num(budget, "{:.0f}", o),
            num(info.get("steps"), "{:.0f}", o),
            num(info.get("final_loss"), "{:.4g}", o),
            text(_yn(c.get("loss_flattened"))),
            num(info.get("steps_per_s"), "{:.3g}", o),
            text(info.get("device")),
            num(info.get("n_parameters"), "{:,.0f}", o),
            cell(succ, "{}", so),
            f"{s['successes']}/{s['trials']} at {s['budget_steps'] // 1000}k steps" if s else EMPTY,
        )
    t.notes.append(
        "Each policy trains at its own budget (the seed: ACT 100k steps, Diffusion Policy 200k). Held-out "
        "success is select's closed-loop evaluation on seeds used neither by collect nor by eval."
    )
    return t


# ---- export and engine build ----------------------------------------------------------------------------


def export_table(outs: PipelineOutputs) -> Table:
    """The exported inference graph against its checkpoint (export-onnx's metrics: VAE encoder
    excluded, sizes, parity vs PyTorch on held-out frames)."""
    o = outs.get("export-onnx")
    t = Table("export", "Exported inference graph", ["item", "this run", "seed"])
    if o is None:
        t.missing.append("export-onnx")
        return t
    m = metric_root(o)
    t.add("parameters, whole checkpoint", num(m.get("params_total"), "{:,.0f}", o), f"{seed.PARAMETERS:,}")
    t.add(
        "parameters, VAE encoder (training only, excluded)",
        num(m.get("params_vae_encoder"), "{:,.0f}", o),
        EMPTY,
    )
    t.add("parameters, inference graph", num(m.get("params_inference"), "{:,.0f}", o), EMPTY)
    t.add("checkpoint size (MB)", num(m.get("checkpoint_mb"), "{:.1f}", o), EMPTY)
    t.add("ONNX size (MB)", num(m.get("onnx_mb"), "{:.1f}", o), EMPTY)
    t.add("ONNX nodes", num(m.get("nodes"), "{:.0f}", o), EMPTY)
    t.add(
        "parity vs PyTorch: max deviation (fraction of range)",
        num(m.get("parity_max_dev_of_range"), "{:.2e}", o),
        EMPTY,
    )
    t.add("parity vs PyTorch: min cosine similarity", num(m.get("parity_cosine_min"), "{:.6f}", o), EMPTY)
    t.notes.append(
        "ORT fp32 against the PyTorch checkpoint on real held-out observations; the normalization travels "
        "in the engine manifest."
    )
    return t


def build_table(outs: PipelineOutputs) -> Table:
    """Engine builds: file size, build time and the build's memory peak (build-engine's metrics) —
    the seed found building, not inference, to be the device's largest memory event."""
    engines = outs.items("build-engine")
    t = Table(
        "build",
        "Engine builds",
        [
            "engine",
            "model (MB)",
            "build time (s)",
            "build peak RSS (MB)",
            "min available memory (MB)",
            "peak swap (MB)",
            "layers INT8 / total",
        ],
    )
    if not engines:
        t.missing.append("build-engine")
    for name in _order(list(engines)):
        o = engines[name]
        m = metric_root(o)
        backend = lookup(o.json.get("engine.json"), "backend") or ""
        layers = (
            f"{m['int8_layers']:.0f} / {m['layers_total']:.0f}"
            if as_float(m.get("int8_layers")) is not None and as_float(m.get("layers_total")) is not None
            else None
        )
        t.add(
            f"{backend} {name}".strip(),
            num(m.get("model_mb"), "{:.1f}", o),
            num(m.get("build_s"), "{:.1f}", o),
            num(m.get("peak_rss_mb"), "{:.0f}", o),
            num(m.get("min_available_mb"), "{:.0f}", o),
            num(m.get("peak_swap_used_mb"), "{:.0f}", o),
            cell(layers, "{}", o),
        )
    t.notes.append(
        f"Seed: engine building on the 8 GB Jetson swapped {seed.BUILD_SWAP_GB:g} GB — a larger memory "
        "event than inference."
    )
    return t
