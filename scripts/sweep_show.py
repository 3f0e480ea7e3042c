"""What `dvc exp show --only-changed` shows for a 3x3 sweep (issue 17): the real pipeline, a fresh git +
DVC copy composed with ``--profile`` (smoke by default), a baseline ``dvc repro``, then the points of
``-S precision=fp32,bf16,int8 -S control.n_action_steps=1,2,K`` (K the longest chunk every evaluated
policy executes: 4 on smoke) queued on the committed baseline and run by ``dvc queue start -j 2``. The table is captured with
an unlimited terminal width (``COLUMNS=1024``), so its width is the table's own, and written with its
size to ``--out`` (text) — the number a user compares with their screen.

    .venv/bin/python scripts/sweep_show.py --out results/ecosystem/dvc-exp-show-3x3-smoke.txt
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

from bench_sweep import baseline_project, longest_common_chunk, sh  # noqa: E402

BIN = Path(sys.executable).parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="text file for the captured table")
    ap.add_argument("--profile", default="smoke")
    ap.add_argument("--work-dir", default=None, help="keep the project here (default: a temp folder)")
    args = ap.parse_args()
    work = Path(args.work_dir or tempfile.mkdtemp(prefix="edgeflow-show-"))
    proj, env, baseline_s = baseline_project(work, args.profile)
    print(f"baseline dvc repro: {baseline_s:.0f} s", flush=True)
    import yaml

    k = longest_common_chunk(yaml.safe_load((proj / "params.yaml").read_text()))
    steps = ",".join(str(s) for s in sorted({1, 2, k}))
    sh(
        [
            str(BIN / "dvc"),
            "exp",
            "run",
            "--queue",
            "-S",
            "precision=fp32,bf16,int8",
            "-S",
            f"control.n_action_steps={steps}",
        ],
        proj,
        env,
    )
    t0 = time.monotonic()
    sh([str(BIN / "dvc"), "queue", "start", "-j", "2"], proj, env)
    while "Running" in (s := sh([str(BIN / "dvc"), "queue", "status"], proj, env)) or "Queued" in s:
        time.sleep(5)
    print(f"sweep: {time.monotonic() - t0:.0f} s\n{s}", flush=True)
    table = sh(
        [str(BIN / "dvc"), "exp", "show", "--only-changed", "--no-pager"], proj, {**env, "COLUMNS": "1024"}
    )
    lines = [ln.rstrip() for ln in table.splitlines()]
    width = max(len(ln) for ln in lines)
    head = (
        f"$ dvc exp show --only-changed   # 3x3 sweep, profile {args.profile}: "
        f"{width} columns x {len(lines)} lines\n"
    )
    Path(args.out).write_text(head + "\n".join(lines) + "\n")
    print(head + "\n".join(lines))
    if "Failed" in s:
        sys.exit("a sweep point failed: see dvc queue status above")


if __name__ == "__main__":
    main()
