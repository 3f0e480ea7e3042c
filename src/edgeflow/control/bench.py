"""``edgeflow bench control``: does the control loop hold its rate with each engine? (JSON + Markdown out)

    edgeflow bench control                                   # artifacts/build-engine/{fp32,fp16,int8}
    edgeflow bench control --standin act --out artifacts/bench   # no engines yet: random-weight ACT
                                                                 # engines at the default profile's size
    python -m edgeflow.control.bench --steps 50 --precisions int8

For every (precision, mode) cell the real loop (:class:`~edgeflow.control.loop.ControlLoop`) drives
the simulator at ``control.rate_hz`` for ``--steps`` commands, in two modes: ``chunk``
(``n_action_steps`` = the chunk: one inference per chunk) and ``ensemble`` (``n_action_steps`` = 1
with ACT temporal ensembling: one inference per step). Each cell reports the achieved rate,
overruns (ticks whose work ran past the next tick's start), the worst lateness, inference time
inside the loop (p50/p95/max), late chunks, held steps, and the simulator's step time; the targets
(achieved rate ≥ 98 % of the asked rate, overruns ≤ 1 % of the ticks) are checked per cell.

Engines come from ``--engines`` (default ``artifacts/build-engine``); without them ``--standin act``
builds random-weight ACT engines of the default profile's size with the engines area's own
builders (``edgeflow.measure.acceptance.build_all``: real export, calibration, fp32/fp16/int8 ORT),
and ``--standin mlp`` uses a small ONNX MLP (:func:`edgeflow.control.policies.build_mlp_policy_onnx`,
a lower bound of inference cost). The JSON names which was used; nothing falls back silently.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from edgeflow.core.entry import bench_subparsers

log = logging.getLogger(__name__)

MODES = ("chunk", "ensemble")
TARGETS = {"achieved_rate_fraction_min": 0.98, "overrun_fraction_max": 0.01}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="artifacts/bench", help="output folder (control.json, control.md)")
    p.add_argument("--params", default="params.yaml", help="params file (task, control sections)")
    p.add_argument(
        "--engines", default="artifacts/build-engine", help="folder of engine folders, one per precision"
    )
    p.add_argument("--precisions", nargs="+", default=["fp32", "fp16", "int8"], help="precisions to run")
    p.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES, help="chunk and/or ensemble")
    p.add_argument("--steps", type=int, default=100, help="commands per cell (default 100)")
    p.add_argument("--rate-hz", type=float, help="control rate (default: control.rate_hz)")
    p.add_argument(
        "--ensemble-coeff", type=float, default=0.01, help="temporal ensembling coefficient (default 0.01)"
    )
    p.add_argument("--threads", type=int, help="inference threads per engine (default: the runtime's)")
    p.add_argument(
        "--standin",
        choices=["act", "mlp"],
        help="no engines: build random-weight ACT engines "
        "(default profile size) or use a small ONNX MLP, and say so in the JSON",
    )
    p.add_argument("--work-dir", help="keep stand-in engines here (default: a temporary folder)")
    p.add_argument(
        "--overhead-ticks",
        type=int,
        default=2000,
        help="ticks of the loop-overhead cell (instant policy and robot; 0: skip it; default 2000)",
    )


def _standin_engines(
    kind: str, task: Any, chunk: int, precisions: list[str], work: Path
) -> tuple[dict[str, Path], str]:
    if kind == "mlp":
        from edgeflow.control.policies import build_mlp_policy_onnx

        path = build_mlp_policy_onnx(
            work / "mlp.onnx",
            state_dim=task.state_dim,
            action_dim=task.action_dim,
            chunk_size=chunk,
            image_key=task.image_keys[0],
            image_hw=(task.image_height_px, task.image_width_px),
        )
        return {
            "fp32": path
        }, "standin: small ONNX MLP (edgeflow.control.policies.build_mlp_policy_onnx), fp32 only"
    from edgeflow.export.sizes import ModelSize
    from edgeflow.measure.acceptance import build_all

    size = ModelSize(task.image_height_px, task.image_width_px, 256, 1024, chunk, task.state_dim)
    if not all((work / "engines" / p / "engine.json").is_file() for p in precisions):
        build_all(work, size, frames=0, calib_samples=8, seed=0)
    engines = {p: work / "engines" / p for p in precisions}
    return engines, (
        f"standin: random-weight ACT {dataclasses.asdict(size)} built with "
        "edgeflow.measure.acceptance.build_all (real export, MinMax int8, ORT engines)"
    )


class _InstantPolicy:
    """A policy whose inference costs nothing (a precomputed chunk): isolates the loop's own cost."""

    def __init__(self, chunk: np.ndarray) -> None:
        self.chunk = chunk
        self.chunk_size, self.action_dim = chunk.shape

    def reset(self) -> None:
        pass

    def predict_chunk(self, obs: Any) -> np.ndarray:
        return self.chunk


