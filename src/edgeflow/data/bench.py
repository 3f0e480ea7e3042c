"""``edgeflow bench NAME``: benchmarks, each writing one JSON file (``<out>/<name>.json``).

    edgeflow bench collect [--quick] [--out artifacts/bench] [--params params.yaml]
    edgeflow bench all [--out artifacts/bench]      # every benchmark with its defaults

Speed targets live here, never in tests. This module creates the ``bench`` verb (a sub-command
per benchmark, ``dest="bench_name"``) and ``bench all``; other areas add their benchmark from their
own ``add_parser`` (listed after this one in ``edgeflow.cli.COMMAND_MODULES``)::

    bench = sub.choices["bench"]
    bsub = next(a for a in bench._actions if isinstance(a, argparse._SubParsersAction))
    p = bsub.add_parser("mine", help=...); p.add_argument("--out", default="artifacts/bench")
    p.set_defaults(func=run_mine)    # run_mine(args) -> exit code; writes <out>/mine.json

or, for a function ``fn(params: dict, quick: bool) -> dict``, a line in :data:`BENCHMARKS` (the
JSON is then written here, with host and package versions).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import logging
import tempfile
import time
from pathlib import Path
from typing import Any

from edgeflow.core.entry import bench_subparsers
from edgeflow.core.errors import ConfigError

log = logging.getLogger(__name__)

# Benchmark name → "module:function" with fn(params: dict, quick: bool) -> dict (imported when run).
BENCHMARKS: dict[str, str] = {
    "collect": "edgeflow.data.bench:bench_collect",
    "expert": "edgeflow.data.bench:bench_expert",
}
# One line of --help per benchmark.
BENCH_HELP: dict[str, str] = {
    "collect": "scripted-expert collect throughput at 3x480x640 and at the smoke size",
    "expert": "scripted-expert success rate over 50 seeded episodes, transfer cube and insertion",
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    bsub = bench_subparsers(sub)
    for name, target in BENCHMARKS.items():
        p = bsub.add_parser(name, help=BENCH_HELP.get(name, name))
        p.add_argument(
            "--out", default="artifacts/bench", help="folder for the JSON (default: artifacts/bench)"
        )
        p.add_argument("--params", default="params.yaml", help="composed params (default: params.yaml)")
        p.add_argument("--quick", action="store_true", help="tiny sizes, to check that the benchmark runs")
        p.set_defaults(func=_run_one, _bench_target=target, _bench=name)
    if "all" not in bsub.choices:
        a = bsub.add_parser("all", help="every benchmark with its defaults")
        a.add_argument("--out", default="artifacts/bench", help="output folder of every benchmark's JSON")
        a.set_defaults(func=_run_all, _bench_choices=bsub.choices)


def _run_all(args: argparse.Namespace) -> int:
    failed = []
    for name, parser in args._bench_choices.items():
        if name == "all":
            continue
        log.info("bench %s", name)
        ns = parser.parse_args(["--out", args.out])
        if ns.func(ns):
            failed.append(name)
    return 1 if failed else 0


def _run_one(args: argparse.Namespace) -> int:
    from edgeflow.core.artifacts import host_info, package_versions, write_json
    from edgeflow.core.config import read_params

    module, fn_name = args._bench_target.split(":")
    fn = getattr(importlib.import_module(module), fn_name)
    params = read_params(args.params)
    started = time.time()
    result = fn(params, args.quick)
    result = {
        "benchmark": args._bench,
        "quick": args.quick,
        "started_unix_s": started,
        "duration_s": time.time() - started,
        "host": host_info(),
        "versions": package_versions(),
        **result,
    }
    path = Path(args.out) / f"{args._bench}.json"
    write_json(path, result)
    print(path)
    return 0


# -- collect ------------------------------------------------------------------------------------

# Resolutions the collect benchmark measures: the paper's cameras and the smoke profile's.
COLLECT_RESOLUTIONS = {"paper": (480, 640), "smoke": (48, 64)}


def bench_collect(params: dict[str, Any], quick: bool = False) -> dict[str, Any]:
    """Collect throughput (frames/s, s/episode) of the scripted expert into a LeRobotDataset at the
    paper's 3×480×640 and at the smoke resolution, with params.yaml's task and render settings, one
    worker (per-core numbers); plus one env step's time with gym-aloha's stock render settings."""
    from edgeflow.core.config import load_stage_config, to_dict
    from edgeflow.data.collect import collect_sim
    from edgeflow.data.config import CollectStageConfig

    base_cfg = load_stage_config(CollectStageConfig, params)
    if base_cfg.task.robot != "sim_aloha":
        raise ConfigError(
            f"bench collect needs a sim task, params.yaml has task={base_cfg.task.name}; "
            "compose with task=sim_transfer_cube"
        )
    episodes = 1 if quick else 2
    length_s = 0.4 if quick else base_cfg.task.episode_length_s
    results = []
    for label, (h, w) in COLLECT_RESOLUTIONS.items():
        task = dataclasses.replace(
            base_cfg.task, image_height_px=h, image_width_px=w, episode_length_s=length_s
        )
        collect = dataclasses.replace(base_cfg.collect, episodes=episodes, workers=1, keep_failed=True)
        cfg = dataclasses.replace(base_cfg, task=task, collect=collect)
        with tempfile.TemporaryDirectory(prefix="edgeflow-bench-collect-") as tmp:
            log.info("bench collect: %s %dx%d, %d episode(s) of %.1f s", label, h, w, episodes, length_s)
            m = collect_sim(cfg, Path(tmp))
        results.append(
            {
                "resolution": label,
                "image_height_px": h,
                "image_width_px": w,
                "cameras": len(task.cameras),
                **{
                    k: m[k]
                    for k in (
                        "episodes",
                        "frames",
                        "frames_per_s",
                        "s_per_episode",
                        "episodes_per_s",
                        "expert_cpu_s_per_episode",
                        "write_s",
                        "expert_success_rate",
                    )
                },
            }
        )
    return {
        "task": base_cfg.task.name,
        "record_fps": base_cfg.task.record_fps,
        "workers": 1,
        "use_videos": base_cfg.collect.use_videos,
        "render": to_dict(base_cfg.collect.render),
        "results": results,
        "step_ms": _step_times(base_cfg, 5 if quick else 30),
    }


def _step_times(cfg: Any, steps: int) -> dict[str, Any]:
    """Median env step (3 cameras at 480×640) with the configured and with gym-aloha's stock render."""
    import statistics

    from edgeflow.sim.config import RenderConfig
    from edgeflow.sim.env import make_sim_env

    task = dataclasses.replace(cfg.task, image_height_px=480, image_width_px=640)
    out = {}
    for label, render in (
        ("configured", cfg.collect.render),
        ("stock", RenderConfig(shadows=True, multisample=True, shadow_size_px=4096)),
    ):
        env = make_sim_env(task, render)
        try:
            obs = env.reset(0)
            times = []
            for _ in range(steps):
                t0 = time.perf_counter()
                obs, *_ = env.step(obs["observation.state"])
                times.append(1000 * (time.perf_counter() - t0))
        finally:
            env.close()
        out[label] = {"median_ms": statistics.median(times), "render": dataclasses.asdict(render)}
    return out


