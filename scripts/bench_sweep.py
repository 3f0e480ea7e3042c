"""Sweep points in parallel (issue 19.3), JSON out: the 2x2 precision x n_action_steps sweep of the real
pipeline run by `dvc queue start -j 1` and by `-j 2` from the same baseline.

1. A fresh git + DVC copy of the pipeline, composed with ``--profile`` (smoke by default), and a full
   ``dvc repro`` as the baseline (timed, not part of the comparison).
2. For each worker count (``--jobs``, default 2 then 1, so the warmer second pass goes to -j 1): DVC's
   run cache is emptied (otherwise the second sweep would restore every point from the first), the four
   points are queued with Hydra's sweep syntax (``-S precision=fp32,int8 -S
   control.n_action_steps=1,K``, K the longest chunk every evaluated policy of the profile can
   execute: 4 on smoke) and ``dvc queue start -j N`` runs them; wall time from start to the last
   point finished.
3. Every point's params and metrics from ``dvc exp show --json``, and the stages each point ran (its
   queue log), compared across worker counts: equal metrics, and each differing one with both values.
   A point that failed is recorded with its error and the log's tail; then no speed-up is computed and
   the script exits 1 (a failed point finishes fast and would flatter either worker count).

    .venv/bin/python scripts/bench_sweep.py --out artifacts/bench/sweep.json
    .venv/bin/python scripts/bench_sweep.py --jobs 2 1 --work-dir /tmp/sweep --keep

The device is ``local`` (the default profile's): sweep points' device-bound stages then run on this
machine at the same time under -j 2. Their timing measurements (latency, duty cycle, overruns) share
the CPU and may differ between -j 1 and -j 2; that is what ``device.hosts`` (one stage per device) is
for on real devices.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.conftest import copy_project  # noqa: E402

from edgeflow.core.artifacts import host_info, package_versions, write_json  # noqa: E402
from edgeflow.core.logging import setup_logging  # noqa: E402

log = logging.getLogger("bench_sweep")
BIN = Path(sys.executable).parent
PRECISIONS = "fp32,int8"
GIT_ENV = {
    "GIT_AUTHOR_NAME": "bench",
    "GIT_AUTHOR_EMAIL": "bench@localhost",
    "GIT_COMMITTER_NAME": "bench",
    "GIT_COMMITTER_EMAIL": "bench@localhost",
}


def sh(args: list[str], cwd: Path, env: dict, timeout: float = 7200, check: bool = True) -> str:
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise RuntimeError(
            f"{args} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
        )
    return proc.stdout


def flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: d}


def longest_common_chunk(params: dict[str, Any]) -> int:
    """The largest ``control.n_action_steps`` every policy the eval stage runs accepts: ACT's chunk and
    Diffusion Policy's executed horizon (``n_action_steps``), from the composed ``params.yaml``."""
    pol = params["policy"]
    return int(min(pol["act"]["chunk_size"], pol["diffusion"]["n_action_steps"]))


def sweep_args(params: dict[str, Any]) -> list[str]:
    return ["-S", f"precision={PRECISIONS}", "-S", f"control.n_action_steps=1,{longest_common_chunk(params)}"]


def points_of(show: list[dict]) -> dict[str, dict[str, Any]]:
    """Sweep point (precision, n_action_steps) → its flattened metrics, from ``dvc exp show --json``;
    a failed point has ``error`` set."""
    out: dict[str, dict[str, Any]] = {}
    for rev in show:
        for exp in rev.get("experiments") or []:
            data = exp["revs"][0]["data"]
            params = data["params"]["params.yaml"]["data"]
            key = f"{params['precision']['name']}/n{params['control']['n_action_steps']}"
            metrics: dict[str, Any] = {}
            for path, m in (data.get("metrics") or {}).items():
                for k, v in flatten(m.get("data") or {}).items():
                    metrics[f"{path}:{k}"] = v
            error = exp["revs"][0].get("error")
            out[key] = {
                "name": exp["revs"][0].get("name"),
                "error": error.get("msg") if error else None,
                "metrics": metrics,
            }
    return out


def run_sweep(proj: Path, env: dict, jobs: int, sweep: list[str]) -> dict[str, Any]:
    shutil.rmtree(proj / ".dvc" / "cache" / "runs", ignore_errors=True)
    sh([str(BIN / "dvc"), "exp", "remove", "--all-commits"], proj, env, check=False)
    sh(
        [str(BIN / "dvc"), "exp", "run", "--queue", "-S", f"profile={env['BENCH_PROFILE']}", *sweep],
        proj,
        env,
    )
    load0 = os.getloadavg()
    started = time.monotonic()
    sh([str(BIN / "dvc"), "queue", "start", "-j", str(jobs)], proj, env)
    status = ""
    while True:
        status = sh([str(BIN / "dvc"), "queue", "status"], proj, env)
        if "Queued" not in status and "Running" not in status:
            break
        time.sleep(2)
    wall = time.monotonic() - started
    load1 = os.getloadavg()
    show = json.loads(sh([str(BIN / "dvc"), "exp", "show", "--json"], proj, env))
    points = points_of(show)
    for p in points.values():
        logs = sh([str(BIN / "dvc"), "queue", "logs", p["name"]], proj, env, check=False)
        p["stages_ran"] = sorted(set(re.findall(r"Running stage '([^']+)'", logs)))
        if p["error"]:
            p["log_tail"] = logs.strip().splitlines()[-5:]
            log.error("-j %d: point %s failed: %s", jobs, p["name"], " | ".join(p["log_tail"][-2:]))
    log.info("-j %d: %.1f s for %d points", jobs, wall, len(points))
    return {
        "jobs": jobs,
        "wall_s": wall,
        "status": status,
        "failed": sorted(k for k, p in points.items() if p["error"]),
        "loadavg_start": load0,
        "loadavg_end": load1,
        "points": points,
    }


