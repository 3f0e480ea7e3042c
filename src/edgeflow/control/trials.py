"""The ``eval`` stage: closed-loop trials of every condition, interleaved, paired, with intervals.

Conditions (``eval.conditions``) are policies: the PyTorch reference (a LeRobot checkpoint), each
engine (``artifacts/build-engine/<precision>``), Diffusion Policy — anything
:func:`edgeflow.control.policies.load_policy` opens. Every trial runs on the fixed-rate control
loop (:class:`~edgeflow.control.loop.ControlLoop`, ``control`` section: the same rate, ensembling,
late-chunk policy and safety filter as ``edgeflow deploy``), in the simulator, on simulated time by
default (``eval.clock: sim``: the world advances one period per tick and each chunk lands after
``eval.latency``'s latency) or in real time (``eval.clock: wall``).

Design:

- **Paired**: trial ``i`` of every condition starts from the same initial state
  (seed ``eval.first_seed + i``), so conditions can be compared trial by trial (exact McNemar test
  on the discordant pairs) instead of only by their marginal rates.
- **Interleaved**: the trials run in randomized blocks (:func:`~edgeflow.control.stats.interleaved_schedule`,
  seeded by ``eval.schedule_seed``): block ``i`` is trial ``i`` of every condition in a random
  order, so anything that drifts during the run affects all conditions alike.
- **One stage, not a DVC matrix**: ``eval@<condition>`` as separate DVC matrix items would each
  run on its own, one after another, which rules out interleaving. So ``eval`` is one DVC stage
  that runs all conditions interleaved and writes ``artifacts/eval/<condition>/`` per condition
  (its trials, summary and videos, and one MLflow run named ``eval@<condition>``, child of the
  stage's run) plus the paired tests across them.
- **Parallel**: ``eval.workers`` simulator processes take trials from the schedule in order
  (0: one per two CPU cores). Each worker's loop keeps its own real-time rate; on a small machine
  parallel workers compete for the CPU, which shows up as overruns in the trial records.
- **Success** is the task's criterion (gym-aloha's max reward reached, ``task.success_reward``).
- **Why not** ``edgeflow.evaluation.evaluate_policy``: that harness runs the same loop in lockstep
  (a simulated clock: the world waits for every inference, no safety filter), which is the right
  tool for checkpoint selection but cannot show what a late chunk does to a real-time loop; here
  the trials run the loop in real time with the deployment's filter. The Wilson interval and the
  McNemar test are the harness's own (``edgeflow.core.stats``).

Outputs (``artifacts/eval/``): ``trials.jsonl`` / ``trials.csv`` (one row per trial, in run
order: condition, trial, seed, success, steps, stop reason, overruns, worst lateness, achieved
rate, inference times), ``summary.json`` (per condition: success rate, Wilson 95 % interval; the
paired tests), ``table.md``, ``<condition>/{trials.jsonl,summary.json,videos/*.mp4}``, ``metrics.json``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import os
import re
import time
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from typing import Any

from edgeflow.control.config import (
    Aggregate,
    ControlConfig,
    EvalClock,
    LatencyConfig,
    check_rates,
    check_temporal_ensemble_coeff,
)
from edgeflow.control.failures import FAILURE_MODES, classify_trial, failure_counts
from edgeflow.control.results import SUMMARY_JSON, TRIALS_CSV, ConditionSummary, EvalSummary, LoopSetting
from edgeflow.control.stats import interleaved_schedule
from edgeflow.core.config import require_positive
from edgeflow.core.errors import ConfigError, EdgeflowError
from edgeflow.core.sections import BaseConfig, DeviceConfig, PathsConfig, TaskConfig
from edgeflow.core.stats import mcnemar_exact, paired_table, wilson_interval
from edgeflow.core.video import write_video
from edgeflow.sim.config import RenderConfig

log = logging.getLogger(__name__)

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass(frozen=True)
class ConditionConfig:
    """One policy under test, optionally at its own deploy-time chunking (a precision × n_action_steps grid)."""

    # Engine folder, LeRobot checkpoint folder (pretrained_model) or .onnx graph.
    policy: str
    # Trials of this condition: it runs the first `trials` initial states of the shared list.
    trials: int
    # Actions executed per chunk for this condition; null: control.n_action_steps (and its ensembling).
    n_action_steps: int | None = None
    # Temporal ensembling coefficient for this condition (needs n_action_steps=1); used only when
    # n_action_steps is set here.
    temporal_ensemble_coeff: float | None = None
    # This condition's inference latency on the simulated clock; null: eval.latency.
    latency: LatencyConfig | None = None
    # This condition's chunk prefetch (control.prefetch_threshold; 0: off); null: control's.
    prefetch_threshold: float | None = None
    # How its prefetched chunks merge with the queue (control.aggregate); null: control's.
    aggregate: Aggregate | None = None

    def __post_init__(self) -> None:
        if self.trials < 0:
            raise ValueError(f"trials must be >= 0, got {self.trials}")
        if self.n_action_steps is not None:
            require_positive(n_action_steps=self.n_action_steps)
        check_temporal_ensemble_coeff(self.temporal_ensemble_coeff)
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise ValueError(
                "temporal_ensemble_coeff needs n_action_steps: 1 in the same condition "
                f"(got n_action_steps={self.n_action_steps})"
            )

    def control(self, base: ControlConfig) -> ControlConfig:
        """The control config this condition runs with."""
        changes: dict[str, Any] = {}
        if self.n_action_steps is not None:
            changes.update(
                n_action_steps=self.n_action_steps, temporal_ensemble_coeff=self.temporal_ensemble_coeff
            )
        if self.prefetch_threshold is not None:
            changes["prefetch_threshold"] = self.prefetch_threshold
        if self.aggregate is not None:
            changes["aggregate"] = self.aggregate
        if not changes:
            return base
        try:
            return dataclasses.replace(base, **changes)
        except ValueError as exc:
            raise ConfigError(f"eval condition with policy {self.policy}: {exc}") from None


@dataclass(frozen=True)
class EvalGridConfig:
    """A grid of conditions: precision x latency x n_action_steps x prefetch (the deployability envelope).

    Each cell becomes a condition named ``grid_<precision>_<latency>_<n>[_pf<threshold %>]`` (``n``
    ``te`` for 1 with temporal ensembling), paired with every other condition on the same seeds.
    Runs on the simulated clock only (``eval.clock: sim``): a latency is a model, not this host's.
    """

    # Precision (fp32, fp16, int8, ...) -> the policy that runs it (engine folder or checkpoint).
    policies: dict[str, str] = field(default_factory=dict)
    # Fixed latencies in ms, each a column of the envelope (model=fixed).
    latency_ms: list[float] = field(default_factory=list)
    # Also each precision at the paper's Jetson Orin Nano latency (model=paper).
    paper: bool = False
    # Also each precision at this host's measured compute time (model=measured).
    measured: bool = False
    # Deploy-time n_action_steps of the grid; 1 runs with temporal ensembling.
    n_action_steps: list[int] = field(default_factory=lambda: [1, 10, 25, 50, 100])
    # Temporal ensembling coefficient of the n_action_steps=1 cells.
    temporal_ensemble_coeff: float = 0.01
    # Prefetch thresholds of the grid (0: off; LeRobot's chunk_size_threshold otherwise).
    prefetch_thresholds: list[float] = field(default_factory=lambda: [0.0])
    # Paired trials per cell (0: the grid is off).
    trials: int = 0

    def __post_init__(self) -> None:
        if self.trials < 0:
            raise ValueError(f"grid.trials must be >= 0, got {self.trials}")
        for n in self.n_action_steps:
            require_positive(n_action_steps=n)
        for ms in self.latency_ms:
            if not 0 <= ms <= 60_000:
                raise ValueError(f"grid.latency_ms must be in [0, 60000], got {ms}")
        for t in self.prefetch_thresholds:
            if not 0 <= t < 1:
                raise ValueError(f"grid.prefetch_thresholds must be in [0, 1), got {t}")
        check_temporal_ensemble_coeff(self.temporal_ensemble_coeff)
        for prec in self.policies:
            if not _NAME.match(prec):
                raise ValueError(f"grid.policies key '{prec}' must be lower_snake_case (a precision name)")

    def conditions(self) -> dict[str, ConditionConfig]:
        """The grid's cells as conditions (none when ``trials`` is 0)."""
        if not self.trials:
            return {}
        latencies: list[tuple[str, LatencyConfig | None]] = [
            (f"l{ms:g}".replace(".", "p"), LatencyConfig(model="fixed", fixed_ms=float(ms)))
            for ms in self.latency_ms
        ]
        if self.paper:
            latencies.append(("paper", None))
        if self.measured:
            latencies.append(("measured", LatencyConfig(model="measured")))
        out: dict[str, ConditionConfig] = {}
        for prec, policy in self.policies.items():
            for lat_name, lat in latencies:
                latency = LatencyConfig(model="paper", precision=prec) if lat is None else lat
                for n in self.n_action_steps:
                    for thr in self.prefetch_thresholds:
                        te = n == 1
                        if te and thr:  # ensembling infers every tick: prefetch does not apply
                            continue
                        name = f"grid_{prec}_{lat_name}_{'te' if te else n}" + (
                            f"_pf{round(thr * 100)}" if thr else ""
                        )
                        out[name] = ConditionConfig(
                            policy=policy,
                            trials=self.trials,
                            n_action_steps=n,
                            temporal_ensemble_coeff=self.temporal_ensemble_coeff if te else None,
                            latency=latency,
                            prefetch_threshold=thr,
                        )
        return out


