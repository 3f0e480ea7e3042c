"""``edgeflow deploy``: run a policy on a robot at a fixed rate, safely, and log every episode.

    edgeflow deploy --engine artifacts/build-engine/int8 --robot sim --episodes 3
    edgeflow deploy --engine artifacts/train/act/pretrained_model          # the PyTorch reference
    edgeflow deploy --engine models:/edgeflow-engine@recommended           # from the MLflow Model Registry
    edgeflow deploy --engine artifacts/build-engine/fp16 --robot so101 --params params-so101.yaml \\
        --robot-option max_relative_target=10 --episodes 20

The task (cameras, image size, episode length, and for the SO-101 the serial ports and camera
devices in ``task.extra``) and the control loop (rate, ``n_action_steps``, temporal ensembling,
late-chunk policy, safety margins) come from ``params.yaml``'s ``task`` and ``control`` sections
(compose one for the robot with ``edgeflow config compose task=so101_beanbag -o params-so101.yaml``);
the flags below override the loop's settings. While it runs, one status line shows the achieved
rate, overruns and inference time; each episode's summary goes to ``<log-dir>/episodes.jsonl`` and
its per-step record (schedule, timestamps, lateness, action source, clamping) to
``<log-dir>/episode_<n>.steps.jsonl``.

Integrity: the policy's files are checked against their manifest before it runs (a changed engine
is refused with one line naming the file; ``--allow-unverified`` runs it anyway, logged), and
``deploy.json`` records the sha256 of what ran.

Safety: every command is clamped to the joint range of the demonstrations (``--stats``, the
dataset's ``stats.json``) plus a margin, and its speed is limited
(``control.safety.max_joint_speed_fraction_per_s``, per second whatever the rate). The loop stops and
holds position on Ctrl-C (exit 130), on a camera that stops delivering, or on a NaN/Inf action
(exit 2, with the reason).

Closing: after every episode ended on its own the robot is closed normally (the SO-101 releases
torque when ``disable_torque_on_disconnect`` is set, LeRobot's default). After a fault, and after
the operator's stop (Ctrl-C), it is closed holding: the SO-101's arms keep the hold's goal with
torque on, so they do not drop (``--release-on-stop`` releases them after Ctrl-C instead;
``--robot-option release_torque_on_fault=true`` after either). ``deploy.json``'s ``robot_closed``
records which (``hold`` or ``release``) and why.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any, Literal

log = logging.getLogger(__name__)

# Where episode logs go by default: under the (git-ignored) artifacts folder, beside no DVC output.
DEFAULT_LOG_ROOT = Path("artifacts", "deploy-logs")


def overrun_text(overruns: int, worst_lateness_ms: float | None) -> str:
    """``3 overruns (worst +4.2 ms late)``; no lateness for none (it is then the earliest finish)."""
    if not overruns or worst_lateness_ms is None:
        return f"{overruns} overruns"
    return f"{overruns} overrun{'s' if overruns != 1 else ''} (worst {worst_lateness_ms:+.1f} ms late)"


_EPILOG = """\
what happens each control period (1/rate):
  observe (joints + cameras) -> ask for a new action chunk when the current one is used up
  (or every step with --ensemble) -> send one joint command, clamped to the demonstrations'
  joint range and rate limited. Inference runs beside the loop: if a chunk is late the arm
  keeps executing the rest of the current chunk (--on-late continue) or holds (--on-late hold);
  it never waits past the period.

stops (the arm holds its position):
  Ctrl-C (exit 130); a camera with no new frame for control.camera_timeout_s; a NaN/Inf action
  (exit 2 with the reason). After Ctrl-C or a fault the robot is closed holding (SO-101: torque
  stays on, the arms keep their pose: support them before powering down); --release-on-stop
  releases torque after Ctrl-C instead. For the SO-101, LeRobot's own max_relative_target also applies
  (--robot-option max_relative_target=DEG).

