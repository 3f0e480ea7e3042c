"""A bad value costs nothing: `edgeflow config compose` refuses to write an invalid params.yaml,
`edgeflow config check` (the first step of `make run`) refuses an invalid one before DVC deletes any
output, and a `paths.artifacts` that dvc.yaml does not follow is refused."""

from __future__ import annotations

import shutil
import subprocess

import pytest
import yaml

from edgeflow.core.errors import ConfigError
from edgeflow.params.compose import check_artifacts_root, compose_params, validate_params
from tests.conftest import REPO, VENV_BIN


def edgeflow(args, cwd):
    return subprocess.run(
        [str(VENV_BIN / "edgeflow"), *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )


@pytest.fixture
def repo_copy(tmp_path):
    for name in ("conf", "dvc.yaml", "params.yaml"):
        src = REPO / name
        (shutil.copytree if src.is_dir() else shutil.copy2)(src, tmp_path / name)
    return tmp_path


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("control.safety.joint_margin_fraction=inf", "joint_margin_fraction must be in [0, 1], got inf"),
        ("control.camera_timeout_s=inf", "camera_timeout_s must be a finite number"),
        ("device.stage_timeout_s=inf", "stage_timeout_s must be a finite number"),
        ("collect.episodes=-1", "episodes must be > 0"),
        ("paths.artifacts=elsewhere", "dvc.yaml's outputs live under artifacts/"),
    ],
)
def test_compose_refuses_to_write_an_invalid_params_yaml(repo_copy, override, message):
    before = (repo_copy / "params.yaml").read_bytes()
    proc = edgeflow(["config", "compose", override], repo_copy)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "(read by stage" in lines[0] or "paths.artifacts" in lines[0]
    assert (repo_copy / "params.yaml").read_bytes() == before
    assert not list(repo_copy.glob(".params.yaml.tmp-*"))