@dataclass(frozen=True)
class EvalConfig:
    """Closed-loop trials (the ``eval`` section)."""

    # Condition name → policy and trial count; trial i of every condition starts from the same state.
    conditions: dict[str, ConditionConfig]
    # Initial-state seed of trial 0 (trial i: first_seed + i; gym-aloha's object pose sampler).
    first_seed: int = 100_000
    # Seed of the interleaving schedule (randomized blocks).
    schedule_seed: int = 0
    # Commands per trial; null: the task's episode length at its record rate.
    max_steps: int | None = None
    # sim: simulated time is the master clock (the world advances one control period per tick, each
    # inference lands after eval.latency; deterministic, as fast as the compute allows); wall: real
    # time, the deployment's loop (a late tick costs the world the frames that passed).
    clock: EvalClock = "sim"
    # Inference latency on the simulated clock (clock=sim), unless a condition sets its own.
    latency: LatencyConfig = field(default_factory=LatencyConfig)
    # A precision x latency x n_action_steps x prefetch grid added to the conditions (clock=sim).
    grid: EvalGridConfig = field(default_factory=EvalGridConfig)
    # Simulator worker processes running trials in parallel (0: one per two CPU cores).
    workers: int = 0
    # Trials per condition saved as video (the first ones of the schedule).
    videos_per_condition: int = 1
    # Camera the videos show (one of task.cameras).
    video_camera: str = "top"
    # Render quality; must be the one the training data was collected with.
    render: RenderConfig = field(default_factory=RenderConfig)
    # torch device of PyTorch conditions (host only).
    torch_device: str = "cpu"
    # Intra-op threads of each engine (null: the runtime's default).
    inference_threads: int | None = None
    # LeRobot as a client: after the trials, this condition's LeRobot checkpoint is also evaluated by
    # LeRobot's own eval_policy on gym-aloha's env for this many episodes from first_seed (paired
    # with the trials; edgeflow.control.lerobot_eval). 0: off. Host only (torch, lerobot).
    lerobot_client_episodes: int = 0
    # The condition whose checkpoint LeRobot evaluates (a LeRobot pretrained_model folder).
    lerobot_client_condition: str = "act_torch_fp32"

    def __post_init__(self) -> None:
        if self.lerobot_client_episodes < 0:
            raise ValueError(f"lerobot_client_episodes must be >= 0, got {self.lerobot_client_episodes}")
        if self.lerobot_client_episodes and self.lerobot_client_condition not in self.conditions:
            raise ValueError(
                f"lerobot_client_condition '{self.lerobot_client_condition}' is not a condition; "
                f"valid: {', '.join(self.conditions)}"
            )
        grid = self.grid.conditions()
        if grid:
            if self.clock != "sim":
                raise ValueError("eval.grid runs on simulated time: set eval.clock=sim or eval.grid.trials=0")
            merged = dict(self.conditions)
            for name, cell in grid.items():
                have = merged.get(name)
                if have is None:
                    merged[name] = cell
                # A copy of this config (dataclasses.replace) holds the cells already, maybe with
                # trials changed (a precision not supported here): keep those.
                elif dataclasses.replace(have, trials=cell.trials) != cell:
                    raise ValueError(f"condition '{name}' is also a grid cell; rename it")
            object.__setattr__(self, "conditions", merged)
        if not self.conditions:
            raise ValueError("conditions must name at least one policy")
        for name in self.conditions:
            if not _NAME.match(name):
                raise ValueError(
                    f"condition name '{name}' must be lower_snake_case (it names a folder and an MLflow run)"
                )
        if all(c.trials == 0 for c in self.conditions.values()):
            raise ValueError("every condition has trials=0; give at least one trial")
        if self.max_steps is not None:
            require_positive(max_steps=self.max_steps)
        if self.workers < 0 or self.videos_per_condition < 0:
            raise ValueError("workers and videos_per_condition must be >= 0")

    @property
    def trials(self) -> dict[str, int]:
        return {name: c.trials for name, c in self.conditions.items() if c.trials > 0}


