"""``edgeflow exp show`` on a reference run's numbers, for results/ecosystem/ (2-core host; no pipeline runs).

    .venv/bin/python scripts/ecosystem_exp_show.py results/reference/reference-small OUT.txt

Copies the pipeline into a fresh git + DVC repo (tests/conftest.py's ``copy_project``), composes the
published run's profile, writes each stage's ``headline.json`` from the published ``metrics.json``
with the pipeline's own selection (:func:`edgeflow.tracking.headline.headline_metrics`), and captures
``edgeflow exp show`` beside the width of plain ``dvc exp show`` on the same workspace.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(published: str, out: str) -> int:
    import tempfile

    from tests.conftest import copy_project

    from edgeflow.tracking.headline import HEADLINE_FILE, headline_metrics
    from edgeflow.tracking.run import _flatten

    pub = (REPO / published).resolve()
    profile = pub.name
    env = {**os.environ, "PATH": f"{REPO / '.venv' / 'bin'}:{os.environ['PATH']}", "COLUMNS": "4000"}
    env |= {k: "t" for k in ("GIT_AUTHOR_NAME", "GIT_COMMITTER_NAME")}
    env |= {k: "t@t" for k in ("GIT_AUTHOR_EMAIL", "GIT_COMMITTER_EMAIL")}
    with tempfile.TemporaryDirectory() as tmp:
        proj = copy_project(Path(tmp) / "proj")

        def sh(*args: str) -> str:
            return subprocess.run(args, cwd=proj, env=env, capture_output=True, text=True, check=True).stdout

        for m in sorted(pub.rglob("metrics.json")):
            rel = m.parent.relative_to(pub)
            if rel.parts[0] == "report":
                continue
            stage = rel.parts[0] + (f"@{rel.parts[1]}" if len(rel.parts) > 1 else "")
            flat = {
                k: v for k, v in _flatten(json.loads(m.read_text())).items() if isinstance(v, (int, float))
            }
            nested: dict = {}
            for key, value in headline_metrics(stage, flat).items():
                node = nested
                *parents, leaf = key.split(".")
                for p in parents:
                    node = node.setdefault(p, {})
                node[leaf] = value
            if nested:
                (proj / "artifacts" / rel).mkdir(parents=True, exist_ok=True)
                (proj / "artifacts" / rel / HEADLINE_FILE).write_text(json.dumps(nested))
        sh("edgeflow", "config", "compose", f"profile={profile}")
        sh("git", "commit", "-qam", f"{profile} params")
        headline = sh("edgeflow", "exp", "show").rstrip()
        plain = sh("dvc", "exp", "show", "--no-pager").splitlines()
    text = (
        f"# {published}: its stage metrics as the workspace's headline.json files, in a fresh copy of the\n"
        f"# pipeline composed with profile={profile} (scripts/ecosystem_exp_show.py). Measured on the\n"
        "# reference host (2-core Intel x86_64 with AMX); captured on the 2-core AMD EPYC host.\n\n"
        f"$ edgeflow exp show      # {max(len(x) for x in headline.splitlines())} columns\n{headline}\n\n"
        f"# the same workspace, plain `dvc exp show` (COLUMNS=4000): {max(len(x) for x in plain)} columns "
        f"x {len(plain)} lines\n"
    )
    Path(out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
