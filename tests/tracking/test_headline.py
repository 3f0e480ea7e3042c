"""The headline metrics DVC shows: declared in dvc.yaml for exactly the stages that write them, unique
across the pipeline and never a params.yaml key (DVC would prefix either with a file path): a few per
stage execution and one per eval condition, for every profile."""

from __future__ import annotations

import itertools
import re

import pytest
import yaml

from edgeflow.params.compose import compose_params
from edgeflow.tracking.headline import HEADLINE, HEADLINE_FILE, headline_metrics
from tests.conftest import REPO


def _flat(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}"


def test_dvc_yaml_declares_each_headline_file_and_nothing_else():
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())
    expected = []
    for name, st in dvc["stages"].items():
        if name not in HEADLINE:
            continue
        matrix = st.get("matrix") or {}
        items = ["/".join(map(str, c)) for c in itertools.product(*matrix.values())] if matrix else [""]
        stage_dir = f"artifacts/{name}"
        expected += [f"{stage_dir}/{i}/{HEADLINE_FILE}".replace("//", "/") for i in items]
    assert sorted(dvc["metrics"]) == sorted(expected)


PROFILES = sorted(p.stem for p in (REPO / "conf" / "profile").glob("*.yaml"))
# One headline.json is one row of `dvc metrics show`; the keys it holds that do not scale with the
# config (a policy's or an eval condition's key is one each) stay this few per row and in all.
MAX_FIXED_PER_FILE = 2
FIXED_RANGE = (20, 40)


def _headline_keys(conditions, policies):
    """(fixed, scaled): stage execution -> its headline keys that do not / do scale with the config
    (one per eval condition or train policy), as headline_metrics names them."""
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    fixed: dict[str, list[str]] = {}
    scaled: dict[str, list[str]] = {}
    for stage, pairs in HEADLINE.items():
        matrix = dvc[stage].get("matrix") or {}
        items = [str(v[0]) for v in itertools.product(*matrix.values())] if matrix else [""]
        for item, (source, _) in itertools.product(items, pairs):
            stars = conditions if source.startswith("eval.") else policies
            flat = {source.replace("*", s): 1.0 for s in stars}
            name = f"{stage}@{item}" if item else stage
            got = list(headline_metrics(name, flat))
            if "*" in source:
                assert len(got) == len(stars), (name, source, got)  # one key per condition / policy
                scaled.setdefault(name, []).extend(got)
            else:
                fixed.setdefault(name, []).extend(got)
    return fixed, scaled


def _policies():
    return [
        str(p) for p in yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]["train"]["matrix"]["policy"]
    ]


@pytest.mark.parametrize("profile", PROFILES)
def test_headline_keys_are_unique_few_and_not_params(profile):
    """For each profile's composed params: keys unique, none a params key, at most two per stage
    execution plus exactly one per train policy (select) and per eval condition (eval)."""
    params_doc = yaml.safe_load(compose_params([f"profile={profile}"], conf_dir=REPO / "conf"))
    params = set(_flat(params_doc))
    conditions, policies = list(params_doc["eval"]["conditions"]), _policies()
    fixed, scaled = _headline_keys(conditions, policies)
    keys = [k for per in (fixed, scaled) for ks in per.values() for k in ks]
    assert len(keys) == len(set(keys)), "two stages write the same headline key"
    assert not set(keys) & params, set(keys) & params
    assert sorted(scaled["eval"]) == sorted(f"eval.{c}.success_rate" for c in conditions)
    assert len(scaled["select"]) == len(policies)
    wide = {n: ks for n, ks in fixed.items() if len(ks) > MAX_FIXED_PER_FILE}
    assert not wide, wide
    n_fixed = sum(map(len, fixed.values()))
    assert FIXED_RANGE[0] <= n_fixed <= FIXED_RANGE[1], n_fixed
    assert len(keys) == n_fixed + len(conditions) + len(policies)


