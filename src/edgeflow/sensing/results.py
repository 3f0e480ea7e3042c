"""The typed result the ``camera-bench@<backend>`` stage writes: ``runs.json``
(:class:`CameraBenchResult`).

The stage writes ``to_json()``; the report and the tests read it back with ``from_json(data,
source)`` (a bad layout is a one-line :class:`~edgeflow.core.errors.DataError` naming the file and the
key). ``to_json()`` gives back exactly what the stage wrote (keys not typed travel in ``extra``);
:data:`SCHEMA_VERSION` versions the layout in code, the file carries no version key. Device-safe:
Python 3.10, standard library only.

Older layouts: a camera-bench run that wrote no ``runs.json`` left its summary only in
``metrics.json``, nested (``{"camera_bench": {"handoff_ms": {"p95": {"mean": …}}}}``);
:meth:`CameraBenchResult.from_metrics` reads that (no per-run numbers, no setup).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from edgeflow.core.errors import DataError
from edgeflow.results import extra, need, need_object

# Version of the runs.json layout this class reads and writes.
SCHEMA_VERSION = 1

RUNS_JSON = "runs.json"


def flat_stats(node: Mapping[str, Any], prefix: str = "") -> dict[str, Mapping[str, Any]]:
    """Nested across-run statistics → flat ones: ``{"handoff_ms": {"p95": {"mean": …}}}`` →
    ``{"handoff_ms.p95": {"mean": …}}`` (a node is a statistic when its ``mean`` is a number)."""
    out: dict[str, Mapping[str, Any]] = {}
    for k, v in node.items():
        if not isinstance(v, Mapping):
            continue
        if "mean" in v and not isinstance(v["mean"], Mapping):
            out[f"{prefix}{k}"] = v
        else:
            out.update(flat_stats(v, f"{prefix}{k}."))
    return out


@dataclass(frozen=True)
class CameraBenchResult:
    """One backend's camera bench: the setup, every run's metrics and each metric across runs."""

    # metric (``handoff_ms.p95``, ``cpu_single_core_pct.peak`` …) → {mean, std, min, max} across runs;
    # ``runs`` → the number of runs.
    summary: Mapping[str, Mapping[str, float]]
    # "legacy" or "gstreamer" (None: an older run known only from its metrics).
    backend: str | None = None
    # cameras, width_px, height_px, fps, frames_per_run, runs, resource_source, … (None: older run).
    setup: Mapping[str, Any] | None = None
    # Each run's metrics, flat (None: older run).
    runs: list[Mapping[str, float]] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    SCHEMA_VERSION = SCHEMA_VERSION
    _TYPED = ("backend", "setup", "runs", "summary")

    def stat(self, key: str) -> Mapping[str, float] | None:
        """``{mean, std, min, max}`` of one metric across runs; None when not measured."""
        return self.summary.get(key)

    def to_json(self) -> dict[str, Any]:
        if self.backend is None or self.setup is None or self.runs is None:
            raise ValueError("a camera-bench result read from metrics has no runs.json layout")
        return {
            **self.extra,
            "backend": self.backend,
            "setup": dict(self.setup),
            "runs": [dict(r) for r in self.runs],
            "summary": {k: dict(v) for k, v in self.summary.items()},
        }

    @classmethod
    def from_json(cls, data: Any, source: str = RUNS_JSON) -> CameraBenchResult:
        """Read a runs.json dict; a bad layout is a one-line DataError naming ``source`` and the key."""
        data = need_object(data, source)
        summary = need(data, "summary", Mapping, source)
        bad = next((k for k, v in summary.items() if not isinstance(v, Mapping)), None)
        if bad is not None:
            raise DataError(f"{source}: 'summary.{bad}' is not an object of across-run statistics")
        runs = need(data, "runs", list, source)
        if not all(isinstance(r, Mapping) for r in runs):
            raise DataError(f"{source}: 'runs' must be one object of metrics per run")
        return cls(
            summary=summary,
            backend=need(data, "backend", str, source),
            setup=need(data, "setup", Mapping, source),
            runs=runs,
            extra=extra(data, cls._TYPED, ()),
        )

    @classmethod
    def from_metrics(cls, metrics: Mapping[str, Any]) -> CameraBenchResult:
        """An older run's summary from its nested metrics.json (below ``camera_bench`` or not)."""
        root = metrics.get("camera_bench", metrics)
        return cls(summary=flat_stats(root if isinstance(root, Mapping) else {}))
