"""ACT's temporal ensembling in numpy, indexed by absolute control step.

The arithmetic is LeRobot's ``ACTTemporalEnsembler`` (``lerobot/policies/act/modeling_act.py``):
weights ``w_i = exp(-coeff * i)`` with ``w_0`` on the oldest chunk, averaged online,
``avg <- (avg * W[n-1] + a * w[n]) / W[n]`` with ``W`` the cumulative weights and ``n`` the number
of chunks already averaged into that step (at most ``chunk_size``), in float32. LeRobot's class
assumes a new chunk arrives every step; here each chunk says which step its first action belongs
to, so a chunk that came back late (computed from an older observation) is still averaged into the
steps it covers, and a step with no new chunk pops the average it already has. With one chunk per
step, on time, the output equals LeRobot's (tests/control/test_ensemble.py checks it against the
real class).
"""

from __future__ import annotations

import numpy as np


class TemporalEnsembler:
    """Online exponentially-weighted average of overlapping action chunks."""

    def __init__(self, coeff: float, chunk_size: int, action_dim: int) -> None:
        if chunk_size < 1 or action_dim < 1:
            raise ValueError(f"chunk_size and action_dim must be >= 1, got {chunk_size}, {action_dim}")
        self.coeff = float(coeff)
        self.chunk_size = int(chunk_size)
        self.action_dim = int(action_dim)
        # float32 like torch.exp(-coeff * torch.arange(chunk_size)).
        self.weights = np.exp(np.float32(-self.coeff) * np.arange(chunk_size, dtype=np.float32)).astype(
            np.float32
        )
        self.weights_cumsum = np.cumsum(self.weights, dtype=np.float32)
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new episode)."""
        # Row r holds step self._base + r; count 0 = nothing averaged into that step yet.
        self._avg = np.zeros((self.chunk_size, self.action_dim), dtype=np.float32)
        self._count = np.zeros(self.chunk_size, dtype=np.int64)
        self._base = 0

    @property
    def next_step(self) -> int:
        """The step :meth:`pop` returns next."""
        return self._base

    def add(self, chunk: np.ndarray, start_step: int) -> None:
        """Average ``chunk`` (``[chunk_size, action_dim]``, its row 0 meant for ``start_step``) in.

        Rows meant for steps already popped are dropped (the chunk came back late).
        """
        chunk = np.asarray(chunk, dtype=np.float32)
        if chunk.shape != (self.chunk_size, self.action_dim):
            raise ValueError(f"chunk must be {(self.chunk_size, self.action_dim)}, got {chunk.shape}")
        skip = self._base - start_step
        if skip >= self.chunk_size:
            return
        if skip > 0:
            chunk, offset = chunk[skip:], 0
        else:
            offset = -skip
            if offset >= self.chunk_size:
                raise ValueError(f"chunk for step {start_step} is too far ahead of step {self._base}")
            chunk = chunk[: self.chunk_size - offset]
        n = len(chunk)
        avg = self._avg[offset : offset + n]
        cnt = self._count[offset : offset + n]
        has = cnt > 0
        prev_w = self.weights_cumsum[np.maximum(cnt - 1, 0)][:, None]
        idx = np.minimum(cnt, self.chunk_size - 1)
        new_w = self.weights[idx][:, None]
        tot_w = self.weights_cumsum[idx][:, None]
        merged = (avg * prev_w + chunk * new_w) / tot_w
        self._avg[offset : offset + n] = np.where(has[:, None], merged, chunk)
        self._count[offset : offset + n] = np.where(has, np.minimum(cnt + 1, self.chunk_size), 1)

    def pop(self) -> np.ndarray | None:
        """The ensembled action of :attr:`next_step` (None if no chunk covered it); advances one step."""
        action = self._avg[0].copy() if self._count[0] > 0 else None
        self._avg = np.roll(self._avg, -1, axis=0)
        self._count = np.roll(self._count, -1)
        self._avg[-1] = 0.0
        self._count[-1] = 0
        self._base += 1
        return action
