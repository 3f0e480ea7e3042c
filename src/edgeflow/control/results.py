"""The typed results the ``eval`` stage writes: ``summary.json`` (:class:`EvalSummary`, every
condition's :class:`ConditionSummary`, which is also ``<condition>/summary.json``) and the per-trial
records of ``trials.csv`` (:class:`TrialRecord`).

The stage writes ``to_json()``; the report and the tests read the files back with
``from_json(data, source)`` (a bad layout is a one-line :class:`~edgeflow.core.errors.DataError`
naming the file and the key). ``to_json()`` gives back exactly what the stage wrote: keys a result
does not type travel in ``extra``. :data:`SCHEMA_VERSION` versions the layout in code; the files carry
no version key. Device-safe: Python 3.10, standard library only.

Older layouts: a condition written with ``achieved_rate_hz`` instead of ``achieved_rate_hz_mean`` is
read as ``achieved_rate_hz_mean``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from edgeflow.core.errors import DataError
from edgeflow.results import NUMBER, extra, maybe, need, need_object, put

# Version of the summary.json / trials.csv layouts these classes read and write.
SCHEMA_VERSION = 1

SUMMARY_JSON = "summary.json"
TRIALS_CSV = "trials.csv"


@dataclass(frozen=True)
class ConditionSummary:
    """One eval condition's trials: success with its Wilson 95 % interval, and the loop's timing."""

    # The policy the condition ran: an engine folder or a trained policy's pretrained_model folder.
    policy: str
    trials: int
    successes: int
    success_rate: float
    ci95_low: float
    ci95_high: float
    # Mean control rate the loop achieved over the trials, Hz.
    achieved_rate_hz_mean: float | None = None
    # Control steps that missed their tick, summed over the trials.
    overruns: int | float | None = None
    # Commands that repeated the last one for want of a fresh action, summed over the trials.
    held_steps: int | None = None
    # Actions executed per inference (None: the policy's own); ensemble: temporal ensembling.
    n_action_steps: int | None = None
    ensemble: bool | None = None
    # Median inference time / the time its chunk covers.
    duty_cycle_p50: float | None = None
    # How many trials ended in each edgeflow.control.failures mode.
    outcomes: Mapping[str, int] | None = None
    # seeds, trials_with_overruns, worst_lateness_ms, achieved_rate_hz_min, inference_ms_* …, as written.
    extra: Mapping[str, Any] = field(default_factory=dict)

    _REQUIRED = ("policy", "trials", "successes", "success_rate", "ci95_low", "ci95_high")
    _OPTIONAL = (
        "achieved_rate_hz_mean",
        "overruns",
        "held_steps",
        "n_action_steps",
        "ensemble",
        "duty_cycle_p50",
        "outcomes",
    )
    _TYPED = (*_REQUIRED, *_OPTIONAL)

    def to_json(self) -> dict[str, Any]:
        return put(
            {**self.extra, **{k: getattr(self, k) for k in self._REQUIRED}},
            **{k: getattr(self, k) for k in self._OPTIONAL if k != "outcomes"},
            outcomes=None if self.outcomes is None else dict(self.outcomes),
        )

    @classmethod
    def from_json(cls, data: Any, source: str = SUMMARY_JSON) -> ConditionSummary:
        data = need_object(data, source)
        if "achieved_rate_hz_mean" not in data and "achieved_rate_hz" in data:  # the older name
            data = {
                **{k: v for k, v in data.items() if k != "achieved_rate_hz"},
                "achieved_rate_hz_mean": data["achieved_rate_hz"],
            }
        return cls(
            policy=need(data, "policy", str, source),
            trials=need(data, "trials", int, source),
            successes=need(data, "successes", int, source),
            success_rate=need(data, "success_rate", NUMBER, source),
            ci95_low=need(data, "ci95_low", NUMBER, source),
            ci95_high=need(data, "ci95_high", NUMBER, source),
            achieved_rate_hz_mean=maybe(data, "achieved_rate_hz_mean", NUMBER, source),
            overruns=maybe(data, "overruns", NUMBER, source),
            held_steps=maybe(data, "held_steps", int, source),
            n_action_steps=maybe(data, "n_action_steps", int, source),
            ensemble=maybe(data, "ensemble", bool, source),
            duty_cycle_p50=maybe(data, "duty_cycle_p50", NUMBER, source),
            outcomes=maybe(data, "outcomes", Mapping, source),
            extra=extra(data, cls._TYPED, cls._OPTIONAL),
        )


@dataclass(frozen=True)
class LoopSetting:
    """The control loop eval ran every condition with, unless a condition overrides it."""

    rate_hz: float
    # None: the policy's own n_action_steps.
    n_action_steps: int | None = None
    temporal_ensemble_coeff: float | None = None
    on_late: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    _TYPED = ("rate_hz", "n_action_steps", "temporal_ensemble_coeff", "on_late")

    def to_json(self) -> dict[str, Any]:
        return {**self.extra, **{k: getattr(self, k) for k in self._TYPED}}

    @classmethod
    def from_json(cls, data: Any, source: str) -> LoopSetting:
        data = need_object(data, source)
        return cls(
            rate_hz=need(data, "rate_hz", NUMBER, source),
            n_action_steps=maybe(data, "n_action_steps", int, source),
            temporal_ensemble_coeff=maybe(data, "temporal_ensemble_coeff", NUMBER, source),
            on_late=maybe(data, "on_late", str, source),
            extra=extra(data, cls._TYPED, ()),
        )


@dataclass(frozen=True)
class EvalSummary:
    """The ``eval`` stage's ``summary.json``: every condition, the paired tests, how the loop ran."""

    conditions: Mapping[str, ConditionSummary]
    # Exact McNemar per pair of conditions: {a, b, pairs, both, neither, only_a, only_b, p_value}.
    paired_mcnemar: list[Mapping[str, Any]] = field(default_factory=list)
    # The seeded interleaving: [condition, trial] in run order.
    schedule: list[list[Any]] | None = None
    control: LoopSetting | None = None
    # LeRobot's own eval_policy on one condition's seeds (edgeflow.control.trials.lerobot_client_check).
    lerobot_client: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    SCHEMA_VERSION = SCHEMA_VERSION
    _TYPED = ("conditions", "paired_mcnemar", "schedule", "control", "lerobot_client")
    _OPTIONAL = ("schedule", "control", "lerobot_client")

    def to_json(self) -> dict[str, Any]:
        return put(
            {
                **self.extra,
                "conditions": {n: c.to_json() for n, c in self.conditions.items()},
                "paired_mcnemar": [dict(p) for p in self.paired_mcnemar],
            },
            schedule=None if self.schedule is None else [list(s) for s in self.schedule],
            control=None if self.control is None else self.control.to_json(),
            lerobot_client=None if self.lerobot_client is None else dict(self.lerobot_client),
        )

    @classmethod
    def from_json(cls, data: Any, source: str = SUMMARY_JSON) -> EvalSummary:
        """Read a summary.json dict; a bad layout is a one-line DataError naming ``source`` and the key."""
        data = need_object(data, source)
        conds = need(data, "conditions", Mapping, source)
        control = data.get("control")
        return cls(
            conditions={
                str(n): ConditionSummary.from_json(c, f"{source}: conditions.{n}") for n, c in conds.items()
            },
            paired_mcnemar=need(data, "paired_mcnemar", list, source),
            schedule=maybe(data, "schedule", list, source),
            control=None if control is None else LoopSetting.from_json(control, f"{source}: control"),
            lerobot_client=maybe(data, "lerobot_client", Mapping, source),
            extra=extra(data, cls._TYPED, cls._OPTIONAL),
        )


_TRUE = ("1", "true", "yes")


@dataclass(frozen=True)
class TrialRecord:
    """One trial of ``trials.csv`` (edgeflow.control.trials: one row per trial, in run order)."""

    condition: str
    # The initial-state seed (the same seeds across conditions: the pairing).
    seed: int | None
    success: bool
    # Every other column, as its CSV text.
    extra: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def from_row(
        cls, row: Mapping[str, Any], source: str = TRIALS_CSV, condition: str = "eval"
    ) -> TrialRecord:
        """A trials.csv row (or a JSON record); ``condition`` for a file that has no such column."""
        if "success" not in row:
            raise DataError(f"{source}: a trial without 'success'; rerun the stage that wrote it")
        seed = row.get("seed")
        try:
            seed_value = None if seed is None or seed == "" else int(float(seed))
        except (TypeError, ValueError, OverflowError):  # not a finite number: no seed
            seed_value = None
        success = row["success"]
        return cls(
            condition=str(row.get("condition", condition)),
            seed=seed_value,
            success=success if isinstance(success, bool) else str(success).strip().lower() in _TRUE,
            extra={k: v for k, v in row.items() if k not in ("condition", "seed", "success")},
        )
