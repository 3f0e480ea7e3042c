"""Closed-loop evaluation of any ChunkPolicy in the simulator (device-safe: no torch at import).

- :func:`evaluate_policy` — N seeded episodes, per-episode records, success with a Wilson interval,
  a few episode videos; parallel across episodes in a process pool.
- :func:`wilson_interval` — the 95 % score interval of a success count.
"""

from edgeflow.evaluation.harness import EpisodeRecord, EvalResult, evaluate_policy, run_episode, write_video
from edgeflow.evaluation.stats import wilson_interval

__all__ = ["EpisodeRecord", "EvalResult", "evaluate_policy", "run_episode", "wilson_interval", "write_video"]