class _InstantRobot:
    """A robot whose observe/act cost nothing (a fixed observation, a fresh frame time every tick)."""

    name = "instant"

    def __init__(self, state_dim: int, cameras: list[str]) -> None:
        from edgeflow.core.policy import STATE_KEY

        self.state_dim = self.action_dim = state_dim
        self.cameras = cameras
        self._obs = {STATE_KEY: np.zeros(state_dim, dtype=np.float32)}

    def start_episode(self, seed: int | None) -> None:
        pass

    def observe(self) -> Any:
        from edgeflow.control.robots.base import RobotObservation, now_s

        t = now_s()
        return RobotObservation(obs=self._obs, frame_time_s=dict.fromkeys(self.cameras, t))

    def act(self, action: np.ndarray) -> Any:
        from edgeflow.control.robots.base import ActResult

        return ActResult()

    def hold(self) -> None:
        pass

    def close(self) -> None:
        pass


def loop_overhead(control: Any, action_dim: int, cameras: list[str], ticks: int) -> dict[str, Any]:
    """The loop's own work per tick (observe → safety filter → act, worker hand-off included), with
    a policy and a robot that cost nothing, at 500 Hz so the run is short: per mode, p50 / p95 /
    mean / max of each tick's start-to-command-taken time in microseconds."""
    from edgeflow.control.loop import ControlLoop
    from edgeflow.control.safety import JointLimits, SafetyFilter

    chunk = np.zeros((50, action_dim), dtype=np.float32)
    limits = JointLimits(
        low=np.full(action_dim, -1.0), high=np.full(action_dim, 1.0), max_step=np.full(action_dim, 0.1)
    )
    robot = _InstantRobot(action_dim, cameras)
    out: dict[str, Any] = {"ticks": ticks, "rate_hz": 500.0}
    for mode in MODES:
        kw = (
            dict(n_action_steps=1, temporal_ensemble_coeff=0.01)
            if mode == "ensemble"
            else dict(n_action_steps=50, temporal_ensemble_coeff=None)
        )
        cfg = dataclasses.replace(control, rate_hz=500.0, **kw)
        with ControlLoop(_InstantPolicy(chunk), cfg, SafetyFilter(limits)) as loop:
            res = loop.run_episode(robot, max_steps=ticks, seed=0)
        work_us = np.array(
            [((s.t_act_s - s.t_start_s) * 1e3 + s.act_ms) * 1e3 for s in res.steps if s.t_act_s is not None]
        )
        out[mode] = {
            "tick_us_p50": float(np.percentile(work_us, 50)),
            "tick_us_p95": float(np.percentile(work_us, 95)),
            "tick_us_mean": float(work_us.mean()),
            "tick_us_max": float(work_us.max()),
            "stop_reason": res.stop_reason,
        }
        log.info(
            "loop overhead (%s, %d ticks): p50 %.1f us, p95 %.1f us, mean %.1f us per tick",
            mode,
            len(work_us),
            out[mode]["tick_us_p50"],
            out[mode]["tick_us_p95"],
            out[mode]["tick_us_mean"],
        )
    return out


