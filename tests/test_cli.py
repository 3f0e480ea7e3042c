"""`edgeflow --help` and every sub-command's help carry one example that the real parser accepts; a
mistyped verb names the nearest one."""

from __future__ import annotations

import pytest

from edgeflow.cli import build_parser
from edgeflow.cli_help import EXAMPLES, example_argv, walk
from tests.conftest import REPO, run_cmd


def test_every_command_has_an_example_that_parses():
    parser = build_parser()
    paths = [path for path, _ in walk(parser)]
    assert sorted(paths) == sorted(EXAMPLES), "commands without an example / examples without a command"
    for path, p in walk(parser):
        assert f"example:\n  edgeflow {EXAMPLES[path]}" in p.format_help(), path
        args = parser.parse_args(example_argv(path))  # raises SystemExit if the example drifted
        if path:
            assert getattr(args, "func", None) is not None or path in ("bench", "config", "device", "model")


@pytest.mark.parametrize(
    ("argv", "hint"),
    [(["deplyo"], "did you mean 'deploy'?"), (["bench", "infrence"], "did you mean 'inference'?")],
)
def test_unknown_verb_suggests_the_nearest(argv, hint):
    proc = run_cmd(["edgeflow", *argv], cwd=REPO, check=False)
    assert proc.returncode == 2 and hint in proc.stderr and "Traceback" not in proc.stderr


def test_stages_lists_the_stage_table_as_dvc_yaml_declares_it(tmp_path):
    import json
    import shlex

    import yaml

    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    proc = run_cmd(["edgeflow", "stages"], cwd=REPO)
    lines = proc.stdout.splitlines()
    assert lines[0].split() == ["stage", "module", "device", "reads", "matrix"]
    assert [line.split()[0] for line in lines[1:]] == list(dvc), "one line per dvc.yaml stage, in its order"
    for line, stage in zip(lines[1:], dvc.values(), strict=True):
        words = line.split()
        module = shlex.split(stage["cmd"])[2]  # python -m <module> [${item.…}]
        sections = [p for p in stage["params"] if isinstance(p, str)]
        assert words[1] == module, line
        assert words[2] == ("yes" if "device" in sections else "no"), line
        assert sorted(words[3 : 3 + len(sections)]) == sorted(sections), line
        matrix = "; ".join(f"{k}: {' '.join(v)}" for k, v in stage.get("matrix", {}).items())
        assert " ".join(words[3 + len(sections) :]) == matrix, line

    rows = json.loads(run_cmd(["edgeflow", "stages", "--json"], cwd=REPO).stdout)
    by_name = {r["stage"]: r for r in rows}
    assert by_name["build-engine"]["device_bound"] is True and by_name["select"]["device_bound"] is False
    assert by_name["build-engine"]["matrix"] == {"precision": dvc["build-engine"]["matrix"]["precision"]}
    assert by_name["eval"]["matrix"] == {}

    help_text = run_cmd(["edgeflow", "stages", "--help"], cwd=REPO).stdout
    assert "device-bound" in help_text and "--dvc-yaml" in help_text and "--json" in help_text

    # Outside a checkout the table still lists, without matrix items; a named file that is missing is
    # a one-line error.
    away = run_cmd(["edgeflow", "stages"], cwd=tmp_path)
    assert "edgeflow.training.stages.train" in away.stdout and "matrix items not shown" in away.stderr
    bad = run_cmd(["edgeflow", "stages", "--dvc-yaml", "nope.yaml"], cwd=tmp_path, check=False)
    assert bad.returncode == 2 and "nope.yaml" in bad.stderr and "Traceback" not in bad.stderr
