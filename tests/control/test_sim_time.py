"""Simulated time as the master clock, a real-time loop whose world does not wait, and chunk prefetch.

Real policies (a random-weight LeRobot ACT checkpoint, the suite's small ONNX policies), the real
simulator, real latency models; the CPU hog is a real busy subprocess.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from edgeflow.control.config import ControlConfig
from edgeflow.control.latency import FixedLatency, PaperLatency
from edgeflow.control.loop import ControlLoop, WallClock
from edgeflow.control.policies import build_mlp_policy_onnx, load_policy
from tests.control.conftest import DIM, FaultPolicy, RecordingRobot, small_task, wide_safety

pytestmark = pytest.mark.sim


def _sim(policy, robot, max_steps, latency, seed=3, on_step=None, **cfg_kw):
    cfg = ControlConfig(rate_hz=robot.robot.task.record_fps, **cfg_kw)
    with ControlLoop.simulated(policy, cfg, latency) as loop:
        res = loop.run_episode(robot, max_steps=max_steps, seed=seed, on_step=on_step)
    return res, np.stack(robot.commands)


@pytest.fixture(scope="module")
def act_checkpoint(tmp_path_factory):
    """A real LeRobot ACT checkpoint (random weights; tests/engines' small config, chunk 10)."""
    from edgeflow.export.checkpoint import make_random_checkpoint

    root = tmp_path_factory.mktemp("act_ck") / "ck"
    make_random_checkpoint(
        root,
        cameras=["top"],
        height_px=48,
        width_px=64,
        state_dim=DIM,
        action_dim=DIM,
        dim_model=32,
        dim_feedforward=64,
        n_heads=2,
        n_encoder_layers=1,
        n_decoder_layers=1,
        chunk_size=10,
        n_action_steps=10,
        latent_dim=8,
        n_vae_encoder_layers=1,
    )
    return root


@pytest.mark.parametrize(("n_exec", "te"), [(4, None), (1, 0.01)])
def test_zero_latency_reproduces_the_lockstep_actions_bit_for_bit(act_checkpoint, sim_robot, n_exec, te):
    policy = load_policy(act_checkpoint)
    robot = RecordingRobot(sim_robot)
    with ControlLoop.lockstep(policy, rate_hz=50, n_action_steps=n_exec, temporal_ensemble_coeff=te) as loop:
        lock = loop.run_episode(robot, max_steps=23, seed=7)
    lockstep_cmds = np.stack(robot.commands)
    res, sim_cmds = _sim(
        policy, robot, 23, FixedLatency(0.0), seed=7, n_action_steps=n_exec, temporal_ensemble_coeff=te
    )
    assert lock.n_steps == res.n_steps == 23
    assert sim_cmds.dtype == lockstep_cmds.dtype and np.array_equal(sim_cmds, lockstep_cmds)
    assert [s.source for s in res.steps] == [s.source for s in lock.steps]
    assert all(d == 0 for s in res.steps for d in s.chunk_delay_ticks)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_a_fixed_latency_of_k_periods_drops_exactly_the_first_k_actions_of_each_chunk(
    onnx_policy, sim_robot, k
):
    policy = FaultPolicy(onnx_policy, fault_call=-1)
    robot = RecordingRobot(sim_robot)
    n_exec, period_ms = 8, 1e3 / 50
    res, cmds = _sim(policy, robot, 40, FixedLatency(k * period_ms), n_action_steps=n_exec)
    requested = [s.tick for s in res.steps if s.requested]
    assert len(requested) == len(policy.chunks) >= 3
    for r, chunk in zip(requested, policy.chunks, strict=True):
        lands = r + k
        assert k in res.steps[lands].chunk_delay_ticks
        end = min(r + n_exec, len(cmds))
        # The chunk's rows k..n_exec-1 are exactly the commands of its ticks; rows 0..k-1 never ran.
        np.testing.assert_array_equal(cmds[lands:end], chunk[k : end - r])
    # Between chunks the loop ran the previous chunk's tail (rows n_exec..), never a hold.
    assert res.summary()["held_steps"] == 0 and res.summary()["start_steps"] == k


def _hog(n: int) -> list[subprocess.Popen]:
    code = "import time\nt=time.time()+60\nwhile time.time()<t: pass\n"
    return [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]


def test_the_world_advances_one_period_per_tick_at_any_host_load(onnx_policy, task):
    from edgeflow.control.robots.sim import SimRobot

    def run():
        sim = SimRobot(task)
        times: list[float] = []
        robot = RecordingRobot(sim)
        try:
            res, cmds = _sim(
                onnx_policy,
                robot,
                30,
                PaperLatency("fp32", seed=5),
                n_action_steps=6,
                on_step=lambda rec: times.append(sim.env.sim_time_s),
            )
        finally:
            sim.close()
        return res, cmds, np.array(times)

    quiet, quiet_cmds, quiet_t = run()
    hogs = _hog(3)
    try:
        loaded, loaded_cmds, loaded_t = run()
    finally:
        for p in hogs:
            p.kill()
            p.wait(timeout=10)
    period = 1 / task.record_fps
    for t in (quiet_t, loaded_t):
        np.testing.assert_allclose(np.diff(t), period, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(quiet_t, loaded_t)
    np.testing.assert_array_equal(quiet_cmds, loaded_cmds)
    assert [s.chunk_delay_ticks for s in quiet.steps] == [s.chunk_delay_ticks for s in loaded.steps]
    # fp32 on the Orin Nano (~114 ms) is ~6 periods at 50 Hz: chunks do land late.
    assert max(d for s in quiet.steps for d in s.chunk_delay_ticks) >= 5


def test_the_real_time_loop_advances_the_world_by_the_frames_an_injected_stall_missed(onnx_policy):
    from edgeflow.control.robots.sim import SimRobot

    sim = SimRobot(small_task(record_fps=10, episode_length_s=8.0))
    short = SimRobot(small_task(record_fps=10, episode_length_s=3.0))
    stall_tick, stall_s = 4, 0.35
    try:

        def stall(rec):
            if rec.tick == stall_tick:
                time.sleep(stall_s)

        cfg = ControlConfig(rate_hz=10.0, n_action_steps=5)
        with ControlLoop(onnx_policy, cfg, wide_safety(cfg)) as loop:
            assert isinstance(loop.clock, WallClock)
            res = loop.run_episode(sim, max_steps=12, seed=1, on_step=stall)
        missed = [s.missed_frames for s in res.steps]
        # 0.35 s at 10 Hz: the next tick starts >= 3 periods after the stalled one, so >= 2 frames passed.
        assert missed[stall_tick + 1] >= 2, missed
        frames = res.n_steps + sum(missed)
        assert sim.env._steps == frames
        assert sim.env.sim_time_s == pytest.approx(frames / 10, abs=1e-9)
        # The world's time tracks the wall clock's (within a period), not the count of commands.
        assert sim.env.sim_time_s == pytest.approx(res.steps[-1].t_start_s + 0.1, abs=0.1 + 1e-6)
        assert res.summary()["missed_frames"] == sum(missed)
        # A stall longer than what is left of the episode: the world ends inside the gap.
        stall_s = 3.2
        with ControlLoop(onnx_policy, cfg, wide_safety(cfg)) as loop:
            res = loop.run_episode(short, max_steps=25, seed=1, on_step=stall)
        assert res.stop_reason == "robot_done" and res.n_steps <= stall_tick + 1
        assert short.env._steps == 30 == res.n_steps + res.summary()["missed_frames"]
    finally:
        sim.close()
        short.close()


@pytest.fixture(scope="module")
def chunk100_policy(tmp_path_factory):
    path = build_mlp_policy_onnx(
        tmp_path_factory.mktemp("p100") / "mlp100.onnx",
        state_dim=DIM,
        action_dim=DIM,
        chunk_size=100,
        image_key="observation.images.top",
        image_hw=(48, 64),
    )
    return load_policy(path, threads=1)


def test_prefetch_with_a_two_period_latency_never_holds_at_100_action_steps(chunk100_policy):
    from edgeflow.control.robots.sim import SimRobot

    task6 = small_task(episode_length_s=6.0)
    sim = SimRobot(task6)
    try:
        robot = RecordingRobot(sim)
        lat = FixedLatency(2 * 20.0)
        sync, _ = _sim(chunk100_policy, robot, 300, lat, n_action_steps=100)
        policy = FaultPolicy(chunk100_policy, fault_call=-1)
        pre, cmds = _sim(
            policy, robot, 300, lat, n_action_steps=100, prefetch_threshold=0.5, aggregate="latest"
        )
    finally:
        sim.close()
    # Without prefetch every chunk boundary holds the arm for the latency (2 ticks, no tail left).
    assert sync.summary()["held_steps"] == 2 * (sync.summary()["inferences"] - 1) > 0
    s = pre.summary()
    assert s["held_steps"] == 0 and s["start_steps"] == 2 and s["steps"] == 300
    requested = [r.tick for r in pre.steps if r.requested]
    # Asked for when 50 of 100 actions are left; it lands 2 ticks later over the last 48.
    assert requested[:3] == [0, 50, 100]
    # "latest": from its landing tick on, the commands are the new chunk's rows 2, 3, ...
    np.testing.assert_array_equal(cmds[52:58], policy.chunks[1][2:8])


def test_weighted_average_merges_a_prefetched_chunk_with_the_queue_as_lerobot_does(chunk100_policy):
    from edgeflow.control.robots.sim import SimRobot

    sim = SimRobot(small_task(episode_length_s=2.0))
    try:
        robot = RecordingRobot(sim)
        policy = FaultPolicy(chunk100_policy, fault_call=-1)
        _, cmds = _sim(policy, robot, 60, FixedLatency(20.0), n_action_steps=20, prefetch_threshold=0.5)
    finally:
        sim.close()
    old, new = policy.chunks[0], policy.chunks[1]
    # Chunk 1 was asked for at tick 10 (10 of 20 left) and lands at 11, its row 1 meant for tick 11:
    # chunk 0's rows 11..19 still queued are averaged with chunk 1's rows 1..9, then chunk 1 alone.
    expect = (np.float32(0.3) * old[11:20] + np.float32(0.7) * new[1:10]).astype(np.float32)
    np.testing.assert_array_equal(cmds[11:20], expect)
    # Tick 20 runs chunk 1 alone and asks again (10 left); chunk 2 lands at 21 and merges the same way.
    np.testing.assert_array_equal(cmds[20], new[10])
    expect = (np.float32(0.3) * new[11] + np.float32(0.7) * policy.chunks[2][1]).astype(np.float32)
    np.testing.assert_array_equal(cmds[21], expect)