@dataclass(frozen=True)
class EvalStageConfig:
    # Profile, master seed, MLflow experiment.
    base: BaseConfig
    # Where artifacts go.
    paths: PathsConfig
    # The task (simulator, cameras, episode length, success reward).
    task: TaskConfig
    # The control loop every trial runs on (shared with edgeflow deploy).
    control: ControlConfig
    # Conditions, trials, schedule, videos.
    eval: EvalConfig
    # Where device-bound work runs (local, or a Jetson over SSH): switching it reruns the stage.
    device: DeviceConfig

    def __post_init__(self) -> None:
        check_rates(self.control.rate_hz, self.task.record_fps)
        for name, c in self.eval.conditions.items():
            try:
                c.control(self.control)
            except ConfigError as exc:
                raise ValueError(f"eval.conditions.{name}: {str(exc).split(': ', 1)[-1]}") from None


@dataclass(frozen=True)
class TrialSpec:
    """One trial to run."""

    # Position in the schedule.
    order: int
    # Condition and its trial index.
    condition: str
    trial: int
    # Initial-state seed (same for trial i of every condition).
    seed: int
    # Save this trial's video here (None: no video).
    video_path: str | None = None


def condition_precision(path: str | Path) -> str:
    """The precision a condition's policy runs in: an engine folder's (engine.json), else fp32."""
    p = Path(path)
    manifest = p / "engine.json"
    if manifest.is_file():
        try:
            prec = json.loads(manifest.read_text(encoding="utf-8")).get("precision")
        except (OSError, ValueError):
            prec = None
        if isinstance(prec, str):
            return prec
    return "fp32"