def test_config_check_validates_a_hand_edited_params_yaml(repo_copy):
    assert edgeflow(["config", "check"], repo_copy).returncode == 0
    params = yaml.safe_load((repo_copy / "params.yaml").read_text())
    params["control"]["safety"]["max_joint_speed_fraction_per_s"] = float("inf")
    (repo_copy / "params.yaml").write_text(yaml.safe_dump(params))
    proc = edgeflow(["config", "check"], repo_copy)
    assert proc.returncode == 2 and "max_joint_speed_fraction_per_s must be in" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def make_config(cwd):
    """`make run`'s config step, the real target (`setup` taken as done: the venv is this one)."""
    return subprocess.run(
        ["make", "-s", "-f", str(REPO / "Makefile"), "-o", "setup", "config", f"VENV={VENV_BIN.parent}"],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_make_run_checks_the_config_before_dvc_repro(repo_copy):
    run = (REPO / "Makefile").read_text().split("\nrun:")[1].split("\n\n")[0]
    assert run.split("##")[0].split() == ["config"], "make run starts with make config"
    assert "$(BIN)/dvc repro" in run
    # A hand-edited params.yaml is kept: one line names the keys that differ, then it is checked as is.
    params = yaml.safe_load((repo_copy / "params.yaml").read_text())
    params["collect"]["episodes"] = 7
    (repo_copy / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    edited = (repo_copy / "params.yaml").read_bytes()
    proc = make_config(repo_copy)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[0].startswith("params.yaml differs from conf/'s composition at collect.episodes;"), lines
    assert "edgeflow config compose" in lines[0] and lines[1] == "params.yaml: valid for every stage"
    assert (repo_copy / "params.yaml").read_bytes() == edited
    # A bad hand edit fails there, in one line, before any dvc repro; the file stays as the user wrote it.
    params["collect"]["episodes"] = -1
    (repo_copy / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    edited = (repo_copy / "params.yaml").read_bytes()
    proc = make_config(repo_copy)
    assert proc.returncode != 0 and "episodes must be > 0" in proc.stderr
    assert (repo_copy / "params.yaml").read_bytes() == edited
    # No params.yaml: composed from conf/.
    (repo_copy / "params.yaml").unlink()
    proc = make_config(repo_copy)
    assert proc.returncode == 0, proc.stderr
    assert (repo_copy / "params.yaml").read_bytes() == (REPO / "params.yaml").read_bytes()


def test_paths_artifacts_must_be_where_dvc_yaml_puts_outputs():
    params = yaml.safe_load(compose_params(["profile=smoke"], conf_dir=REPO / "conf"))
    check_artifacts_root(params, REPO / "dvc.yaml")  # the default is fine
    for same in ("./artifacts", "artifacts/", str(REPO / "artifacts")):  # and its other spellings
        params["paths"]["artifacts"] = same
        check_artifacts_root(params, REPO / "dvc.yaml")
    params["paths"]["artifacts"] = "/somewhere/else"
    with pytest.raises(ConfigError, match="valid: artifacts"):
        check_artifacts_root(params, REPO / "dvc.yaml")
    validate_params(params, dvc_yaml=None)  # the library (tests, tools) may still point elsewhere


def test_config_check_validates_dvc_exp_run_overrides_without_writing(repo_copy):
    before = (repo_copy / "params.yaml").read_bytes()
    proc = edgeflow(["config", "check", "collect.episodes=-1"], repo_copy)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "episodes must be > 0" in lines[0], proc.stderr
    proc = edgeflow(["config", "check", "collect.episodes=30"], repo_copy)
    assert proc.returncode == 0 and "valid for every stage" in proc.stdout, proc.stderr
    assert (repo_copy / "params.yaml").read_bytes() == before


def test_a_bad_dvc_exp_run_value_loses_the_output_until_recompose_and_checkout(tmp_path):
    """The documented limitation (README "Profiles and parameters"): DVC composes `-S` itself and
    removes the stage's output before the stage refuses the value; `edgeflow config compose` and
    `dvc checkout` bring both back."""
    from tests.conftest import copy_project, run_cmd

    proj = copy_project(tmp_path / "proj")
    # One stage whose command validates the params as a stage does at its start, then writes.
    (proj / "dvc.yaml").write_text(
        "stages:\n  collect:\n    cmd: edgeflow config check && mkdir -p artifacts/collect"
        " && echo v1 > artifacts/collect/out.txt\n    params: [collect]\n    outs: [artifacts/collect]\n"
    )
    run_cmd(["dvc", "repro", "-q"], proj)
    run_cmd(["git", "add", "-A"], proj)
    run_cmd(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "run"], proj)
    bad = run_cmd(["dvc", "exp", "run", "-S", "collect.episodes=-1"], proj, check=False)
    assert "episodes must be > 0" in bad.stdout + bad.stderr
    assert not (proj / "artifacts/collect").exists()  # DVC removed it before the stage refused
    assert "episodes: -1" in (proj / "params.yaml").read_text()
    run_cmd(["edgeflow", "config", "compose"], proj)
    run_cmd(["dvc", "checkout"], proj)
    assert (proj / "artifacts/collect/out.txt").read_text() == "v1\n"
    assert run_cmd(["dvc", "status", "-q"], proj, check=False).returncode == 0


POLICY_EDITS = [
    (
        ("policy", "act", "batch_size", 0),
        "policy.act: batch_size must be > 0, got 0 (read by stage train@act)",
    ),
    (
        ("policy", "act", "dropout", 2.0),
        "policy.act: dropout must be in [0, 1), got 2.0 (read by stage train@act)",
    ),
    (("policy", "act", "lr", float("inf")), "policy.act: lr must be a finite number"),
    (("policy", "diffusion", "weight_decay", -1.0), "policy.diffusion: weight_decay must be in [0, 1]"),
    (("policy", "diffusion", "lr", 5.0), "policy.diffusion: lr must be in (0, 1], got 5.0"),
    (("policy", "diffusion", "warmup_steps", -1), "warmup_steps must be >= 0"),
    (("policy", "act", "n_heads", 7), "n_heads (7) must divide dim_model"),
    (("policy", "act", "bogus", 1), "policy.act.bogus: unknown key"),
    (("policy", "acts", {}), "policy.acts: not a policy edgeflow trains; valid: act, diffusion"),
    (
        ("precision", "name", "int3"),
        "precision.name: 'int3' is not a valid choice; valid: fp32, fp16, bf16, int8",
    ),
    (("contorl", {"rate_hz": 10}), "contorl: a section no stage reads (a typo?)"),
]


def _edited(params, edit):
    *where, key, value = edit
    node = params
    for k in where:
        node = node[k]
    node[key] = value
    return params


def test_every_section_is_validated_policy_and_precision_included():
    committed = yaml.safe_load((REPO / "params.yaml").read_text())
    validate_params(committed, None)  # what is committed passes
    for edit, message in POLICY_EDITS:
        params = _edited(yaml.safe_load((REPO / "params.yaml").read_text()), edit)
        with pytest.raises(ConfigError) as info:
            validate_params(params, None)
        assert message in str(info.value) and "\n" not in str(info.value), (edit, str(info.value))


def test_config_check_and_compose_refuse_a_bad_policy_value_before_dvc_runs(repo_copy):
    before = (repo_copy / "params.yaml").read_bytes()
    for argv in (
        ["config", "compose", "policy.act.dropout=2.0"],
        ["config", "check", "policy.act.dropout=2.0"],
    ):
        proc = edgeflow(argv, repo_copy)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, proc.stderr
        assert "dropout must be in [0, 1), got 2.0 (read by stage train@act)" in lines[0]
    assert (repo_copy / "params.yaml").read_bytes() == before
    # A hand-edited params.yaml (what `make run` checks before dvc repro).
    (repo_copy / "params.yaml").write_text(
        yaml.safe_dump(_edited(yaml.safe_load(before), ("policy", "act", "batch_size", 0)))
    )
    proc = edgeflow(["config", "check"], repo_copy)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "batch_size must be > 0" in lines[0], proc.stderr


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        # Every step's reward is >= 0, so -1 (or 0) counted every episode as a success (eval: 100 %).
        (("task", "success_reward", -1.0), "task: success_reward must be > 0, got -1.0"),
        (("task", "success_reward", 0.0), "task: success_reward must be > 0"),
        (("task", "success_reward", 5.0), "success_reward must be <= 4 in the ALOHA sim"),
        # Refused only when the simulator started, before.
        (("task", "sim_fps", 0), "task: sim_fps must be in [1, 1000], got 0"),
        (("task", "sim_fps", -50), "task: sim_fps must be in [1, 1000], got -50"),
        (("task", "sim_fps", 25), "sim_fps must be 50 in the ALOHA sim"),
        (("report", "plot_dpi", 100000), "report: plot_dpi must be in [50, 600], got 100000"),
        (("device", "stage_timeout_s", 0.001), "device: stage_timeout_s must be in [1, 604800], got 0.001"),
        (("device", "orphan_timeout_s", 0.5), "device: orphan_timeout_s must be in [1, 86400], got 0.5"),
    ],
)
def test_values_that_make_no_physical_sense_are_refused_at_config_check(edit, message):
    params = _edited(yaml.safe_load((REPO / "params.yaml").read_text()), edit)
    with pytest.raises(ConfigError) as info:
        validate_params(params, None)
    assert message in str(info.value) and "(read by stage" in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("override", "fps"),
    [("control.rate_hz=20", 10), ("profile=smoke control.rate_hz=10", 50)],
)
def test_config_check_refuses_a_control_rate_other_than_the_tasks_record_rate(repo_copy, override, fps):
    proc = edgeflow(["config", "check", *override.split()], repo_copy)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert f"differs from task.record_fps={fps}" in lines[0] and "(read by stage eval)" in lines[0]
    # Consistent rates pass: the loop follows the task's rate unless told otherwise.
    ok = edgeflow(["config", "check", "task.record_fps=50"], repo_copy)
    assert ok.returncode == 0, ok.stderr
