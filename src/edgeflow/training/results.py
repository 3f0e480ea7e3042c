"""The typed results the training stages write: ``train.json`` (``train@<policy>``,
:class:`TrainSummary`) and ``selected.json`` (``select``, :class:`SelectResult`, each candidate a
:class:`SelectCandidate`, its criterion a :class:`SelectCriterion`).

The stages write ``to_json()``; select (train.json), export-onnx (selected.json), ``edgeflow reference
pack adopt``, the report and the tests read the files back with ``from_json(data, source)``, which
checks the layout and raises a one-line :class:`~edgeflow.core.errors.DataError` naming the file and
the key. ``to_json()`` gives back exactly the dict the stage wrote (keys not typed travel in
``extra``), so the files keep their keys and values; :data:`SCHEMA_VERSION` versions the layouts in
code, the files carry no version key. Standard library only (importing it loads no torch).

Older layouts: a train.json written before multi-process training has no ``launcher``,
``num_processes``, ``distributed_type``, ``backend``, ``batch_size_per_process``,
``effective_batch_size``, ``lr_scaling``, ``lr_scale`` or ``lr`` (those fields are None); one written
before the training-health check has no ``backbone_norm`` or ``health``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from edgeflow.core.errors import DataError
from edgeflow.results import NUMBER, extra, maybe, need, need_object, put

# Version of the train.json / selected.json layouts these classes read and write.
SCHEMA_VERSION = 1

TRAIN_JSON = "train.json"
SELECTED_JSON = "selected.json"

# ---- train.json ----------------------------------------------------------------------------------------

# train.json's keys every train@<policy> run writes, with their JSON kinds.
_TRAIN_REQUIRED: tuple[tuple[str, Any], ...] = (
    ("policy", str),
    ("device", str),
    ("steps", int),
    ("budget_steps", int),
    ("stopped_early", bool),
    ("resumed_from_step", int),
    ("final_loss", NUMBER),
    ("steps_per_s", NUMBER),
    ("samples_per_s", NUMBER),
    ("train_wall_s", NUMBER),
    ("n_parameters", int),
    ("checkpoint_bytes", int),
    ("checkpoint_dir", str),
    ("checkpoint_s", NUMBER),
    ("steps_per_s_with_checkpoints", NUMBER),
    ("batch_size", int),
    ("chunk_size", int),
    ("n_action_steps", int),
)
# The keys a run writes since multi-process training (an older train.json has none of them).
_TRAIN_OPTIONAL: tuple[tuple[str, Any], ...] = (
    ("launcher", str),
    ("num_processes", int),
    ("distributed_type", str),
    ("backend", str),
    ("batch_size_per_process", int),
    ("effective_batch_size", int),
    ("lr_scaling", str),
    ("lr_scale", NUMBER),
    ("lr", NUMBER),
    ("backbone_norm", str),
    ("health", dict),
)


@dataclass(frozen=True)
class TrainSummary:
    """A ``train@<policy>`` run's ``train.json``: where it trained, how far, how fast, how big."""

    policy: str
    # Device the run trained on ("cpu", "cuda").
    device: str
    # Final optimizer step reached, and the policy's budget (policy.<name>.steps).
    steps: int
    budget_steps: int
    # Stopped before the budget (train.max_wall_s); a rerun resumes from its checkpoint.
    stopped_early: bool
    # Step the run resumed from (0 = fresh start).
    resumed_from_step: int
    # Mean loss of the last log interval (NaN when nothing was logged).
    final_loss: float
    # Mean steps/s and samples/s of this run's own steps, and its wall time (checkpoints excluded), s.
    steps_per_s: float
    samples_per_s: float
    train_wall_s: float
    n_parameters: int
    # The newest checkpoint: bytes, folder, and the seconds spent writing checkpoints.
    checkpoint_bytes: int
    checkpoint_dir: str
    checkpoint_s: float
    steps_per_s_with_checkpoints: float
    # policy.<name>.batch_size (per process), chunk size and actions executed per inference.
    batch_size: int
    chunk_size: int
    n_action_steps: int
    # How the samples of one optimizer step came about (None: an older, single-process layout).
    launcher: str | None = None
    num_processes: int | None = None
    distributed_type: str | None = None
    backend: str | None = None
    batch_size_per_process: int | None = None
    effective_batch_size: int | None = None
    lr_scaling: str | None = None
    lr_scale: float | None = None
    lr: float | None = None
    # ACT's backbone normalization (policy.act.backbone_norm; None: Diffusion Policy or an older run).
    backbone_norm: str | None = None
    # The training-health curve's summary (edgeflow.training.health.health_summary: the last check,
    # first blind step, most consecutive blind checkpoints); None: not checked.
    health: Mapping[str, Any] | None = None
    # adopted_from, weights_dtype … (edgeflow reference pack adopt), as written.
    extra: Mapping[str, Any] = field(default_factory=dict)

    SCHEMA_VERSION = SCHEMA_VERSION
    _REQUIRED = tuple(k for k, _ in _TRAIN_REQUIRED)
    _OPTIONAL = tuple(k for k, _ in _TRAIN_OPTIONAL)
    _TYPED = (*_REQUIRED, *_OPTIONAL)

    def to_json(self) -> dict[str, Any]:
        return put(
            {**self.extra, **{k: getattr(self, k) for k in self._REQUIRED}},
            **{k: getattr(self, k) for k in self._OPTIONAL},
        )

    @classmethod
    def from_json(cls, data: Any, source: str = TRAIN_JSON) -> TrainSummary:
        """Read a train.json dict; a bad layout is a one-line DataError naming ``source`` and the key."""
        data = need_object(data, source)
        return cls(
            **{k: need(data, k, kind, source) for k, kind in _TRAIN_REQUIRED},
            **{k: maybe(data, k, kind, source) for k, kind in _TRAIN_OPTIONAL},
            extra=extra(data, cls._TYPED, cls._OPTIONAL),
        )