def test_readme_sweep_keeps_the_swept_params_and_the_deployed_point_metrics():
    """README's `dvc exp show --keep REGEX`: DVC keeps the columns the regex matches from their start
    (re.match; a column is a params.yaml key or a headline key, both unique): exactly the two swept
    params and the deployed point's headline metrics, each alternative matching a column."""
    (keep,) = re.findall(r"--keep '([^']+)'", (REPO / "README.md").read_text(encoding="utf-8"))
    params_doc = yaml.safe_load((REPO / "params.yaml").read_text())
    fixed, scaled = _headline_keys(list(params_doc["eval"]["conditions"]), _policies())
    columns = set(_flat(params_doc)) | {k for per in (fixed, scaled) for ks in per.values() for k in ks}
    columns.add("Experiment")  # DVC's own first column, which --drop '.*' would drop too
    for alt in keep.split("|"):
        assert any(re.match(alt, c) for c in columns), f"--keep {alt!r} matches no column"
    kept = {c for c in columns if re.match(keep, c)}
    assert kept == {
        "Experiment",
        "precision.name",
        "control.n_action_steps",
        "feasibility.duty_cycle",
        "feasibility.verdict_code",
    }


def test_headline_selects_and_renames_by_item_and_wildcard():
    flat = {
        "benchmark.engine.p50_ms": 3.0,
        "benchmark.eager.p50_ms": 9.0,
        "benchmark.engine.speedup_vs_eager": 3.0,
    }
    assert headline_metrics("benchmark@int8", flat) == {
        "benchmark.int8.p50_ms": 3.0,
        "benchmark.int8.speedup_vs_eager": 3.0,
    }
    ev = {"eval.engine_int8.success_rate": 0.5, "eval.engine_int8.trials": 10, "eval.a.b.success_rate": 1}
    assert headline_metrics("eval", ev) == {"eval.engine_int8.success_rate": 0.5}
    assert headline_metrics("dataset", {"dataset.frames": 1}) == {}


def test_plot_titles_survive_dvc_plots_html():
    """`dvc plots show` writes each title into a JavaScript string: a quote in it leaves the plot blank."""
    for plot in yaml.safe_load((REPO / "dvc.yaml").read_text())["plots"]:
        (title,) = plot
        assert not set(title) & set("'\"\\`"), title


def test_dvc_plots_draws_the_loss_curves_on_a_log_axis(project):
    """Through DVC itself (``dvc plots show --json`` in a copy of the pipeline): the loss plot's
    template is the project's log-scale one, so ACT's and Diffusion Policy's losses both read."""
    import json

    from tests.conftest import run_cmd

    for policy, scale in (("act", 1.0), ("diffusion", 0.01)):
        path = project / "artifacts" / "train" / policy / "loss.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("step,loss\n" + "".join(f"{s},{scale / (1 + s)}\n" for s in range(0, 100, 10)))
    out = run_cmd(["dvc", "plots", "show", "--json"], cwd=project).stdout
    plots = json.loads(out)["data"]  # (plus "errors": the other plots' files do not exist here)
    loss = next(v for k, v in plots.items() if k.startswith("Training loss"))
    spec = json.dumps(loss[0]["content"])
    assert '"scale": {"type": "log"}' in spec and '"zero": false' not in spec


def test_the_documented_dag_is_dvcs_own():
    """docs/pipeline-dag.md carries `dvc dag --md` of this dvc.yaml (a stale copy fails here)."""
    from tests.conftest import run_cmd

    doc = (REPO / "docs" / "pipeline-dag.md").read_text()
    now = run_cmd(["dvc", "dag", "--md"], cwd=REPO).stdout
    head = doc[: doc.index("```mermaid")]
    assert doc == head + now, "docs/pipeline-dag.md is stale: run the command it names"
    assert len(head.splitlines()) == 9  # the regeneration command keeps exactly this header
