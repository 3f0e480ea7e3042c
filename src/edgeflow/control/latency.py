"""Latency models of the simulated-time control loop: how long an inference takes on the target.

On the :class:`~edgeflow.control.loop.SimClock` every inference is computed for real (its actions
are the engine's own) but becomes available only ``L`` seconds of simulated time after the tick
that asked for it, ``L`` drawn from one of these models:

- ``measured``: the call's own compute time on this host (what the real-time loop sees, without
  the world waiting for it);
- ``fixed``: a constant ``fixed_ms`` (sweeps of success against latency);
- ``trace``: the per-call latencies of a benchmark result (``benchmark.json`` of any machine: this
  host's ``benchmark@<precision>``, or a Jetson's), resampled with replacement;
- ``paper``: the paper's TensorRT latencies on the Jetson Orin Nano per precision
  (:data:`PAPER_ORIN_NANO_MS`), as a fitted distribution (:class:`FittedLatency`).

Every model but ``measured`` is seeded per episode (:meth:`LatencyModel.start_episode`), so the
same seed gives the same latencies on any machine at any load. Device side: numpy and the
standard library only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist

import numpy as np

from edgeflow.control.config import LatencyConfig
from edgeflow.core.errors import ConfigError, DataError


@dataclass(frozen=True)
class LatencyStats:
    """A published latency summary: mean, 95th percentile and maximum of one engine, in ms."""

    mean_ms: float
    p95_ms: float
    max_ms: float


# The paper's TensorRT engines of the paper-size ACT on the Jetson Orin Nano 8 GB (mean / p95 / max, ms).
PAPER_ORIN_NANO_MS: dict[str, LatencyStats] = {
    "fp32": LatencyStats(114.02, 144.73, 158.84),
    "fp16": LatencyStats(17.93, 21.92, 25.66),
    "int8": LatencyStats(12.65, 16.27, 17.91),
}
# Named device profiles of the ``paper`` model (one today: the paper's device).
PAPER_DEVICES: dict[str, dict[str, LatencyStats]] = {"orin_nano": PAPER_ORIN_NANO_MS}

_Z95 = NormalDist().inv_cdf(0.95)


class FittedLatency:
    """A log-normal fitted to a published mean and 95th percentile, truncated at the published maximum.

    Latencies are positive and right-skewed, so a log-normal ``exp(mu + sigma Z)``: its mean
    ``exp(mu + sigma^2 / 2)`` and 95th percentile ``exp(mu + z95 sigma)`` give
    ``sigma^2 / 2 - z95 sigma + ln(p95 / mean) = 0``, whose smaller root is ``sigma`` (the larger
    one is a degenerate, heavy-tailed fit). No measured call exceeded the maximum, so the
    distribution is truncated there: a draw is ``exp(mu + sigma * Phi^-1(u))`` with ``u`` uniform
    on ``(0, F(max))`` (inverse-CDF sampling of the truncated law, one uniform per draw, seeded).
    Truncation lowers the mean slightly (by < 0.5 % for the paper's three engines).
    """

    def __init__(self, stats: LatencyStats) -> None:
        if not 0 < stats.mean_ms < stats.p95_ms <= stats.max_ms:
            raise ValueError(f"need 0 < mean < p95 <= max, got {stats}")
        log_ratio = math.log(stats.p95_ms / stats.mean_ms)
        disc = _Z95**2 - 2 * log_ratio
        if disc <= 0:
            raise ValueError(f"p95/mean = {stats.p95_ms / stats.mean_ms:.2f} is too skewed for a log-normal")
        self.stats = stats
        self.sigma = _Z95 - math.sqrt(disc)
        self.mu = math.log(stats.mean_ms) - self.sigma**2 / 2
        self._u_max = NormalDist().cdf((math.log(stats.max_ms) - self.mu) / self.sigma)

    def quantile_ms(self, q: float) -> float:
        """The untruncated log-normal's ``q`` quantile (``quantile_ms(0.95)`` is the published p95)."""
        return math.exp(self.mu + self.sigma * NormalDist().inv_cdf(q))

    def draw_ms(self, rng: np.random.Generator) -> float:
        u = float(rng.uniform(0.0, self._u_max))
        u = min(max(u, 1e-12), self._u_max)
        return math.exp(self.mu + self.sigma * NormalDist().inv_cdf(u))


class LatencyModel:
    """``sample(compute_s) -> L`` in seconds for one inference; seeded per episode."""

    # Name of the model (LatencyConfig.model).
    name = "base"
    # Whether L depends on this host (measured) or only on the seed.
    deterministic = True

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)

    def start_episode(self, episode_seed: int | None) -> None:
        """Restart the draws from ``(seed, episode_seed)``: trial i of every condition sees the same stream."""
        self._rng = np.random.default_rng([self.seed, 0 if episode_seed is None else int(episode_seed)])

    def sample(self, compute_s: float) -> float:
        raise NotImplementedError

    def describe(self) -> str:
        return self.name