# ---- selected.json -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SelectCandidate:
    """One policy select judged (``selected.json``'s ``candidates.<policy>``,
    :func:`edgeflow.training.select.judge` plus what the stage adds)."""

    policy: str
    # Converged (success_ok and loss_flattened) and fits the memory budget.
    qualifies: bool
    converged: bool
    success_ok: bool
    loss_flattened: bool
    fits_memory: bool
    # Held-out closed-loop success and its Wilson 95 % interval [low, high].
    success_rate: float
    successes: int
    episodes: int
    success_ci95: list[float]
    # edgeflow.training.select.loss_flatness: flattened, relative_drop, why, window_* …
    flatness: Mapping[str, Any]
    # edgeflow.training.select.inference_memory: weights_mb, activation_peak_mb, inference_mb, method …
    memory: Mapping[str, Any]
    # One sentence per criterion.
    reasons: list[str]
    # train.json's steps, final_loss, device, steps_per_s, n_parameters (None where it had none).
    train: Mapping[str, Any] | None = None
    budget_steps: int | None = None
    # The held-out evaluation's summary (edgeflow.evaluation: seeds, mean_return, wall_s …).
    eval: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    _BOOLS = ("qualifies", "converged", "success_ok", "loss_flattened", "fits_memory")
    _OPTIONAL = ("train", "budget_steps", "eval")
    _TYPED = (
        "policy",
        *_BOOLS,
        "success_rate",
        "successes",
        "episodes",
        "success_ci95",
        "flatness",
        "memory",
        "reasons",
        *_OPTIONAL,
    )

    @property
    def inference_mb(self) -> float | None:
        v = self.memory.get("inference_mb")
        return v if isinstance(v, NUMBER) and not isinstance(v, bool) else None

    def to_json(self) -> dict[str, Any]:
        return put(
            {
                **self.extra,
                "policy": self.policy,
                **{k: getattr(self, k) for k in self._BOOLS},
                "success_rate": self.success_rate,
                "successes": self.successes,
                "episodes": self.episodes,
                "success_ci95": list(self.success_ci95),
                "flatness": dict(self.flatness),
                "memory": dict(self.memory),
                "reasons": list(self.reasons),
            },
            train=None if self.train is None else dict(self.train),
            budget_steps=self.budget_steps,
            eval=None if self.eval is None else dict(self.eval),
        )

    @classmethod
    def from_json(cls, data: Any, where: str) -> SelectCandidate:
        data = need_object(data, where)
        ci = need(data, "success_ci95", list, where)
        if len(ci) != 2 or not all(isinstance(x, NUMBER) and not isinstance(x, bool) for x in ci):
            raise DataError(f"{where}: 'success_ci95' must be [low, high]")
        return cls(
            policy=need(data, "policy", str, where),
            **{k: need(data, k, bool, where) for k in cls._BOOLS},
            success_rate=need(data, "success_rate", NUMBER, where),
            successes=need(data, "successes", int, where),
            episodes=need(data, "episodes", int, where),
            success_ci95=ci,
            flatness=need(data, "flatness", Mapping, where),
            memory=need(data, "memory", Mapping, where),
            reasons=need(data, "reasons", list, where),
            train=maybe(data, "train", Mapping, where),
            budget_steps=maybe(data, "budget_steps", int, where),
            eval=maybe(data, "eval", Mapping, where),
            extra=extra(data, cls._TYPED, cls._OPTIONAL),
        )


