"""The headline metrics: the few dozen numbers a person compares in ``dvc metrics show`` / ``dvc exp show``.

Every stage records all its metrics in MLflow and in ``artifacts/<stage>/metrics.json`` (hundreds of
keys: every camera statistic, every feasibility cell). Those stay where they are — the report reads
them, MLflow charts them. DVC sees only each stage's ``headline.json``: a selection of
``metrics.json`` made here, in one table, so that ``dvc exp show --only-changed`` of a sweep fits on
a screen and the columns a person compares are chosen once, not by each stage.

Headline keys are unique across the whole pipeline (DVC prefixes a key that two files share with the
file's path, which is what made the columns unreadable): a matrix stage's keys carry its item
(``benchmark.int8.p50_ms``), an eval condition's keys its name (``eval.engine_int8.success_rate``).
The value is the metrics.json value, unchanged (same units); :data:`HEADLINE` says which full key each
headline key comes from, so the MLflow metric behind a DVC column is always findable.

Device-safe: no imports beyond the standard library.
"""

from __future__ import annotations

import fnmatch
import logging
from collections.abc import Mapping

log = logging.getLogger(__name__)

HEADLINE_FILE = "headline.json"

# DVC stage name (without matrix item) -> ((full metrics.json key, headline key), ...).
# In the full key, "*" matches one dotted part (an eval condition, a policy); "{0}" in the headline key
# is what it matched and "{item}" the stage's matrix item.
HEADLINE: dict[str, tuple[tuple[str, str], ...]] = {
    "collect": (("collect.expert_success_rate", "collect.expert_success_rate"),),
    "train": (
        ("train.final_loss", "train.{item}.final_loss"),
        ("train.steps_per_s", "train.{item}.steps_per_s"),
    ),
    "select": (("select.*.success_rate", "select.{0}.success_rate"),),
    "export-onnx": (("export_onnx.parity_max_abs", "export_onnx.parity_max_abs"),),
    "build-engine": (("build_engine.model_mb", "build_engine.{item}.model_mb"),),
    "fidelity": (("fidelity.worst_dim_max_pct", "fidelity.{item}.worst_dim_max_pct"),),
    "benchmark": (
        ("benchmark.engine.p50_ms", "benchmark.{item}.p50_ms"),
        ("benchmark.engine.speedup_vs_eager", "benchmark.{item}.speedup_vs_eager"),
    ),
    # The deployed point's (precision.name, control.n_action_steps): what a sweep varies.
    "feasibility": (
        ("feasibility.deployed.duty_cycle", "feasibility.duty_cycle"),
        ("feasibility.deployed.verdict_code", "feasibility.verdict_code"),
    ),
    "eval": (("eval.*.success_rate", "eval.{0}.success_rate"),),
    "camera-bench": (
        ("camera_bench.drop_rate_pct.mean", "camera_bench.{item}.drop_rate_pct"),
        ("camera_bench.process_cpu_pct.mean.mean", "camera_bench.{item}.process_cpu_pct"),
    ),
}


def has_headline(stage: str) -> bool:
    """Whether ``stage`` (``benchmark@int8`` or ``benchmark``) declares headline metrics to DVC."""
    return stage.split("@")[0] in HEADLINE


def headline_metrics(stage: str, flat: Mapping[str, float]) -> dict[str, float]:
    """The headline selection of a stage's flat metrics (``{"a.b": 1.0}``), under headline keys.

    Args:
        stage: DVC stage name with its matrix item (``benchmark@int8``).
        flat: every final metric of the stage execution, dotted keys.

    A declared key the stage did not produce is left out (and logged): DVC then shows ``-``.
    """
    base, _, item = stage.partition("@")
    out: dict[str, float] = {}
    for source, target in HEADLINE.get(base, ()):
        if "*" not in source:
            if source in flat:
                out[target.format(item=item)] = flat[source]
            else:
                log.debug("%s: headline metric %s not recorded", stage, source)
            continue
        parts = source.split(".")
        star = parts.index("*")
        for key in sorted(flat):
            kp = key.split(".")
            if len(kp) == len(parts) and fnmatch.fnmatchcase(key, source):
                out[target.format(kp[star], item=item)] = flat[key]
    return out
