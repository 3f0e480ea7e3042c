"""Acceptance numbers of remote execution (issue 8), JSON out:

- ``cuts``: N runs of the test stage ``remote-echo`` through a real loopback sshd into the Python 3.10
  device venv, each with one connection cut injected mid-send, mid-run or mid-fetch (round robin;
  every fourth one kills the sshd daemon itself and restarts it 1 s later). Each run must either
  complete (outputs verified against the device's manifest and byte-identical to the input) or fail
  with one clear line; partial outputs (an out that fails its manifest, or anything left in artifacts/
  beside it) are counted.
- ``device_env``: install size of the device venv and the import time of the device runtime on 3.10.
- ``overhead``: wall time of an uncut remote run vs the same stage run locally.

    .venv/bin/python scripts/device/bench_remote.py --cuts 20 --out artifacts/bench/remote.json
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from tests.remote.conftest import DEVICE_ENV, EchoProject, device_section  # noqa: E402
from tests.remote.test_faults import Cutter, partial_blob, partial_fetch, stage_running  # noqa: E402

from edgeflow.core.artifacts import verify_manifest, write_json  # noqa: E402
from edgeflow.core.logging import setup_logging  # noqa: E402
from edgeflow.remote.testing import LoopbackSshd  # noqa: E402

log = logging.getLogger("bench_remote")
PHASES = ("send", "run", "fetch")


def one_cut(i: int, sshd: LoopbackSshd, root: Path, venv: Path, python: str) -> dict:
    phase = PHASES[i % 3]
    kill_daemon = i % 4 == 3
    data = os.urandom(16_000_000 if phase == "send" else 200_000)
    proj = EchoProject(root / f"cut{i:02d}", device_section(sshd, root / "device-work", venv, python), data)
    proj.write_params(payload_mb=8.0 if phase == "fetch" else 0.1, sleep_s=1.0 if phase == "run" else 0.0)
    when = {
        "send": partial_blob(root / "device-work"),
        "run": stage_running(root / "device-work"),
        "fetch": partial_fetch(proj.root / "artifacts"),
    }[phase]
    cutter = Cutter(sshd, when, kill_daemon_s=1.0 if kill_daemon else None)
    started = time.monotonic()
    cutter.start()
    try:
        proc = proj.run(timeout=600)
    finally:
        cutter.stop.set()
        cutter.join(timeout=30)
        if sshd.proc is None:
            sshd.start()
    wall = time.monotonic() - started
    out_ok = (
        proj.out.is_dir() and verify_manifest(proj.out) == [] and (proj.out / "copy.bin").read_bytes() == data
    )
    partial = (proj.out.exists() and not out_ok) or bool(proj.leftovers())
    last = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
    if proc.returncode == 0 and out_ok:
        outcome = "completed"
    elif proc.returncode != 0 and ": error: " in last and not proj.out.exists():
        outcome = "failed_clearly"
    else:
        outcome = "bad"
    rec = {
        "run": i,
        "phase": phase,
        "cut": "sshd killed + restarted" if kill_daemon else "sessions killed",
        "cut_fired": cutter.fired.is_set(),
        "returncode": proc.returncode,
        "outcome": outcome,
        "partial_output": partial,
        "retries": proc.stderr.count("; retry "),
        "wall_s": round(wall, 2),
    }
    if outcome != "completed":
        rec["error"] = last[:300]
    log.info(
        "cut %02d %-5s %-24s → %s (%d retries, %.1f s)", i, phase, rec["cut"], outcome, rec["retries"], wall
    )
    return rec


def device_env(venv: Path, repeats: int) -> dict:
    py = str(venv / "bin" / "python")
    size = sum(p.stat().st_size for p in venv.rglob("*") if p.is_file() and not p.is_symlink())
    code = (
        "import time; t = time.perf_counter(); import edgeflow.stage, edgeflow.engines, onnxruntime, numpy; "
        "print(time.perf_counter() - t)"
    )
    runtime = [float(subprocess.check_output([py, "-c", code], text=True)) for _ in range(repeats)]
    bare = []
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run([py, "-c", "pass"], check=True)
        bare.append(time.perf_counter() - t)
    no_torch = subprocess.run([py, "-c", "import torch"], capture_output=True).returncode != 0
    no_lerobot = subprocess.run([py, "-c", "import lerobot"], capture_output=True).returncode != 0
    setup = (
        json.loads((venv / "edgeflow-device-env.json").read_text())
        if (venv / "edgeflow-device-env.json").exists()
        else {}
    )
    return {
        "python": subprocess.check_output(
            [py, "-c", "import platform; print(platform.python_version())"], text=True
        ).strip(),
        "install_bytes": size,
        "install_mb": round(size / 1e6, 1),
        "import_runtime_s_median": round(statistics.median(runtime), 3),
        "import_runtime_s_all": [round(x, 3) for x in runtime],
        "import_modules": "edgeflow.stage, edgeflow.engines, onnxruntime, numpy",
        "interpreter_start_s_median": round(statistics.median(bare), 3),
        "torch_absent": no_torch,
        "lerobot_absent": no_lerobot,
        "setup_s": setup.get("setup_s"),
        "packages": setup.get("packages"),
    }


def overhead(sshd: LoopbackSshd, root: Path, venv: Path, python: str, repeats: int) -> dict:
    remote, local = [], []
    for i in range(repeats):
        data = os.urandom(1_000_000)
        for kind, sink in (("ssh", remote), ("local", local)):
            dev = device_section(sshd, root / "ovh-work", venv, python)
            dev["kind"] = kind
            proj = EchoProject(root / f"ovh-{kind}-{i}", dev, data)
            t = time.monotonic()
            assert proj.run().returncode == 0
            sink.append(time.monotonic() - t)
    return {
        "remote_run_s_median": round(statistics.median(remote), 2),
        "local_run_s_median": round(statistics.median(local), 2),
        "remote_overhead_s_median": round(statistics.median(remote) - statistics.median(local), 2),
        "repeats": repeats,
        "note": "stage script wall time incl. DVC index + ssh steps; 1 MB input, 0.1 MB payload",
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cuts", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, default=REPO / "artifacts/bench/remote.json")
    args = p.parse_args()
    setup_logging()
    venv = DEVICE_ENV / "venv"
    python = str((DEVICE_ENV / "python").resolve())
    if not (venv / "bin" / "python").exists():
        raise SystemExit("no device venv: run `make device-env` first")
    with tempfile.TemporaryDirectory(prefix="edgeflow-bench-remote-") as tmp:
        root = Path(tmp)
        with LoopbackSshd(root / "sshd") as sshd:
            started = time.monotonic()
            cuts = [one_cut(i, sshd, root, venv, python) for i in range(args.cuts)]
            cuts_s = time.monotonic() - started
            ovh = overhead(sshd, root, venv, python, args.repeats)
    result = {
        "cuts": {
            "n": len(cuts),
            "fired": sum(c["cut_fired"] for c in cuts),
            "completed": sum(c["outcome"] == "completed" for c in cuts),
            "failed_clearly": sum(c["outcome"] == "failed_clearly" for c in cuts),
            "bad": sum(c["outcome"] == "bad" for c in cuts),
            "partial_outputs": sum(c["partial_output"] for c in cuts),
            "retries_total": sum(c["retries"] for c in cuts),
            "wall_s": round(cuts_s, 1),
            "runs": cuts,
        },
        "device_env": device_env(venv, args.repeats),
        "overhead": ovh,
        "targets": {"partial_outputs": 0, "bad": 0},
        "machine": {"cpu_count": os.cpu_count(), "loadavg_1m": os.getloadavg()[0]},
    }
    result["passed"] = result["cuts"]["partial_outputs"] == 0 and result["cuts"]["bad"] == 0
    write_json(args.out, result)
    summary = {k: v for k, v in result["cuts"].items() if k != "runs"}
    log.info("cuts: %s", summary)
    log.info("device env: %s", {k: v for k, v in result["device_env"].items() if k != "packages"})
    log.info("overhead: %s", ovh)
    log.info("wrote %s", args.out)
    sys.exit(0 if result["passed"] else 1)


if __name__ == "__main__":
    main()
