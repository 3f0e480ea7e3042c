"""Stage results the tests write as fixtures, built from the typed classes (so a fixture file has the
layout the stage writes): train.json (:func:`train_summary`) and selected.json (:func:`select_result`)."""

from __future__ import annotations

from typing import Any

from edgeflow.training.results import SelectCandidate, SelectCriterion, SelectResult, TrainSummary


def train_summary(policy: str = "act", steps: int = 2, **values: Any) -> TrainSummary:
    """A train@<policy> run's train.json: ``steps`` of ``steps`` on CPU; ``values`` override fields."""
    fields: dict[str, Any] = {
        "policy": policy,
        "device": "cpu",
        "steps": steps,
        "budget_steps": steps,
        "stopped_early": False,
        "resumed_from_step": 0,
        "final_loss": 1.0,
        "steps_per_s": 5.0,
        "samples_per_s": 40.0,
        "train_wall_s": steps / 5.0,
        "n_parameters": 1000,
        "checkpoint_bytes": 0,
        "checkpoint_dir": "",
        "checkpoint_s": 0.0,
        "steps_per_s_with_checkpoints": 5.0,
        "batch_size": 8,
        "chunk_size": 10,
        "n_action_steps": 10,
    }
    return TrainSummary(**{**fields, **values})


def select_result(decision: dict[str, Any], candidates: dict[str, dict[str, Any]], cfg: Any) -> SelectResult:
    """selected.json from :func:`edgeflow.training.select.decide`'s ``decision`` over ``candidates``
    (each :func:`~edgeflow.training.select.judge`'s verdict) judged with SelectConfig ``cfg``."""
    return SelectResult(
        **decision,
        candidates={n: SelectCandidate(**c) for n, c in candidates.items()},
        criterion=SelectCriterion(
            min_success_rate=cfg.min_success_rate,
            flat_window_fraction=cfg.flat_window_fraction,
            min_window_points=cfg.min_window_points,
            max_relative_drop=cfg.max_relative_drop,
            memory_budget_mb=cfg.memory_budget_mb,
            seeds=cfg.seeds,
            allow_unqualified=cfg.allow_unqualified,
        ),
    )