class MeasuredLatency(LatencyModel):
    name = "measured"
    deterministic = False

    def sample(self, compute_s: float) -> float:
        return float(compute_s)


class FixedLatency(LatencyModel):
    name = "fixed"

    def __init__(self, fixed_ms: float, seed: int = 0) -> None:
        super().__init__(seed)
        self.fixed_ms = float(fixed_ms)

    def sample(self, compute_s: float) -> float:
        return self.fixed_ms / 1e3

    def describe(self) -> str:
        return f"fixed {self.fixed_ms:g} ms"


class TraceLatency(LatencyModel):
    """Draws with replacement from measured per-call latencies (a bootstrap of the trace)."""

    name = "trace"

    def __init__(self, samples_ms: Sequence[float], seed: int = 0, source: str = "") -> None:
        super().__init__(seed)
        arr = np.asarray(samples_ms, dtype=np.float64)
        if arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise DataError(f"latency trace {source or ''}: needs finite, non-negative latencies".strip())
        self.samples_ms = arr
        self.source = source

    def sample(self, compute_s: float) -> float:
        return float(self.samples_ms[self._rng.integers(self.samples_ms.size)]) / 1e3

    def describe(self) -> str:
        return f"trace {self.source} (n={self.samples_ms.size}, median {np.median(self.samples_ms):.1f} ms)"


class PaperLatency(LatencyModel):
    """The paper's device latencies of one precision (:class:`FittedLatency`)."""

    name = "paper"

    def __init__(self, precision: str, device: str = "orin_nano", seed: int = 0) -> None:
        super().__init__(seed)
        table = PAPER_DEVICES.get(device)
        if table is None:
            raise ConfigError(
                f"latency.paper_device '{device}' is unknown; valid: {', '.join(PAPER_DEVICES)}"
            )
        if precision not in table:
            raise ConfigError(
                f"the paper has no {device} latency for precision '{precision}'; valid: {', '.join(table)} "
                "(set the condition's latency.precision)"
            )
        self.precision, self.device = precision, device
        self.fit = FittedLatency(table[precision])

    def sample(self, compute_s: float) -> float:
        return self.fit.draw_ms(self._rng) / 1e3

    def describe(self) -> str:
        s = self.fit.stats
        return f"paper {self.device} {self.precision} ({s.mean_ms}/{s.p95_ms}/{s.max_ms} ms)"


def trace_latencies_ms(path: str | Path, candidate: str | None = None) -> np.ndarray:
    """Per-call latencies (ms) of a ``benchmark.json``: its engine's (or ``candidate``'s), repeats pooled."""
    import json

    from edgeflow.measure.results import BenchmarkResult

    p = Path(path)
    if p.is_dir():
        p = p / "benchmark.json"
    if not p.is_file():
        raise ConfigError(
            f"latency.trace_path: {p} does not exist; give a benchmark.json (benchmark stage output)"
        )
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DataError(f"{p}: not readable JSON ({exc})") from None
    result = BenchmarkResult.from_json(data, str(p))
    if candidate is None:
        cand = result.engine
    elif candidate in result.results:
        cand = result.results[candidate]
    else:
        raise ConfigError(
            f"latency.trace_candidate '{candidate}' is not in {p}; valid: {', '.join(result.results)}"
        )
    return cand.latencies()


def make_latency(cfg: LatencyConfig, precision: str | None = None) -> LatencyModel:
    """The latency model ``cfg`` names; ``precision`` (the condition's engine) when cfg leaves it to it."""
    if cfg.model == "measured":
        return MeasuredLatency(cfg.seed)
    if cfg.model == "fixed":
        return FixedLatency(cfg.fixed_ms, cfg.seed)
    if cfg.model == "trace":
        return TraceLatency(
            trace_latencies_ms(cfg.trace_path, cfg.trace_candidate), cfg.seed, str(cfg.trace_path)
        )
    prec = cfg.precision or precision
    if prec is None:
        raise ConfigError("latency.model=paper needs a precision: set latency.precision (fp32, fp16, int8)")
    return PaperLatency(prec, cfg.paper_device, cfg.seed)
