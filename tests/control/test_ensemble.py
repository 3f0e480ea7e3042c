"""Temporal ensembling matches LeRobot's ACTTemporalEnsembler (the real class) on recorded chunks."""

from __future__ import annotations

import numpy as np
import pytest

from edgeflow.control.config import ControlConfig
from edgeflow.control.ensemble import TemporalEnsembler
from edgeflow.control.loop import ControlLoop

from .conftest import CHUNK, DIM, FaultPolicy, RecordingRobot, wide_safety


def lerobot_ensemble(chunks: list[np.ndarray], coeff: float) -> np.ndarray:
    torch = pytest.importorskip("torch")
    from lerobot.policies.act.modeling_act import ACTTemporalEnsembler

    ens = ACTTemporalEnsembler(coeff, chunks[0].shape[0])
    return np.stack([ens.update(torch.from_numpy(c[None].astype(np.float32)))[0].numpy() for c in chunks])


@pytest.mark.parametrize("coeff", [0.01, 0.0, -0.05, 0.5])
def test_matches_lerobot_on_random_chunks(coeff):
    rng = np.random.default_rng(1)
    chunk, dim, steps = 10, 3, 35  # more steps than the chunk: counts saturate at chunk_size
    chunks = [rng.normal(size=(chunk, dim)).astype(np.float32) for _ in range(steps)]
    ours = TemporalEnsembler(coeff, chunk, dim)
    out = []
    for t, c in enumerate(chunks):
        ours.add(c, t)
        out.append(ours.pop())
    np.testing.assert_allclose(np.stack(out), lerobot_ensemble(chunks, coeff), rtol=1e-6, atol=1e-6)


def test_late_chunk_is_averaged_into_the_steps_it_still_covers():
    ens = TemporalEnsembler(0.0, 4, 1)  # uniform weights: plain means
    ens.add(np.arange(4, dtype=np.float32)[:, None], 0)  # steps 0..3 ← 0,1,2,3
    assert ens.pop()[0] == 0.0
    assert ens.pop()[0] == 1.0  # step 1: no new chunk; the old average is used
    ens.add(np.full((4, 1), 10.0, np.float32), 1)  # computed at step 1, arrives at step 2
    # step 2: mean(2, 10); step 3: mean(3, 10); step 4: only the late chunk (10)
    assert [ens.pop()[0], ens.pop()[0], ens.pop()[0]] == [6.0, 6.5, 10.0]
    assert ens.pop() is None  # nothing covers step 5


@pytest.mark.sim
def test_loop_with_ensembling_sends_lerobots_actions_on_the_sim(onnx_policy, sim_robot):
    """The commands the loop sent in a real sim episode equal LeRobot's ensembler fed the chunks the
    policy produced in that episode (recorded)."""
    coeff = 0.01
    cfg = ControlConfig(rate_hz=20, n_action_steps=1, temporal_ensemble_coeff=coeff)
    policy = FaultPolicy(onnx_policy, fault_call=-1)  # records chunks, injects nothing
    robot = RecordingRobot(sim_robot)
    with ControlLoop(policy, cfg, wide_safety()) as loop:
        res = loop.run_episode(robot, max_steps=30, seed=3)
    assert res.stop_reason == "max_steps" and res.n_steps == 30
    delays = [d for s in res.steps for d in s.chunk_delay_ticks]
    if any(delays):
        pytest.skip(f"machine too loaded: {sum(1 for d in delays if d)} chunks came back late")
    assert len(policy.chunks) == 30 and policy.chunks[0].shape == (CHUNK, DIM)
    expected = lerobot_ensemble(policy.chunks, coeff)
    np.testing.assert_allclose(np.stack(robot.commands), expected, rtol=1e-6, atol=1e-6)