# -- expert ---------------------------------------------------------------------------------------

# The two gym-aloha tasks the expert knows.
EXPERT_TASKS = {
    "sim_transfer_cube": "gym_aloha/AlohaTransferCube-v0",
    "sim_insertion": "gym_aloha/AlohaInsertion-v0",
}


def bench_expert(params: dict[str, Any], quick: bool = False) -> dict[str, Any]:
    """Success rate of the scripted expert (judged on the joint-space replay, as collect does) over
    the first 50 attempt seeds of ``base.seed`` (the seeds collect uses), for both sim tasks, at
    params.yaml's episode length and record_fps; images are rendered tiny (they do not affect
    physics)."""
    from edgeflow.core.config import load_stage_config
    from edgeflow.data.collect import _attempts, attempt_seed
    from edgeflow.data.config import CollectStageConfig

    cfg = load_stage_config(CollectStageConfig, params)
    n = 4 if quick else 50
    seeds = [attempt_seed(cfg.base.seed, i) for i in range(n)]
    out: dict[str, Any] = {
        "episodes": n,
        "base_seed": cfg.base.seed,
        "record_fps": cfg.task.record_fps,
        "episode_length_s": cfg.task.episode_length_s,
        "workers": cfg.collect.workers,
        "tasks": {},
    }
    for name, env_id in EXPERT_TASKS.items():
        task = dataclasses.replace(
            cfg.task,
            name=name,
            env_id=env_id,
            robot="sim_aloha",
            state_dim=14,
            action_dim=14,
            cameras=cfg.task.cameras[:1] or ["top"],
            image_height_px=24,
            image_width_px=32,
            sim_fps=50,
        )
        with tempfile.TemporaryDirectory(prefix="edgeflow-bench-expert-") as tmp:
            t0 = time.perf_counter()
            atts = list(_attempts(task, cfg.collect.render, False, cfg.collect.workers, seeds, Path(tmp)))
        ok = [a for a in atts if a.success]
        out["tasks"][name] = {
            "success_rate": len(ok) / n,
            "successes": len(ok),
            "episodes": n,
            "failed_seeds": [a.seed for a in atts if not a.success],
            "replay_reward_max_mean": sum(a.reward_max for a in atts) / n,
            "plan_success_rate": sum(a.plan_reward_max >= task.success_reward for a in atts) / n,
            "cpu_s_per_episode": sum(a.cpu_s for a in atts) / n,
            "wall_s": time.perf_counter() - t0,
        }
        log.info("bench expert: %s %d/%d", name, len(ok), n)
    return out