def baseline_project(work: Path, profile: str, pipeline: str = "full") -> tuple[Path, dict[str, str], float]:
    """A fresh git + DVC copy of the pipeline in ``work/proj`` composed with ``profile`` (``minimal``:
    the sweep test's dvc.yaml), its ``dvc repro`` run and ``dvc.lock`` committed: DVC's experiments
    compare with HEAD, so without the commit every column would differ. Returns the project, the
    environment to run DVC in, and the baseline's wall time in seconds."""
    work.mkdir(parents=True, exist_ok=True)
    proj = copy_project(work / "proj")
    env = {
        **os.environ,
        **GIT_ENV,
        "PATH": f"{BIN}:{os.environ.get('PATH', '')}",
        "MLFLOW_TRACKING_URI": f"sqlite:///{work / 'mlflow.db'}",
        "BENCH_PROFILE": profile,
    }
    if pipeline == "minimal":
        from tests.measure.test_pipeline import _minimal_pipeline

        _minimal_pipeline(proj)
    config = proj / "conf" / "config.yaml"
    config.write_text(config.read_text().replace("  - profile: default\n", f"  - profile: {profile}\n"))
    sh([str(BIN / "edgeflow"), "config", "compose"], proj, env)
    sh(["git", "add", "-A"], proj, env)
    sh(["git", "commit", "-qm", f"{pipeline} pipeline, {profile} profile"], proj, env)
    started = time.monotonic()
    sh([str(BIN / "dvc"), "repro"], proj, env)
    baseline_s = time.monotonic() - started
    sh(["git", "add", "dvc.lock"], proj, env)
    sh(["git", "commit", "-qm", "baseline"], proj, env)
    log.info("baseline dvc repro: %.1f s", baseline_s)
    return proj, env, baseline_s


def compare(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Per point: how many metrics are equal, and each one that differs with both values."""
    out: dict[str, Any] = {}
    for key in sorted(set(a) | set(b)):
        ma, mb = a.get(key, {}).get("metrics", {}), b.get(key, {}).get("metrics", {})
        differ = {k: [ma.get(k), mb.get(k)] for k in sorted(set(ma) | set(mb)) if ma.get(k) != mb.get(k)}
        out[key] = {
            "equal": len(set(ma) & set(mb)) - len([k for k in differ if k in ma and k in mb]),
            "differ": differ,
        }
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="artifacts/bench/sweep.json")
    p.add_argument("--jobs", type=int, nargs="+", default=[2, 1], help="worker counts, in order")
    p.add_argument("--profile", default="smoke")
    p.add_argument(
        "--pipeline",
        choices=["full", "minimal"],
        default="full",
        help="full: the project's dvc.yaml (points rerun feasibility, eval, report); minimal: the sweep "
        "test's (a stand-in upstream, then the real fidelity/benchmark/feasibility stages)",
    )
    p.add_argument("--work-dir", default=None, help="keep the project here (default: a temp folder)")
    p.add_argument("--keep", action="store_true", help="do not delete the work folder")
    args = p.parse_args()
    setup_logging()
    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="edgeflow-sweep-"))
    proj, env, baseline_s = baseline_project(work, args.profile, args.pipeline)

    sweep = sweep_args(yaml.safe_load((proj / "params.yaml").read_text()))
    log.info("sweep: %s", " ".join(sweep))
    sweeps = {str(j): run_sweep(proj, env, j, sweep) for j in args.jobs}
    failed = {j: s["failed"] for j, s in sweeps.items() if s["failed"]}
    result: dict[str, Any] = {
        "benchmark": "sweep",
        "profile": args.profile,
        "pipeline": args.pipeline,
        "sweep": " ".join(sweep),
        "baseline_repro_s": baseline_s,
        "sweeps": sweeps,
        "host": host_info(),
        "versions": package_versions(),
    }
    if failed:
        result["failed_points"] = failed
    elif "1" in sweeps and "2" in sweeps:
        result["speedup_j2_vs_j1"] = sweeps["1"]["wall_s"] / sweeps["2"]["wall_s"]
        result["same_results"] = compare(sweeps["1"]["points"], sweeps["2"]["points"])
    write_json(Path(args.out), result)
    print(args.out)
    if not args.keep and not args.work_dir:
        shutil.rmtree(work, ignore_errors=True)
    if failed:
        sys.exit(f"bench_sweep: sweep points failed ({failed}); see {args.out} for their logs")


if __name__ == "__main__":
    main()
