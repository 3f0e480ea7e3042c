"""Publish a reference run's small outputs into ``results/reference/<profile>/`` (committed to git).

Copies, from an artifacts root, what a reader needs to check every number without re-running:
the stages' metrics and result JSON, the eval's trial records and tables, the report (HTML,
Markdown, plots, series), and ``videos_per_condition`` videos of each eval condition; never
datasets, checkpoints or engines (``weights.md`` says how to get those back). ``published.json``
lists every file with its sha256 and the source stage output's manifest hash, so a copy that
drifts from its artifacts is detectable.

``python -m edgeflow.reference.publish --artifacts artifacts --out results/reference/reference-cpu``
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

from edgeflow.core.artifacts import sha256_file
from edgeflow.core.errors import DataError

# (stage folder glob, file globs) copied as they are.
SMALL_FILES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("collect", ("metrics.json", "attempts.json")),
    ("dataset", ("metrics.json", "split.json", "stats.json", "card.md")),
    ("train/*", ("train.json", "loss.csv", "metrics.json")),
    ("select", ("selected.json", "eval_*.json", "metrics.json")),
    ("export-onnx", ("metrics.json", "*.json")),
    ("calibrate", ("metrics.json",)),
    ("build-engine/*", ("engine.json", "layers.json", "metrics.json")),
    ("fidelity-golden", ("metrics.json",)),
    ("fidelity/*", ("fidelity.json", "metrics.json")),
    ("benchmark/*", ("benchmark.json", "metrics.json")),
    ("feasibility", ("feasibility.json", "metrics.json", "*.md")),
    ("camera-bench/*", ("metrics.json",)),
    (
        "eval",
        ("summary.json", "table.md", "trials.csv", "trials.jsonl", "lerobot_client.json", "metrics.json"),
    ),
    (
        "report",
        ("report.html", "report.md", "recommendation.json", "metrics.json", "plots/*.png", "series/*.csv"),
    ),
)
MAX_FILE_BYTES = 5 * 2**20


def _git_commit(cwd: Path) -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


def publish(artifacts: str | Path, out: str | Path, videos_per_condition: int = 2) -> dict:
    """Copy the small outputs under ``artifacts`` into ``out`` (replaced); returns the index."""
    artifacts, out = Path(artifacts), Path(out)
    if not (artifacts / "eval" / "summary.json").is_file():
        raise DataError(f"{artifacts}: no eval/summary.json; run the pipeline (dvc repro) before publishing")
    tmp = out.with_name(f".{out.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    files: dict[str, dict] = {}

    def copy(src: Path) -> None:
        rel = src.relative_to(artifacts)
        if src.stat().st_size > MAX_FILE_BYTES:
            return
        dest = tmp / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dest)
        files[rel.as_posix()] = {"bytes": src.stat().st_size, "sha256": sha256_file(src)}

    for folder_glob, globs in SMALL_FILES:
        for folder in sorted(artifacts.glob(folder_glob)):
            if not folder.is_dir() or folder.name == "checkpoints":
                continue
            for g in globs:
                for f in sorted(folder.glob(g)):
                    if f.is_file():
                        copy(f)
    summary = json.loads((artifacts / "eval" / "summary.json").read_text())
    for cond in summary.get("conditions", {}):
        for video in sorted((artifacts / "eval" / cond / "videos").glob("*.mp4"))[:videos_per_condition]:
            copy(video)
    manifests = {}
    for m in sorted(artifacts.rglob("manifest.json")):
        if "checkpoints" not in m.parts:
            manifests[m.parent.relative_to(artifacts).as_posix()] = sha256_file(m)
    index = {
        "artifacts": str(artifacts),
        "git_commit": _git_commit(artifacts.parent),
        "files": files,
        "stage_manifests_sha256": manifests,
    }
    (tmp / "published.json").write_text(json.dumps(index, indent=1) + "\n")
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp.rename(out)
    return index


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m edgeflow.reference.publish", description=__doc__.splitlines()[0]
    )
    p.add_argument("--artifacts", default="artifacts")
    p.add_argument("--out", required=True)
    p.add_argument("--videos-per-condition", type=int, default=2)
    a = p.parse_args(argv)
    try:
        index = publish(a.artifacts, a.out, a.videos_per_condition)
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    total = sum(f["bytes"] for f in index["files"].values())
    print(f"published {len(index['files'])} files ({total / 2**20:.1f} MiB) -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