def run_control_bench(args: argparse.Namespace) -> dict[str, Any]:
    """Run every (precision, mode) cell; returns the report (also written as JSON + Markdown)."""
    from edgeflow.control.config import SafetyConfig
    from edgeflow.control.deploy import load_deploy_config
    from edgeflow.control.loop import ControlLoop
    from edgeflow.control.policies import load_policy
    from edgeflow.control.robots.sim import SimRobot
    from edgeflow.control.safety import SafetyFilter, limits_from_stats, load_limits
    from edgeflow.core.artifacts import host_info, package_versions, write_json
    from edgeflow.core.config import read_params
    from edgeflow.core.errors import ConfigError, DataError

    if args.steps < 2:
        raise ConfigError(f"--steps must be >= 2, got {args.steps}")
    ns = argparse.Namespace(
        params=args.params, rate_hz=args.rate_hz, n_action_steps=None, on_late=None, ensemble=None, stats=None
    )
    task, control, render = load_deploy_config(ns)
    chunk = int(read_params(args.params).get("policy", {}).get("act", {}).get("chunk_size") or 50)
    tmp = None
    if args.standin:
        work = (
            Path(args.work_dir) if args.work_dir else Path(tmp := tempfile.mkdtemp(prefix="edgeflow-bench-"))
        )
        engines, source = _standin_engines(args.standin, task, chunk, list(args.precisions), work)
    else:
        engines = {p: Path(args.engines) / p for p in args.precisions}
        missing = [str(e) for e in engines.values() if not (e / "engine.json").is_file()]
        if missing:
            raise DataError(
                f"engine folder {missing[0]} not found; build the engines (dvc repro build-engine) "
                "or measure a stand-in with --standin act|mlp"
            )
        source = f"engines: {args.engines}"
    try:
        limits_src = control.safety.stats_path
        limits = load_limits(limits_src, control.safety, rate_hz=control.rate_hz)
    except DataError:
        limits_src = "none (no dataset statistics: limits wide open, rate limit off)"
        dim = task.action_dim
        limits = limits_from_stats(
            {"action": {"min": [-1e6] * dim, "max": [1e6] * dim}},
            SafetyConfig(max_joint_speed_fraction_per_s=None),
            rate_hz=control.rate_hz,
        )
    load_before = list(os.getloadavg())
    overhead = (
        loop_overhead(control, task.action_dim, list(task.cameras), args.overhead_ticks)
        if args.overhead_ticks > 0
        else None
    )
    robot = SimRobot(task, render)
    cells = []
    try:
        for precision, folder in engines.items():
            policy = load_policy(folder, threads=args.threads)
            # standalone inference time on a real observation, for comparison with in-loop times
            robot.start_episode(0)
            obs = robot.observe().obs
            for _ in range(3):
                policy.predict_chunk(obs)
            alone = []
            for _ in range(10):
                t = time.perf_counter()
                policy.predict_chunk(obs)
                alone.append((time.perf_counter() - t) * 1e3)
            for mode in args.modes:
                kw = (
                    dict(n_action_steps=1, temporal_ensemble_coeff=args.ensemble_coeff)
                    if mode == "ensemble"
                    else dict(n_action_steps=int(policy.chunk_size), temporal_ensemble_coeff=None)
                )
                cfg = dataclasses.replace(control, **kw)
                with ControlLoop(policy, cfg, SafetyFilter(limits)) as loop:
                    res = loop.run_episode(robot, max_steps=args.steps, seed=0)
                s = res.summary()
                ticks = max(1, s["steps"])
                cell = {
                    "precision": precision,
                    "mode": mode,
                    "n_action_steps": cfg.n_action_steps,
                    "temporal_ensemble_coeff": cfg.temporal_ensemble_coeff,
                    "chunk_size": int(policy.chunk_size),
                    "rate_hz": cfg.rate_hz,
                    "steps": s["steps"],
                    "stop_reason": s["stop_reason"],
                    "achieved_rate_hz": s["achieved_rate_hz"],
                    "overruns": s["overruns"],
                    "overrun_fraction": s["overruns"] / ticks,
                    "worst_lateness_ms": s["worst_lateness_ms"],
                    "inferences": s["inferences"],
                    "inference_ms_p50": s["inference_ms_p50"],
                    "inference_ms_p95": s["inference_ms_p95"],
                    "inference_ms_max": s["inference_ms_max"],
                    "standalone_inference_ms_median": sorted(alone)[len(alone) // 2],
                    "late_chunks": s["late_chunks"],
                    "held_steps": s["held_steps"],
                    "tail_steps": s["tail_steps"],
                    "sim_step_ms_mean": s["act_ms_mean"],
                }
                cell["met"] = {
                    "achieved_rate": cell["achieved_rate_hz"]
                    >= TARGETS["achieved_rate_fraction_min"] * cfg.rate_hz,
                    "overruns": cell["overrun_fraction"] <= TARGETS["overrun_fraction_max"],
                }
                log.info(
                    "%s %-8s n_action_steps=%-3d %.2f Hz (asked %g) overruns %d/%d worst %+.1f ms | "
                    "inference p50 %.1f ms (alone %.1f) | late chunks %d held %d",
                    precision,
                    mode,
                    cfg.n_action_steps,
                    cell["achieved_rate_hz"],
                    cfg.rate_hz,
                    cell["overruns"],
                    ticks,
                    cell["worst_lateness_ms"],
                    cell["inference_ms_p50"] or 0,
                    cell["standalone_inference_ms_median"],
                    cell["late_chunks"],
                    cell["held_steps"],
                )
                cells.append(cell)
    finally:
        robot.close()
        if tmp:
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)
    report = {
        "benchmark": "control",
        "policy_source": source,
        "limits": str(limits_src),
        "task": task.name,
        "image_hw": [task.image_height_px, task.image_width_px],
        "cameras": task.cameras,
        "render": dataclasses.asdict(render),
        "steps_per_cell": args.steps,
        "targets": TARGETS,
        "cells": cells,
        # The loop's own cost per tick (instant policy and robot): what a change to the loop costs.
        "loop_overhead": overhead,
        "created_unix_s": time.time(),
        "host": host_info(),
        "versions": package_versions(),
        # This machine may be shared: the load during the run qualifies every number above.
        "loadavg_1_5_15_before": load_before,
        "loadavg_1_5_15_after": list(os.getloadavg()),
    }
    out = Path(args.out)
    write_json(out / "control.json", report)
    (out / "control.md").write_text(control_table_md(report), encoding="utf-8")
    return report


