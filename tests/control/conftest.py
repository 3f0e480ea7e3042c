"""Fixtures of the control tests: a small sim task, small real ONNX policies, fault-injecting wrappers.

The wrappers run the real policy / the real simulator and change one thing at one moment (an
inference that sleeps, a chunk of NaN, a camera whose frames stop coming) — fault injection on real
compute, not mocks.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from edgeflow.control.config import ControlConfig, SafetyConfig
from edgeflow.control.policies import build_mlp_policy_onnx, load_policy
from edgeflow.control.robots.base import ActResult, RobotObservation
from edgeflow.control.safety import SafetyFilter, limits_from_stats
from edgeflow.core.sections import TaskConfig
from tests.conftest import sim_task_config

CHUNK = 20
DIM = 14


def small_task(**kw) -> TaskConfig:
    return sim_task_config(
        **{
            "state_dim": DIM,
            "action_dim": DIM,
            "image_height_px": 48,
            "image_width_px": 64,
            "episode_length_s": 2.0,
            **kw,
        }
    )


@pytest.fixture(scope="session")
def task() -> TaskConfig:
    return small_task()


@pytest.fixture(scope="session")
def onnx_policy_path(tmp_path_factory) -> Path:
    return build_mlp_policy_onnx(
        tmp_path_factory.mktemp("policy") / "mlp.onnx",
        state_dim=DIM,
        action_dim=DIM,
        chunk_size=CHUNK,
        image_key="observation.images.top",
        image_hw=(48, 64),
    )


@pytest.fixture(scope="session")
def onnx_policy(onnx_policy_path):
    return load_policy(onnx_policy_path, threads=1)


WIDE_STATS = {"action": {"min": [-4.0] * DIM, "max": [4.0] * DIM}}


def wide_safety(cfg: ControlConfig | None = None) -> SafetyFilter:
    """Limits that never bind (for tests about timing and ensembling)."""
    rate_hz = cfg.rate_hz if cfg is not None else 10.0  # no speed limit: the rate changes nothing
    return SafetyFilter(
        limits_from_stats(WIDE_STATS, SafetyConfig(max_joint_speed_fraction_per_s=None), rate_hz=rate_hz)
    )


@pytest.fixture(scope="module")
def sim_robot(task):
    from edgeflow.control.robots import make_robot

    robot = make_robot("sim", task, {})
    yield robot
    robot.close()


class FaultPolicy:
    """A real policy whose ``fault_call``-th inference sleeps ``stall_s`` or returns NaN."""

    def __init__(
        self, policy, fault_call: int, stall_s: float = 0.0, nan: bool = False, fail: bool = False
    ) -> None:
        self.policy, self.fault_call, self.stall_s, self.nan, self.fail = (
            policy,
            fault_call,
            stall_s,
            nan,
            fail,
        )
        self.chunk_size, self.action_dim = policy.chunk_size, policy.action_dim
        self.calls = 0
        self.chunks: list[np.ndarray] = []

    def reset(self) -> None:
        self.policy.reset()

    def predict_chunk(self, obs):
        self.calls += 1
        chunk = self.policy.predict_chunk(obs)
        if self.calls == self.fault_call:
            if self.stall_s:
                time.sleep(self.stall_s)
            if self.fail:
                raise RuntimeError("engine lost its device")
            if self.nan:
                chunk = chunk.copy()
                chunk[0, 3] = np.nan
        self.chunks.append(chunk.copy())
        return chunk


class RecordingRobot:
    """A real robot target that records every command it receives; optionally its cameras freeze
    (the frame and its capture time stop updating) from command ``freeze_after`` on."""

    def __init__(self, robot, freeze_after: int | None = None) -> None:
        self.robot = robot
        self.name, self.state_dim, self.action_dim, self.cameras = (
            robot.name,
            robot.state_dim,
            robot.action_dim,
            robot.cameras,
        )
        self.freeze_after = freeze_after
        self.commands: list[np.ndarray] = []
        self.held = 0
        self._frozen: RobotObservation | None = None

    def start_episode(self, seed):
        self.commands, self._frozen = [], None
        self.robot.start_episode(seed)

    def observe(self) -> RobotObservation:
        if self._frozen is not None:
            return self._frozen
        ro = self.robot.observe()
        if self.freeze_after is not None and len(self.commands) >= self.freeze_after:
            self._frozen = ro
        return ro

    def act(self, action) -> ActResult:
        self.commands.append(np.array(action, copy=True))
        return self.robot.act(action)

    def hold(self):
        self.held += 1
        self.robot.hold()

    def close(self):
        pass
