"""The ``sim`` robot target: gym-aloha through :func:`edgeflow.sim.make_sim_env`.

One command = one ``SimEnv.step`` (``1 / task.record_fps`` of simulated time, gym-aloha's 50 Hz
physics underneath; the loop runs at ``record_fps``, which the eval config checks). On the simulated
clock that is the whole story: one tick, one period of world. In real time the world does not wait
either: a tick that starts late first calls :meth:`SimRobot.elapse` for the frames that passed,
holding the last command, as an arm would.
Frames are rendered synchronously in ``act``, so they are always fresh; the camera-timeout path is
exercised by the SO-101 target and by the fault tests. The lockstep loop that
:mod:`edgeflow.evaluation` runs drives the same target around the harness's own env (``env=``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from edgeflow.control.robots.base import ActResult, RobotObservation, now_s
from edgeflow.core.errors import ConfigError
from edgeflow.core.policy import IMAGE_PREFIX, STATE_KEY, Observation
from edgeflow.core.sections import TaskConfig


class SimRobot:
    """gym-aloha as a robot target; optionally keeps camera frames for a video.

    Args:
        task: the task section (env id, cameras, image size, rates).
        render: the simulator's render quality (``env`` None only).
        record_camera: camera whose frames :attr:`frames` keeps while :attr:`recording` is set, or a
            list of cameras kept side by side in one frame (same height, in the list's order).
        env: an existing :class:`edgeflow.sim.SimEnv` of ``task`` to drive instead of building
            one; its owner closes it (``close`` leaves it open).
    """

    name = "sim"

    def __init__(
        self,
        task: TaskConfig,
        render: Any = None,
        record_camera: str | Sequence[str] | None = None,
        *,
        env: Any = None,
    ) -> None:
        cameras = [record_camera] if isinstance(record_camera, str) else list(record_camera or [])
        for cam in cameras:
            if cam not in task.cameras:
                raise ConfigError(
                    f"video camera '{cam}' is not one of the task's cameras: {', '.join(task.cameras)}"
                )
        self.task = task
        self._owns_env = env is None
        if env is None:
            from edgeflow.sim import make_sim_env

            env = make_sim_env(task, render)
        self.env = env
        self.state_dim = task.state_dim
        self.action_dim = task.action_dim
        self.cameras = list(task.cameras)
        self.record_camera = record_camera
        self._record_keys = [IMAGE_PREFIX + c for c in cameras]
        self.recording = False
        self.frames: list[np.ndarray] = []
        self._obs: Observation | None = None
        self._t_frame = 0.0
        self._last_command: np.ndarray | None = None
        # Privileged state per command, for classifying failures (edgeflow.control.failures):
        # gym-aloha's reward after each command, and the first object's height (reset height first).
        self.rewards: list[float] = []
        self.object_z_m: list[float] = []

    @classmethod
    def from_options(cls, task: TaskConfig, options: Mapping[str, Any]) -> SimRobot:
        unknown = set(options) - {"render", "record_camera"}
        if unknown:
            raise ConfigError(
                f"sim robot: unknown option '{sorted(unknown)[0]}'; valid: render, record_camera"
            )
        return cls(task, options.get("render"), options.get("record_camera"))

    def start_episode(self, seed: int | None) -> None:
        self._obs = self.env.reset(seed=seed)
        self._t_frame = now_s()
        self._last_command = None
        self.frames = []
        self.rewards = []
        self.object_z_m = [self._object_z()]
        self._keep_frame()

    def _object_z(self) -> float:
        pose = self.env.object_pose()
        return float(pose[2]) if pose.size >= 3 else 0.0

    def _keep_frame(self) -> None:
        if self.recording and self._record_keys and self._obs is not None:
            images = [self._obs[k] for k in self._record_keys]
            self.frames.append(images[0] if len(images) == 1 else np.concatenate(images, axis=1))

    def observe(self) -> RobotObservation:
        if self._obs is None:
            raise RuntimeError("start_episode() before observe()")
        return RobotObservation(obs=self._obs, frame_time_s=dict.fromkeys(self.cameras, self._t_frame))

    def act(self, action: np.ndarray) -> ActResult:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._obs = obs
        self._t_frame = now_s()
        self._last_command = np.asarray(action, dtype=np.float32)
        self.rewards.append(float(reward))
        self.object_z_m.append(self._object_z())
        self._keep_frame()
        return ActResult(
            success=bool(info["is_success"]),
            done=bool(terminated or truncated),
            info={"reward": float(reward), "step": int(info["step"])},
        )

    def elapse(self, frames: int) -> ActResult:
        """Advance the world ``frames`` recorded frames holding the last command (the start pose before
        the first): the time a late real-time tick let pass. Only the frame the world ends on is
        rendered (the next observation); the video repeats it, so that it keeps the world's time."""
        if self._obs is None:
            raise RuntimeError("start_episode() before elapse()")
        command = self._last_command if self._last_command is not None else self._obs[STATE_KEY]
        success = done = False
        reward, stepped = 0.0, 0
        for _ in range(int(frames)):
            _, reward, terminated, truncated, info = self.env.step(command, render=False)
            stepped += 1
            self.rewards.append(float(reward))
            self.object_z_m.append(self._object_z())
            success = success or bool(info["is_success"])
            done = bool(terminated or truncated)
            if done:
                break
        if stepped:
            self._obs = self.env.observe()
            self._t_frame = now_s()
            for _ in range(stepped):
                self._keep_frame()
        return ActResult(success=success, done=done, info={"reward": float(reward), "frames": stepped})

    def hold(self) -> None:
        # The sim's position actuators keep the last target; nothing advances until the next step.
        pass

    def close(self) -> None:
        if self._owns_env:
            self.env.close()