SO-101: calibrate both arms with lerobot-calibrate first (deploy never starts a calibration),
put the ports and camera devices in the task (conf/task/so101_beanbag.yaml, extra:), and compose
params for it, then pass them with --params:
  edgeflow config compose task=so101_beanbag -o params-so101.yaml
  edgeflow deploy --engine artifacts/build-engine/int8 --robot so101 --params params-so101.yaml
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "deploy",
        help="run a policy (engine or PyTorch checkpoint) on the sim or the SO-101 at a fixed rate",
        description="Run a policy on a robot through edgeflow's fixed-rate control loop, with safety limits, "
        "a live status line and a log of every episode.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--engine",
        "--policy",
        dest="engine",
        required=True,
        metavar="PATH|URI",
        help="engine folder (artifacts/build-engine/<precision>), LeRobot checkpoint "
        "(artifacts/train/<policy>/pretrained_model, host only), .onnx graph, or a registered engine "
        "models:/<name>/<version> or models:/<name>@<alias> (resolved through MLflow, host only)",
    )
    p.add_argument(
        "--robot",
        default="sim",
        help="robot target: sim (gym-aloha simulator, default) or so101 "
        "(bimanual SO-101 follower pair through LeRobot)",
    )
    p.add_argument("--episodes", type=int, default=1, metavar="N", help="episodes to run (default 1)")
    p.add_argument(
        "--max-steps",
        type=int,
        metavar="N",
        help="commands per episode (default: the task's episode length x its record rate)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="initial-state seed of episode 0 (sim); episode k uses seed+k"
    )
    p.add_argument("--params", default="params.yaml", help="params file with the task and control sections")
    p.add_argument(
        "--stats",
        metavar="PATH",
        help="dataset statistics for the joint limits "
        "(default: control.safety.stats_path, artifacts/dataset/stats.json)",
    )
    p.add_argument("--rate-hz", type=float, metavar="HZ", help="control rate (default: control.rate_hz, 10)")
    p.add_argument(
        "--n-action-steps",
        type=int,
        metavar="N",
        help="actions executed per chunk before the next inference (default: the whole chunk)",
    )
    p.add_argument(
        "--ensemble",
        type=float,
        metavar="COEFF",
        help="ACT temporal ensembling with this coefficient (e.g. 0.01): infer every step, average chunks",
    )
    p.add_argument(
        "--on-late",
        choices=["continue", "hold"],
        help="when a chunk is late: continue the current chunk or hold (default: control.on_late)",
    )
    p.add_argument(
        "--robot-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="robot-specific option, repeatable (so101: robot_id, calibration_dir, max_relative_target, "
        "disable_torque_on_disconnect)",
    )
    p.add_argument("--threads", type=int, metavar="N", help="inference threads (ONNX Runtime intra-op)")
    p.add_argument(
        "--log-dir",
        metavar="DIR",
        help="where the episode logs go (default: artifacts/deploy-logs/<time>, ignored by git)",
    )
    p.add_argument(
        "--video", action="store_true", help="sim: save each episode's first camera as an mp4 in the log dir"
    )
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument(
        "--release-on-stop",
        action="store_true",
        help="after Ctrl-C close the robot as after a normal end (SO-101: torque released when "
        "disable_torque_on_disconnect is set, LeRobot's default: the arms drop); without it Ctrl-C "
        "holds like a fault: torque on, the last goal kept",
    )
    p.add_argument(
        "--allow-unverified",
        action="store_true",
        help="run the policy even if its files differ from its manifest (logged and recorded in deploy.json)",
    )
    p.set_defaults(func=_deploy)


def _robot_options(pairs: list[str]) -> dict[str, str]:
    from edgeflow.core.errors import ConfigError

    out = {}
    for pair in pairs:
        if "=" not in pair:
            raise ConfigError(f"--robot-option {pair!r}: expected KEY=VALUE")
        k, v = pair.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def load_deploy_config(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    """(task, control, render) from params.yaml and the flags."""
    from edgeflow.control.config import ControlConfig, check_rates
    from edgeflow.core.config import from_dict, read_params
    from edgeflow.core.errors import ConfigError
    from edgeflow.core.sections import TaskConfig
    from edgeflow.sim.config import RenderConfig

    params = read_params(args.params)
    if "task" not in params:
        raise ConfigError(f"{args.params}: no task section; compose one with 'edgeflow config compose'")
    task = from_dict(TaskConfig, params["task"], prefix="task")
    control_dict = dict(params.get("control", {}))
    for flag, key in (("rate_hz", "rate_hz"), ("n_action_steps", "n_action_steps"), ("on_late", "on_late")):
        if getattr(args, flag) is not None:
            control_dict[key] = getattr(args, flag)
    if args.ensemble is not None:
        control_dict["temporal_ensemble_coeff"] = args.ensemble
        control_dict["n_action_steps"] = args.n_action_steps if args.n_action_steps is not None else 1
    if args.stats:
        control_dict["safety"] = {**control_dict.get("safety", {}), "stats_path": args.stats}
    control = from_dict(ControlConfig, control_dict, prefix="control")
    try:
        check_rates(control.rate_hz, task.record_fps)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    render_dict = params.get("eval", {}).get("render") or params.get("collect", {}).get("render") or {}
    render = from_dict(RenderConfig, render_dict, prefix="render")
    return task, control, render


class StatusLine:
    """One live line on a terminal (stderr), refreshed a few times a second; nothing when not a tty."""

    def __init__(self, enabled: bool, period_s: float, stream: Any = None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = enabled and self.stream.isatty()
        self.period_s = period_s
        self._last = 0.0
        self._starts: list[float] = []
        self._overruns = 0
        self._inf: list[float] = []
        self._held = 0
        self.episode = ""
        self._open = False

    def new_episode(self, label: str) -> None:
        self.episode, self._starts, self._overruns, self._inf, self._held = label, [], 0, [], 0

    def update(self, rec: Any) -> None:
        self._starts.append(rec.t_start_s)
        self._overruns += rec.overrun
        self._inf += rec.inference_ms
        self._held += rec.source == "hold"
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.25:
            return
        self._last = now
        self._open = True
        window = self._starts[-50:]
        rate = (
            (len(window) - 1) / (window[-1] - window[0])
            if len(window) > 1 and window[-1] > window[0]
            else 0.0
        )
        inf = self._inf[-20:]
        inf_s = f"{sum(inf) / len(inf):6.1f} ms" if inf else "   –   "
        self.stream.write(
            f"\r{self.episode} step {rec.tick + 1:5d} | {rate:5.1f} Hz (target {1 / self.period_s:g}) | "
            f"overruns {self._overruns:4d} | inference {inf_s} | held {self._held:4d} "
        )
        self.stream.flush()

    def end(self) -> None:
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False


def _write_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        for r in rows:
            f.write(json.dumps(r, sort_keys=True) + "\n")
    os.replace(tmp, path)


# How a deploy run ended, as close_mode reads it: every episode ended on its own (done), the operator
# stopped it (interrupted: Ctrl-C, in an episode or between them), a fault stopped an episode, or an
# error left the run (error).
RunEnd = Literal["done", "interrupted", "fault", "error"]
CloseMode = Literal["hold", "release"]


def close_mode(ended: RunEnd, release_on_stop: bool = False) -> CloseMode:
    """How the robot is closed after a run that ``ended`` so: ``release`` (its normal close) only
    after a normal end, or after the operator's stop when ``release_on_stop`` was asked for;
    ``hold`` otherwise (an operator's stop holds like a fault: the arms must not drop)."""
    if ended == "done" or (ended == "interrupted" and release_on_stop):
        return "release"
    return "hold"


def release_robot(robot: Any, hold: bool) -> None:
    """Close the robot; after a fault (``hold``) a target that can keep its pose does so (torque on)
    rather than going limp (:meth:`SO101Robot.close_holding`)."""
    closer = getattr(robot, "close_holding", None) if hold else None
    if closer is not None:
        closer()
    else:
        robot.close()


def _write_deploy_json(log_dir: Path, meta: dict[str, Any]) -> None:
    """``deploy.json`` written aside and renamed into place (a kill leaves the old one or the new one)."""
    tmp = log_dir / f".deploy.json.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, log_dir / "deploy.json")


def _resolve_registered(uri: str, allow_unverified: bool = False) -> Any:
    """The registered version behind a Model Registry URI and its local engine folder
    (:class:`edgeflow.tracking.models.ResolvedModel`; needs mlflow: the host's side)."""
    from edgeflow.core.errors import MissingDependencyError
    from edgeflow.core.optional import is_available
    from edgeflow.tracking.models import resolve_registered_model

    if not is_available("mlflow"):
        raise MissingDependencyError(
            f"{uri}: resolving a registered model needs mlflow, which this machine (the device side) does not "
            f"have; on the host run 'edgeflow model fetch {uri} --host <device>' and deploy the folder it prints"
        )
    return resolve_registered_model(uri, allow_unverified=allow_unverified)


def _deploy(args: argparse.Namespace) -> int:
    from edgeflow.control.loop import FAULT_REASONS, ControlLoop
    from edgeflow.control.policies import load_policy, policy_kind
    from edgeflow.control.robots import make_robot
    from edgeflow.control.safety import SafetyFilter, load_limits
    from edgeflow.core.config import to_dict
    from edgeflow.core.errors import ConfigError, EdgeflowError

    if args.episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {args.episodes}")
    from edgeflow.control.robots import ROBOTS

    ROBOTS.get(args.robot)  # an unknown target fails before anything is built
    task, control, render = load_deploy_config(args)
    registered = None
    if str(args.engine).startswith("models:/"):
        resolved = _resolve_registered(args.engine, args.allow_unverified)
        registered = resolved.record()
        args.engine = str(resolved.folder)
    kind = policy_kind(args.engine)
    limits = load_limits(control.safety.stats_path, control.safety, rate_hz=control.rate_hz)
    options = _robot_options(args.robot_option)
    if args.robot == "sim":
        options.setdefault("render", render)
        if args.video:
            options.setdefault("record_camera", task.cameras[0])
    elif args.robot == "so101":
        options.setdefault("camera_timeout_s", str(control.camera_timeout_s))
    policy = load_policy(args.engine, threads=args.threads, allow_unverified=args.allow_unverified)
    robot = make_robot(args.robot, task, options)
    max_steps = args.max_steps or task.episode_frames
    log_dir = Path(args.log_dir or DEFAULT_LOG_ROOT / time.strftime("%Y%m%d-%H%M%S"))
    log_dir.mkdir(parents=True, exist_ok=True)
    meta = {
        "policy": str(args.engine),
        "policy_kind": kind,
        # From the Model Registry (--engine models:/...): the URI, the name and version it resolved to,
        # the alias it named and the version's digest; None for a folder or file given directly.
        "registered_model": registered,
        "robot": args.robot,
        "task": task.name,
        "control": to_dict(control),
        "max_steps": max_steps,
        "episodes": args.episodes,
        # What actually runs: each file's sha256 as read at load, and whether it matched its manifest.
        "policy_integrity": getattr(policy, "integrity", None),
        "allow_unverified": bool(args.allow_unverified),
    }
    # robot_closed: how the robot was closed (hold | release) and after what; written at the end.
    meta["robot_closed"] = None
    _write_deploy_json(log_dir, meta)
    log.info(
        "deploy: %s (%s) on %s at %g Hz, %d episode(s) of %d steps; logs in %s",
        args.engine,
        kind,
        args.robot,
        control.rate_hz,
        args.episodes,
        max_steps,
        log_dir,
    )
    status = StatusLine(not args.quiet, control.period_s)
    fault: str | None = None
    interrupted = False
    ended: RunEnd = "error"  # until the episodes loop finishes (an exception leaves it so)
    try:
        with ControlLoop(policy, control, SafetyFilter(limits)) as loop:
            for ep in range(args.episodes):
                status.new_episode(f"episode {ep + 1}/{args.episodes}")
                if hasattr(robot, "recording"):
                    robot.recording = bool(args.video)
                res = loop.run_episode(robot, max_steps=max_steps, seed=args.seed + ep, on_step=status.update)
                status.end()
                summary = {"episode": ep, **res.summary(), "started_unix_s": res.started_unix_s}
                _write_jsonl(log_dir / f"episode_{ep:03d}.steps.jsonl", res.step_dicts())
                if args.video and getattr(robot, "frames", None):
                    from edgeflow.core.video import write_video

                    summary["video"] = str(
                        write_video(log_dir / f"episode_{ep:03d}.mp4", robot.frames, task.record_fps)
                    )
                with open(log_dir / "episodes.jsonl", "a", encoding="utf-8") as f:
                    f.write(json.dumps(summary, sort_keys=True) + "\n")
                inf = summary["inference_ms_p50"]
                log.info(
                    "episode %d: %s after %d steps, success=%s | %.2f Hz | %s | "
                    "inference p50 %s ms | held %d",
                    ep + 1,
                    res.stop_reason,
                    res.n_steps,
                    res.success,
                    summary["achieved_rate_hz"],
                    overrun_text(summary["overruns"], summary["worst_lateness_ms"]),
                    "–" if inf is None else f"{inf:.1f}",
                    summary["held_steps"],
                )
                if res.stop_reason == "interrupted":
                    interrupted = True
                    break
                if res.stop_reason in FAULT_REASONS:
                    fault = f"episode {ep + 1} stopped ({res.stop_reason}): {res.detail}; the robot holds. Log: {log_dir}"
                    break
        ended = "interrupted" if interrupted else "fault" if fault else "done"
    except KeyboardInterrupt:  # Ctrl-C outside an episode (loading, between episodes, a video)
        ended = "interrupted"
        raise
    finally:
        status.end()
        mode = close_mode(ended, args.release_on_stop)
        log.info(
            "closing the robot after %s: %s",
            {"done": "the last episode", "interrupted": "the operator's stop", "fault": "a fault"}.get(
                ended, "an error"
            ),
            "holding (torque on, the last goal kept)" if mode == "hold" else "releasing it",
        )
        try:
            release_robot(robot, hold=mode == "hold")
        finally:
            meta["robot_closed"] = {"mode": mode, "after": ended}
            _write_deploy_json(log_dir, meta)
    if interrupted:
        raise KeyboardInterrupt
    if fault:
        raise EdgeflowError(fault)
    return 0
