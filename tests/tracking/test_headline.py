"""The headline metrics DVC shows: declared in dvc.yaml for exactly the stages that write them, unique
across the pipeline and never a params.yaml key (DVC would prefix either with a file path), a few dozen."""

from __future__ import annotations

import itertools

import yaml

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


def test_headline_keys_are_unique_few_and_not_params():
    params = set(_flat(yaml.safe_load((REPO / "params.yaml").read_text())))
    conditions = yaml.safe_load((REPO / "params.yaml").read_text())["eval"]["conditions"]
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    keys = []
    for stage, pairs in HEADLINE.items():
        matrix = dvc[stage].get("matrix") or {}
        items = [str(v[0]) for v in itertools.product(*matrix.values())] if matrix else [""]
        for item, (source, _) in itertools.product(items, pairs):
            stars = list(conditions) if source.startswith("eval.") else ["act", "diffusion"]
            flat = {source.replace("*", s): 1.0 for s in stars}
            name = f"{stage}@{item}" if item else stage
            keys += list(headline_metrics(name, flat))
    assert len(keys) == len(set(keys)), "two stages write the same headline key"
    assert not set(keys) & params, set(keys) & params
    assert 20 <= len(keys) <= 40, len(keys)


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