def control_table_md(report: dict[str, Any]) -> str:
    lines = [
        f"Control loop on the simulator ({report['task']}, {report['image_hw'][0]}x{report['image_hw'][1]}, "
        f"{len(report['cameras'])} cameras), {report['steps_per_cell']} commands per cell. "
        f"Policy: {report['policy_source']}. Load average (1 min) before/after: "
        f"{report['loadavg_1_5_15_before'][0]:.1f}/{report['loadavg_1_5_15_after'][0]:.1f} "
        f"on {report['host']['cpu_count']} CPUs.",
        "",
        "| precision | mode | n_action_steps | asked Hz | achieved Hz | overruns | worst lateness ms | "
        "inference ms p50 / p95 / max | alone ms | late chunks | held | sim step ms |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: |",
    ]
    for c in report["cells"]:
        lines.append(
            f"| {c['precision']} | {c['mode']} | {c['n_action_steps']} | {c['rate_hz']:g} | "
            f"{c['achieved_rate_hz']:.2f} | {c['overruns']}/{c['steps']} | {c['worst_lateness_ms']:+.1f} | "
            f"{c['inference_ms_p50']:.1f} / {c['inference_ms_p95']:.1f} / {c['inference_ms_max']:.1f} | "
            f"{c['standalone_inference_ms_median']:.1f} | {c['late_chunks']} | {c['held_steps']} | "
            f"{c['sim_step_ms_mean']:.1f} |"
        )
    if report.get("loop_overhead"):
        o = report["loop_overhead"]
        lines += [
            "",
            f"Loop overhead per tick (instant policy and robot, {o['ticks']} ticks at {o['rate_hz']:g} Hz): "
            + "; ".join(
                f"{m} p50 {o[m]['tick_us_p50']:.1f} us, p95 {o[m]['tick_us_p95']:.1f} us, "
                f"mean {o[m]['tick_us_mean']:.1f} us"
                for m in MODES
                if m in o
            )
            + ".",
        ]
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    run_control_bench(args)
    print(f"{args.out}/control.json")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``control`` under an existing ``bench`` verb, or create ``bench``."""
    bsub = bench_subparsers(sub)
    p = bsub.add_parser(
        "control", help="control-loop rate, overruns and inference time per precision and mode"
    )
    add_arguments(p)
    p.set_defaults(func=run)


def main(argv: list[str] | None = None) -> None:
    """``python -m edgeflow.control.bench``."""
    from edgeflow.core.entry import run_main

    p = argparse.ArgumentParser(prog="edgeflow bench control", description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(argv if argv is not None else sys.argv[1:])
    run_main(lambda: run(args), prog="edgeflow bench control")


if __name__ == "__main__":
    main()