def resolve_workers(workers: int) -> int:
    return workers if workers > 0 else max(1, (os.cpu_count() or 1) // 2)


def plan_trials(cfg: EvalConfig, out_dir: Path) -> list[TrialSpec]:
    """The schedule as trial specs (videos for the first trials of each condition)."""
    specs, videos = [], dict.fromkeys(cfg.trials, 0)
    for order, (cond, i) in enumerate(interleaved_schedule(cfg.trials, cfg.schedule_seed)):
        seed = cfg.first_seed + i
        video = None
        if videos[cond] < cfg.videos_per_condition:
            videos[cond] += 1
            video = str(out_dir / cond / "videos" / f"trial{i:03d}_seed{seed}.mp4")
        specs.append(TrialSpec(order=order, condition=cond, trial=i, seed=seed, video_path=video))
    return specs


class TrialRunner:
    """Runs trials in one process: one simulator, one control loop per condition (opened lazily)."""

    def __init__(self, task: TaskConfig, control: ControlConfig, cfg: EvalConfig) -> None:
        from edgeflow.control.robots.sim import SimRobot
        from edgeflow.control.safety import load_limits

        self.task, self.control, self.cfg = task, control, cfg
        self.limits = load_limits(control.safety.stats_path, control.safety, rate_hz=control.rate_hz)
        camera = cfg.video_camera if cfg.videos_per_condition else None
        self.robot = SimRobot(task, cfg.render, record_camera=camera)
        self.loops: dict[str, Any] = {}
        self.latency: dict[str, str] = {}
        self.max_steps = cfg.max_steps or task.episode_frames

    def loop(self, condition: str) -> Any:
        if condition not in self.loops:
            from edgeflow.control.loop import ControlLoop
            from edgeflow.control.policies import load_policy
            from edgeflow.control.safety import SafetyFilter

            path = self.cfg.conditions[condition].policy
            policy = load_policy(path, device=self.cfg.torch_device, threads=self.cfg.inference_threads)
            if int(policy.action_dim) != self.task.action_dim:
                raise ConfigError(
                    f"eval.conditions.{condition}: {path} acts on {policy.action_dim} joints, "
                    f"the task on {self.task.action_dim}"
                )
            cond = self.cfg.conditions[condition]
            control = cond.control(self.control)
            if self.cfg.clock == "sim":
                from edgeflow.control.latency import make_latency

                latency = make_latency(cond.latency or self.cfg.latency, condition_precision(path))
                self.latency[condition] = latency.describe()
                self.loops[condition] = ControlLoop.simulated(
                    policy, control, latency, SafetyFilter(self.limits)
                )
            else:
                self.loops[condition] = ControlLoop(policy, control, SafetyFilter(self.limits))
        return self.loops[condition]

    def run(self, spec: TrialSpec) -> dict[str, Any]:
        loop = self.loop(spec.condition)
        self.robot.recording = spec.video_path is not None
        started = time.perf_counter()
        res = loop.run_episode(self.robot, max_steps=self.max_steps, seed=spec.seed)
        if res.stop_reason == "inference_error":
            raise EdgeflowError(
                f"eval: condition {spec.condition} trial {spec.trial}: inference failed: {res.detail}"
            )
        if res.stop_reason == "interrupted":
            raise KeyboardInterrupt
        video = None
        if spec.video_path is not None and self.robot.frames:
            video = write_video(spec.video_path, self.robot.frames, fps=self.task.record_fps)
        s = res.summary()
        outcome = classify_trial(
            success=bool(res.success),
            stop_reason=s["stop_reason"],
            steps=s["steps"],
            # no fresh action existed: stalls, and the wait for the first chunk
            held_steps=s["held_steps"] + s["start_steps"],
            rewards=self.robot.rewards,
            object_z_m=self.robot.object_z_m,
        )
        ensemble = loop.cfg.ensembling
        executed = 1 if ensemble else loop.n_action_steps
        inf_p50 = s["inference_ms_p50"]
        compute = getattr(loop.worker, "compute_s", None)
        return {
            "clock": self.cfg.clock,
            "latency_model": self.latency.get(spec.condition, "wall clock"),
            "compute_ms_p50": _median([c * 1e3 for c in compute]) if compute else None,
            "start_steps": s["start_steps"],
            "missed_frames": s["missed_frames"],
            "prefetch_threshold": loop.cfg.prefetch_threshold,
            "order": spec.order,
            "condition": spec.condition,
            "trial": spec.trial,
            "seed": spec.seed,
            "success": bool(res.success),
            "steps": s["steps"],
            "stop_reason": s["stop_reason"],
            "overruns": s["overruns"],
            "worst_lateness_ms": s["worst_lateness_ms"],
            "achieved_rate_hz": s["achieved_rate_hz"],
            "inferences": s["inferences"],
            "inference_ms_p50": s["inference_ms_p50"],
            "inference_ms_max": s["inference_ms_max"],
            "late_chunks": s["late_chunks"],
            "held_steps": s["held_steps"],
            "clamped_steps": s["clamped_steps"],
            "rate_limited_steps": s["rate_limited_steps"],
            "wall_s": time.perf_counter() - started,
            "video": None if video is None else str(Path(video).relative_to(Path(video).parents[2])),
            "n_action_steps": loop.n_action_steps,
            "ensemble": ensemble,
            # Inference time over the time its chunk (or ensemble step) covers: > 1 cannot keep up.
            "duty_cycle": None if inf_p50 is None else inf_p50 / (executed * s["period_ms"]),
            "outcome": outcome.mode,
            "outcome_detail": outcome.detail,
            "max_reward": outcome.max_reward,
            "final_lift_m": outcome.final_lift_m,
        }

    def close(self) -> None:
        for loop in self.loops.values():
            loop.close()
        self.robot.close()


_WORKER: dict[str, TrialRunner] = {}


def _init_worker(task: TaskConfig, control: ControlConfig, cfg: EvalConfig, log_level: int) -> None:
    logging.basicConfig(level=log_level)
    _WORKER["runner"] = TrialRunner(task, control, cfg)


def _run_in_worker(spec: TrialSpec) -> dict[str, Any]:
    return _WORKER["runner"].run(spec)


def run_trials(
    task: TaskConfig, control: ControlConfig, cfg: EvalConfig, specs: list[TrialSpec]
) -> list[dict[str, Any]]:
    """Run ``specs`` (in schedule order) on ``eval.workers`` processes; records in schedule order."""
    from tqdm import tqdm

    from edgeflow.core.integrity import verify_artifact

    # Verified here, in the stage's own process, before any worker starts: a changed engine stops the
    # stage at once, and the stage's manifest records what the workers load (they verify it again).
    for name in sorted({s.condition for s in specs}):
        path = Path(cfg.conditions[name].policy)
        if (path / "pretrained_model" / "config.json").is_file():
            path = path / "pretrained_model"
        if path.exists():  # a missing one is reported by load_policy, naming what to give
            verify_artifact(path, what=f"policy of eval condition {name}")
    workers = min(resolve_workers(cfg.workers), len(specs))
    bar = tqdm(total=len(specs), desc="eval trials", unit="trial", disable=None)
    records: list[dict[str, Any]] = []
    try:
        if workers <= 1:
            runner = TrialRunner(task, control, cfg)
            try:
                for spec in specs:
                    records.append(runner.run(spec))
                    bar.update()
            finally:
                runner.close()
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            ctx = mp.get_context("spawn")  # MuJoCo's GL context and ORT's threads do not survive fork
            with ProcessPoolExecutor(
                workers,
                mp_context=ctx,
                initializer=_init_worker,
                initargs=(task, control, cfg, logging.getLogger().level),
            ) as pool:
                for rec in pool.map(_run_in_worker, specs):
                    records.append(rec)
                    bar.update()
    finally:
        bar.close()
    return sorted(records, key=lambda r: r["order"])


def _median(xs: list[float]) -> float | None:
    return sorted(xs)[len(xs) // 2] if xs else None


def summarize(records: list[dict[str, Any]], cfg: EvalConfig) -> EvalSummary:
    """Per condition: success rate with Wilson 95 % interval and loop timing; paired McNemar tests."""
    by_cond: dict[str, list[dict[str, Any]]] = {c: [] for c in cfg.trials}
    for r in records:
        by_cond[r["condition"]].append(r)
    conditions = {}
    for cond, rs in by_cond.items():
        rs = sorted(rs, key=lambda r: r["trial"])
        n, k = len(rs), sum(r["success"] for r in rs)
        lo, hi = wilson_interval(k, n)
        p50 = [r["inference_ms_p50"] for r in rs if r["inference_ms_p50"] is not None]
        seeds = [r["seed"] for r in rs]
        conditions[cond] = ConditionSummary(
            policy=cfg.conditions[cond].policy,
            trials=n,
            successes=k,
            success_rate=k / n if n else 0.0,
            ci95_low=lo,
            ci95_high=hi,
            achieved_rate_hz_mean=sum(r["achieved_rate_hz"] for r in rs) / n if n else 0.0,
            overruns=sum(r["overruns"] for r in rs),
            held_steps=sum(r["held_steps"] for r in rs),
            n_action_steps=rs[0]["n_action_steps"] if rs else None,
            ensemble=rs[0]["ensemble"] if rs else None,
            duty_cycle_p50=_median([r["duty_cycle"] for r in rs if r["duty_cycle"] is not None]),
            outcomes=failure_counts([r["outcome"] for r in rs]),
            extra={
                "seeds": seeds,
                "trials_with_overruns": sum(1 for r in rs if r["overruns"]),
                "worst_lateness_ms": max(r["worst_lateness_ms"] for r in rs),
                "achieved_rate_hz_min": min(r["achieved_rate_hz"] for r in rs),
                "inference_ms_p50": sorted(p50)[len(p50) // 2] if p50 else None,
                "inference_ms_max": max((r["inference_ms_max"] or 0.0) for r in rs),
                "late_chunks": sum(r["late_chunks"] for r in rs),
                "steps_mean": sum(r["steps"] for r in rs) / n if n else 0.0,
                "clock": rs[0].get("clock") if rs else None,
                "latency_model": rs[0].get("latency_model") if rs else None,
                "prefetch_threshold": rs[0].get("prefetch_threshold") if rs else None,
                "start_steps": sum(r.get("start_steps", 0) for r in rs),
                "missed_frames": sum(r.get("missed_frames", 0) for r in rs),
                "wall_s_per_trial": sum(r["wall_s"] for r in rs) / n if n else None,
            },
        )
    paired = []
    for a, b in combinations(list(by_cond), 2):
        m = min(len(by_cond[a]), len(by_cond[b]))
        sa = [r["success"] for r in sorted(by_cond[a], key=lambda r: r["trial"])[:m]]
        sb = [r["success"] for r in sorted(by_cond[b], key=lambda r: r["trial"])[:m]]
        table = paired_table(sa, sb)
        paired.append({"a": a, "b": b, **table, "p_value": mcnemar_exact(table["only_a"], table["only_b"])})
    return EvalSummary(conditions=conditions, paired_mcnemar=paired)


_CSV_COLUMNS = (
    "order",
    "condition",
    "trial",
    "seed",
    "success",
    "steps",
    "stop_reason",
    "overruns",
    "worst_lateness_ms",
    "achieved_rate_hz",
    "inferences",
    "inference_ms_p50",
    "inference_ms_max",
    "late_chunks",
    "held_steps",
    "clamped_steps",
    "rate_limited_steps",
    "wall_s",
    "video",
    "n_action_steps",
    "ensemble",
    "duty_cycle",
    "outcome",
    "max_reward",
    "final_lift_m",
    "clock",
    "latency_model",
    "compute_ms_p50",
    "start_steps",
    "missed_frames",
    "prefetch_threshold",
)


def trial_table_md(result: EvalSummary, control: ControlConfig) -> str:
    """The per-condition table with intervals and the paired tests, as Markdown."""
    summary = result.to_json()
    mode = (
        f"temporal ensembling (coeff {control.temporal_ensemble_coeff})"
        if control.ensembling
        else f"n_action_steps={control.n_action_steps or 'chunk'}"
    )
    lines = [
        f"Closed-loop trials at {control.rate_hz:g} Hz, {mode} unless a condition says otherwise, "
        f"on_late={control.on_late}.",
        "",
        "| condition | chunking | trials | successes | success rate | Wilson 95 % CI | duty cycle | overruns | held | achieved Hz (min) | inference ms p50 |",
        "| --- | --- | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for cond, s in summary["conditions"].items():
        inf = "–" if s["inference_ms_p50"] is None else f"{s['inference_ms_p50']:.1f}"
        duty = "–" if s.get("duty_cycle_p50") is None else f"{s['duty_cycle_p50']:.2f}"
        chunking = "ensemble (1)" if s.get("ensemble") else f"{s.get('n_action_steps')}"
        lines.append(
            f"| {cond} | {chunking} | {s['trials']} | {s['successes']} | {s['success_rate']:.2f} | "
            f"[{s['ci95_low']:.2f}, {s['ci95_high']:.2f}] | {duty} | {s['overruns']} | {s.get('held_steps', 0)} | "
            f"{s['achieved_rate_hz_mean']:.2f} ({s['achieved_rate_hz_min']:.2f}) | {inf} |"
        )
    lines += [
        "",
        "Outcome of every trial, from the simulator's privileged state (edgeflow.control.failures):",
        "",
        "| condition | " + " | ".join(FAILURE_MODES) + " |",
        "| --- | " + " | ".join("---:" for _ in FAILURE_MODES) + " |",
    ]
    for cond, s in summary["conditions"].items():
        counts = s.get("outcomes", {})
        lines.append(f"| {cond} | " + " | ".join(str(counts.get(m, 0)) for m in FAILURE_MODES) + " |")
    lines += [
        "",
        "Paired exact McNemar tests (same initial states):",
        "",
        "| a | b | pairs | only a | only b | p |",
        "| --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for p in summary["paired_mcnemar"]:
        lines.append(
            f"| {p['a']} | {p['b']} | {p['pairs']} | {p['only_a']} | {p['only_b']} | {p['p_value']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def write_outputs(
    out_dir: Path, records: list[dict[str, Any]], summary: EvalSummary, control: ControlConfig
) -> None:
    from edgeflow.core.artifacts import write_json

    with open(out_dir / "trials.jsonl", "w", encoding="utf-8") as f:
        for r in records:
            f.write(json.dumps(r, sort_keys=True) + "\n")
    with open(out_dir / TRIALS_CSV, "w", encoding="utf-8", newline="") as f:
        w = csv.DictWriter(f, fieldnames=_CSV_COLUMNS)
        w.writeheader()
        for r in records:
            w.writerow({k: r.get(k) for k in _CSV_COLUMNS})
    for cond, s in summary.conditions.items():
        d = out_dir / cond
        d.mkdir(parents=True, exist_ok=True)
        with open(d / "trials.jsonl", "w", encoding="utf-8") as f:
            for r in records:
                if r["condition"] == cond:
                    f.write(json.dumps(r, sort_keys=True) + "\n")
        write_json(d / SUMMARY_JSON, s.to_json())
    write_json(out_dir / SUMMARY_JSON, summary.to_json())
    (out_dir / "table.md").write_text(trial_table_md(summary, control), encoding="utf-8")


def _condition_metrics(cond: ConditionSummary) -> dict[str, float]:
    s = cond.to_json()
    keys = (
        "trials",
        "successes",
        "success_rate",
        "ci95_low",
        "ci95_high",
        "overruns",
        "trials_with_overruns",
        "worst_lateness_ms",
        "achieved_rate_hz_mean",
        "achieved_rate_hz_min",
        "inference_ms_p50",
        "late_chunks",
        "duty_cycle_p50",
    )
    out = {k: s[k] for k in keys if s.get(k) is not None}
    out.update({f"outcome_{m}": n for m, n in s.get("outcomes", {}).items()})
    return out


def log_condition_runs(
    cfg: EvalStageConfig, parent_run_id: str | None, out_dir: Path, summary: EvalSummary
) -> None:
    """One MLflow run per condition (``eval@<condition>``, child of the stage's run)."""
    if parent_run_id is None:
        return
    from mlflow import MlflowClient
    from mlflow.entities import Metric, Param

    from edgeflow.tracking import default_tracking_uri, git_commit

    client = MlflowClient(default_tracking_uri())
    exp = client.get_experiment_by_name(cfg.base.experiment)
    now_ms = int(time.time() * 1000)
    for cond, s in summary.conditions.items():
        run = client.create_run(
            exp.experiment_id,
            run_name=f"eval@{cond}",
            tags={
                "stage": "eval",
                "stage_item": f"eval@{cond}",
                "condition": cond,
                "mlflow.parentRunId": parent_run_id,
                "git_commit": git_commit(),
                "policy": s.policy,
            },
        )
        rid = run.info.run_id
        metrics = [Metric(f"eval.{k}", float(v), now_ms, 0) for k, v in _condition_metrics(s).items()]
        params = [
            Param("policy", s.policy),
            Param("trials", str(s.trials)),
            Param("rate_hz", str(cfg.control.rate_hz)),
            Param("n_action_steps", str(cfg.eval.conditions[cond].control(cfg.control).n_action_steps)),
            Param(
                "temporal_ensemble_coeff",
                str(cfg.eval.conditions[cond].control(cfg.control).temporal_ensemble_coeff),
            ),
        ]
        client.log_batch(rid, metrics=metrics, params=params)
        client.log_artifact(rid, str(out_dir / cond / SUMMARY_JSON))
        for video in sorted((out_dir / cond / "videos").glob("*.mp4")):
            client.log_artifact(rid, str(video), artifact_path="videos")
        client.set_terminated(rid)


def skip_unsupported(cfg: EvalStageConfig) -> tuple[EvalStageConfig, dict[str, Any]]:
    """``cfg`` without the conditions whose engine folder records a precision this machine cannot run
    (build-engine's ``unsupported.json``), and those records by condition (the summary's
    ``not_supported``: the report shows them as "not supported on this CPU" rows)."""
    from edgeflow.engines.manifest import ENGINE_MANIFEST, read_unsupported

    skipped: dict[str, Any] = {}
    conditions = dict(cfg.eval.conditions)
    for name, c in cfg.eval.conditions.items():
        folder = Path(c.policy)
        if not c.trials or not folder.is_dir() or (folder / ENGINE_MANIFEST).is_file():
            continue
        record = read_unsupported(folder)
        if record is not None:
            skipped[name] = {**record.for_stage("eval").to_json(), "trials_asked": c.trials}
            conditions[name] = dataclasses.replace(c, trials=0)
            log.warning("eval.conditions.%s: %s (recorded, not run)", name, record.message())
    if not skipped:
        return cfg, {}
    if all(c.trials == 0 for c in conditions.values()):
        raise ConfigError(
            "eval: every condition's engine is not supported on this CPU "
            f"({', '.join(skipped)}); add a supported one (engine_fp32, engine_int8)"
        )
    return dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, conditions=conditions)), skipped


def eval_conditions(cfg: EvalStageConfig, out_dir: Path, tracker: Any = None) -> EvalSummary:
    """Run every condition's trials interleaved; write the outputs into ``out_dir``; returns the summary."""
    from edgeflow.control.policies import policy_kind
    from edgeflow.control.safety import load_limits

    if cfg.task.robot != "sim_aloha":
        raise ConfigError(
            f"eval runs closed-loop trials in the simulator; task {cfg.task.name} is a real robot: "
            "run trials there with 'edgeflow deploy --robot so101 --episodes N'"
        )
    if cfg.eval.video_camera not in cfg.task.cameras and cfg.eval.videos_per_condition:
        raise ConfigError(
            f"eval.video_camera: '{cfg.eval.video_camera}' is not a task camera; valid: {', '.join(cfg.task.cameras)}"
        )
    cfg, not_supported = skip_unsupported(cfg)
    for name, c in cfg.eval.conditions.items():
        if c.trials:
            try:
                policy_kind(c.policy)
            except EdgeflowError as exc:
                raise type(exc)(f"eval.conditions.{name}: {exc}") from None
    # fail before any simulator starts
    load_limits(cfg.control.safety.stats_path, cfg.control.safety, rate_hz=cfg.control.rate_hz)
    specs = plan_trials(cfg.eval, out_dir)
    log.info(
        "eval: %d trials over %d conditions, %s worker(s), %g Hz",
        len(specs),
        len(cfg.eval.trials),
        min(resolve_workers(cfg.eval.workers), len(specs)),
        cfg.control.rate_hz,
    )
    records = run_trials(cfg.task, cfg.control, cfg.eval, specs)
    summary = dataclasses.replace(
        summarize(records, cfg.eval),
        schedule=[[s.condition, s.trial] for s in specs],
        control=LoopSetting(
            rate_hz=cfg.control.rate_hz,
            n_action_steps=cfg.control.n_action_steps,
            temporal_ensemble_coeff=cfg.control.temporal_ensemble_coeff,
            on_late=cfg.control.on_late,
        ),
    )
    if not_supported:
        summary = dataclasses.replace(summary, extra={**summary.extra, "not_supported": not_supported})
    if cfg.eval.lerobot_client_episodes:
        summary = dataclasses.replace(summary, lerobot_client=lerobot_client_check(cfg, summary, out_dir))
    write_outputs(out_dir, records, summary, cfg.control)
    if tracker is not None:
        tracker.log_metrics({"eval": {c: _condition_metrics(s) for c, s in summary.conditions.items()}})
        log_condition_runs(cfg, tracker.run_id, out_dir, summary)
        tracker.log_artifact(out_dir / "table.md")
    log.info("eval:\n%s", trial_table_md(summary, cfg.control))
    return summary


def lerobot_client_check(cfg: EvalStageConfig, summary: EvalSummary, out_dir: Path) -> dict[str, Any]:
    """LeRobot's own eval_policy on the same seeds as one condition's trials; whether its success rate
    lies inside that condition's Wilson interval (and ours inside its)."""
    from edgeflow.control.lerobot_eval import lerobot_evaluate
    from edgeflow.core.artifacts import write_json

    name = cfg.eval.lerobot_client_condition
    cond = summary.conditions.get(name)
    if cond is None:
        raise ConfigError(f"eval.lerobot_client_condition: {name} ran no trials; give it trials")
    res = lerobot_evaluate(
        cfg.eval.conditions[name].policy,
        cfg.task,
        cfg.eval.render,
        cfg.eval.lerobot_client_episodes,
        cfg.eval.first_seed,
    )
    res["condition"] = name
    ours = cond.to_json()
    res["ours"] = {k: ours[k] for k in ("trials", "successes", "success_rate", "ci95_low", "ci95_high")}
    res["inside_our_interval"] = ours["ci95_low"] <= res["success_rate"] <= ours["ci95_high"]
    res["ours_inside_theirs"] = res["ci95_low"] <= ours["success_rate"] <= res["ci95_high"]
    write_json(out_dir / "lerobot_client.json", res)
    log.info(
        "LeRobot eval_policy on %s: %d/%d (ours %d/%d); inside our interval: %s",
        name,
        res["successes"],
        res["episodes"],
        ours["successes"],
        ours["trials"],
        res["inside_our_interval"],
    )
    return {k: v for k, v in res.items() if k != "per_episode"}


def eval_stage(cfg: EvalStageConfig, args: Any = None) -> Path:
    """DVC stage ``eval``: :func:`eval_conditions` into ``artifacts/eval`` (atomically, with a manifest)."""
    from edgeflow.stage import run_stage

    inputs = {f"policy.{n}": c.policy for n, c in cfg.eval.conditions.items() if c.trials}
    inputs["stats"] = cfg.control.safety.stats_path
    return run_stage(
        "eval",
        cfg,
        lambda c, ctx: eval_conditions(c, ctx.out_dir, ctx.tracker),
        out_dir=cfg.paths.stage_dir("eval"),
        inputs=inputs,
        experiment=cfg.base.experiment,
    )
