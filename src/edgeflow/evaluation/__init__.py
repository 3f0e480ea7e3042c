"""Closed-loop evaluation of any ChunkPolicy in the simulator, lockstep (device-safe: no torch at import).

- :func:`evaluate_policy` — N seeded episodes through the control loop's lockstep mode, per-episode
  records, success with a Wilson interval (``edgeflow.core.stats``), a few episode videos
  (``edgeflow.core.video``); parallel across episodes in a process pool.
"""

from edgeflow.evaluation.harness import EpisodeRecord, EvalResult, evaluate_policy, run_episode

__all__ = ["EpisodeRecord", "EvalResult", "evaluate_policy", "run_episode"]