@dataclass(frozen=True)
class SelectCriterion:
    """What select judged by (``selected.json``'s ``criterion``: the ``select`` settings it ran with)."""

    min_success_rate: float
    flat_window_fraction: float
    min_window_points: int
    max_relative_drop: float
    memory_budget_mb: float
    # The held-out seeds of the closed-loop evaluation.
    seeds: list[int]
    allow_unqualified: bool
    extra: Mapping[str, Any] = field(default_factory=dict)

    _NUMBERS = ("min_success_rate", "flat_window_fraction", "max_relative_drop", "memory_budget_mb")
    _TYPED = (*_NUMBERS, "min_window_points", "seeds", "allow_unqualified")

    def to_json(self) -> dict[str, Any]:
        return {
            **self.extra,
            **{k: getattr(self, k) for k in self._NUMBERS},
            "min_window_points": self.min_window_points,
            "seeds": list(self.seeds),
            "allow_unqualified": self.allow_unqualified,
        }

    @classmethod
    def from_json(cls, data: Any, where: str) -> SelectCriterion:
        data = need_object(data, where)
        return cls(
            **{k: need(data, k, NUMBER, where) for k in cls._NUMBERS},
            min_window_points=need(data, "min_window_points", int, where),
            seeds=need(data, "seeds", list, where),
            allow_unqualified=need(data, "allow_unqualified", bool, where),
            extra=extra(data, cls._TYPED, ()),
        )


@dataclass(frozen=True)
class SelectResult:
    """The ``select`` stage's ``selected.json``: the choice, why, and every candidate judged."""

    # The policy downstream stages use (None: none qualified and select.allow_unqualified is off).
    policy: str | None
    qualified: bool
    # No policy qualified and select.allow_unqualified continued with the best one.
    fallback: bool
    # The decision in one sentence.
    message: str
    candidates: Mapping[str, SelectCandidate]
    criterion: SelectCriterion
    extra: Mapping[str, Any] = field(default_factory=dict)

    SCHEMA_VERSION = SCHEMA_VERSION
    # The file's "selected" repeats "policy" (from_json checks they agree; to_json writes both).
    _TYPED = ("policy", "selected", "qualified", "fallback", "message", "candidates", "criterion")

    def to_json(self) -> dict[str, Any]:
        return {
            **self.extra,
            "policy": self.policy,
            "selected": self.policy,
            "qualified": self.qualified,
            "fallback": self.fallback,
            "message": self.message,
            "candidates": {n: c.to_json() for n, c in self.candidates.items()},
            "criterion": self.criterion.to_json(),
        }

    @classmethod
    def from_json(cls, data: Any, source: str = SELECTED_JSON) -> SelectResult:
        """Read a selected.json dict; a bad layout is a one-line DataError naming ``source`` and the key."""
        data = need_object(data, source)
        if "policy" not in data:
            raise DataError(f"{source}: no 'policy'; rerun the stage that wrote it")
        policy = data["policy"]
        if policy is not None and not isinstance(policy, str):
            raise DataError(f"{source}: 'policy' is {type(policy).__name__}, not a string or null")
        if "selected" not in data:
            raise DataError(f"{source}: no 'selected'; rerun the stage that wrote it")
        if data["selected"] != policy:
            raise DataError(f"{source}: 'selected' is {data['selected']!r} but 'policy' is {policy!r}")
        cands = need(data, "candidates", Mapping, source)
        return cls(
            policy=policy,
            qualified=need(data, "qualified", bool, source),
            fallback=need(data, "fallback", bool, source),
            message=need(data, "message", str, source),
            candidates={
                str(n): SelectCandidate.from_json(c, f"{source}: candidates.{n}") for n, c in cands.items()
            },
            criterion=SelectCriterion.from_json(
                need(data, "criterion", Mapping, source), f"{source}: criterion"
            ),
            extra=extra(data, cls._TYPED, ()),
        )
