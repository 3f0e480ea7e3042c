"""gym-aloha's joint-space bimanual tasks, with only the recorded cameras rendered.

gym-aloha's ``AlohaEnv`` renders three 480×640 views (top, angle, front_close) on every step and
returns one; on a CPU that is ~220 ms of a < 1 ms physics step (shared/MEASURED.md). This env uses
the same MuJoCo models and gym-aloha's own task classes for action mapping, joint readout and
reward (so success means exactly what it means in gym-aloha: max reward 4), but drives the
dm_control physics directly and renders only the task's cameras, once per recorded frame, with a
:class:`~edgeflow.sim.config.RenderConfig`'s quality.
"""

from __future__ import annotations

import logging
import os
from typing import Any

import numpy as np

from edgeflow.core.errors import ConfigError
from edgeflow.core.optional import require
from edgeflow.core.policy import IMAGE_PREFIX, STATE_KEY, Observation
from edgeflow.core.sections import TaskConfig
from edgeflow.sim.config import RenderConfig
from edgeflow.sim.tasks import ALOHA_CONTROL_DT_S, ALOHA_STATE_DIM, SimTaskSpec, sim_task_spec

log = logging.getLogger(__name__)

# Headless rendering by default (Mesa's llvmpipe through EGL works here; osmesa is the other option).
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

# Robot qpos entries in gym-aloha's models (2 arms × (6 joints + 2 fingers)); objects follow.
_ROBOT_QPOS = 16


def load_physics(xml_name: str) -> Any:
    """A dm_control ``Physics`` of one of gym-aloha's model files."""
    require("gym_aloha", "the ALOHA simulator")
    from dm_control import mujoco as dm_mujoco
    from gym_aloha.constants import ASSETS_DIR

    return dm_mujoco.Physics.from_xml_path(str(ASSETS_DIR / xml_name))


def control_substeps(physics: Any) -> int:
    """Physics steps per 50 Hz control step (gym-aloha: 0.02 s / 0.002 s = 10)."""
    return max(1, round(ALOHA_CONTROL_DT_S / physics.timestep()))


class CameraRenderer:
    """Renders named cameras of a MuJoCo model at one size and quality (offscreen, one GL context)."""

    def __init__(
        self, physics: Any, cameras: list[str], height_px: int, width_px: int, render: RenderConfig
    ) -> None:
        import mujoco

        model = physics.model.ptr
        known = [model.camera(i).name for i in range(model.ncam)]
        missing = [c for c in cameras if c not in known]
        if missing:
            raise ConfigError(
                f"task.cameras: camera '{missing[0]}' is not in the simulator's model; "
                f"available: {', '.join(known)}"
            )
        # The offscreen buffer and shadow map are sized when the GL context is made: set them first.
        model.vis.quality.offsamples = render.offscreen_samples
        model.vis.quality.shadowsize = render.shadow_size_px
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width_px)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), height_px)
        self.cameras = list(cameras)
        self._data = physics.data.ptr
        self._renderer = mujoco.Renderer(model, height=height_px, width=width_px)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(render.shadows)

    def render(self) -> dict[str, np.ndarray]:
        """One uint8 HWC RGB image per camera, of the current physics state."""
        out = {}
        for cam in self.cameras:
            self._renderer.update_scene(self._data, camera=cam)
            out[cam] = self._renderer.render()
        return out

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def validate_sim_task(task: TaskConfig, physics: Any = None) -> SimTaskSpec:
    """Check that ``task`` is one the simulator can run (robot, env id, dimensions, rates, cameras);
    a one-line ConfigError otherwise. Loads the model (no GL context) to check the camera names."""
    if task.robot != "sim_aloha":
        raise ConfigError(
            f"task.robot={task.robot!r} has no simulator; use a sim task (task=sim_transfer_cube)"
        )
    spec = sim_task_spec(task.env_id)
    if task.state_dim != ALOHA_STATE_DIM or task.action_dim != ALOHA_STATE_DIM:
        raise ConfigError(
            f"task.state_dim/action_dim: the ALOHA sim has {ALOHA_STATE_DIM} joints, "
            f"got {task.state_dim}/{task.action_dim}; set both to {ALOHA_STATE_DIM}"
        )
    if task.sim_fps != round(1 / ALOHA_CONTROL_DT_S):
        raise ConfigError(
            f"task.sim_fps: the ALOHA sim controls at {round(1 / ALOHA_CONTROL_DT_S)} Hz, "
            f"got {task.sim_fps}; set task.sim_fps=50"
        )
    model = (physics or load_physics(spec.joint_xml)).model.ptr
    known = [model.camera(i).name for i in range(model.ncam)]
    missing = [c for c in task.cameras if c not in known]
    if missing:
        raise ConfigError(
            f"task.cameras: camera '{missing[0]}' is not in the simulator's model; "
            f"available: {', '.join(known)}"
        )
    return spec


class SimEnv:
    """One gym-aloha joint-space task at the task's recording rate.

    Action: ``[task.action_dim]`` joint targets (per arm 6 joint angles in rad + a normalized
    gripper opening, 0 closed … 1 open), held for ``sim_fps // record_fps`` 50 Hz control steps.
    Observation: ``observation.state`` float32 ``[state_dim]`` (same layout), and
    ``observation.images.<camera>`` uint8 ``[H, W, 3]`` for each of the task's cameras.
    """

    def __init__(self, task: TaskConfig, render: RenderConfig) -> None:
        self.spec: SimTaskSpec = validate_sim_task(task)
        import gym_aloha.tasks.sim as aloha_sim

        self.task = task
        self.render_config = render
        self.physics = load_physics(self.spec.joint_xml)
        self._task = getattr(aloha_sim, self.spec.joint_task_class)()
        self.max_reward = float(self._task.max_reward)
        self.success_reward = float(task.success_reward)
        self.state_dim = task.state_dim
        self.action_dim = task.action_dim
        self.n_substeps = control_substeps(self.physics)
        self.control_steps_per_frame = task.sim_fps // task.record_fps
        self.max_steps = task.episode_frames
        self._renderer = CameraRenderer(
            self.physics, task.cameras, task.image_height_px, task.image_width_px, render
        )
        self._initial_pose: np.ndarray | None = None
        self._steps = 0
        self._reward_max = 0.0

    # -- episode --------------------------------------------------------------------------------

    def reset(self, seed: int | None = None, object_pose: np.ndarray | None = None) -> Observation:
        """Start an episode: arms at gym-aloha's start pose, objects at ``object_pose`` if given,
        else at gym-aloha's own pose for ``seed`` (``sample_box_pose`` / ``sample_insertion_pose``)."""
        from gym_aloha.constants import START_ARM_POSE

        pose = (
            self.spec.sample_pose(seed) if object_pose is None else np.asarray(object_pose, dtype=np.float64)
        )
        if pose.shape != (self.spec.object_pose_dim,):
            raise ValueError(f"object_pose must have shape ({self.spec.object_pose_dim},), got {pose.shape}")
        physics = self.physics
        with physics.reset_context():
            physics.data.qpos[:_ROBOT_QPOS] = START_ARM_POSE
            np.copyto(physics.data.ctrl, START_ARM_POSE)
            physics.data.qpos[_ROBOT_QPOS : _ROBOT_QPOS + pose.size] = pose
        self._initial_pose = pose.copy()
        self._steps = 0
        self._reward_max = 0.0
        return self._observe()

    def step(
        self, action: np.ndarray, *, render: bool = True
    ) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` for one recorded frame (``render`` False: the observation holds the
        joint state only, for frames nobody looks at).

        Returns ``(obs, reward, terminated, truncated, info)``: ``reward`` is the task's reward,
        the highest over the frame's control steps; ``info["is_success"]`` is whether the episode
        has reached ``task.success_reward`` (gym-aloha's max reward) at any step so far, and
        ``terminated`` equals it; ``truncated`` is set once the episode's length is reached.
        """
        if self._initial_pose is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.action_dim,):
            raise ValueError(f"action must have shape ({self.action_dim},), got {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action contains NaN or Inf")
        reward = 0.0
        for _ in range(self.control_steps_per_frame):
            self._task.before_step(a, self.physics)
            self.physics.step(self.n_substeps)
            reward = max(reward, float(self._task.get_reward(self.physics)))
        self._steps += 1
        self._reward_max = max(self._reward_max, reward)
        success = self._reward_max >= self.success_reward
        info = {"is_success": success, "reward_max": self._reward_max, "step": self._steps}
        return self._observe(render), reward, success, self._steps >= self.max_steps, info

    def observe(self) -> Observation:
        """The current observation (joint state and the task's cameras, rendered now)."""
        return self._observe()

    @property
    def sim_time_s(self) -> float:
        """Simulated time since :meth:`reset` (the physics' own clock)."""
        return float(self.physics.data.time)

    def _observe(self, render: bool = True) -> Observation:
        obs: Observation = {STATE_KEY: self.joint_state()}
        if not render:
            return obs
        for cam, img in self._renderer.render().items():
            obs[IMAGE_PREFIX + cam] = img
        return obs

    # -- inspection -----------------------------------------------------------------------------

    def joint_state(self) -> np.ndarray:
        """Current joint state ``[14]`` float32 (gym-aloha's get_qpos: normalized grippers)."""
        return np.asarray(self._task.get_qpos(self.physics), dtype=np.float32)

    @property
    def initial_object_pose(self) -> np.ndarray | None:
        """Object poses the episode started from (``[7 * n_objects]``: xyz + wxyz per object)."""
        return None if self._initial_pose is None else self._initial_pose.copy()

    def object_pose(self) -> np.ndarray:
        """Current object poses ``[7 * n_objects]``."""
        return np.array(self.physics.data.qpos[_ROBOT_QPOS : _ROBOT_QPOS + self.spec.object_pose_dim])

    def close(self) -> None:
        """Free the GL context and the physics."""
        self._renderer.close()
        self.physics.free()

    def __enter__(self) -> SimEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_sim_env(task: TaskConfig, render: RenderConfig | None = None) -> SimEnv:
    """The simulator for ``task`` (a ``robot: sim_aloha`` task), rendering only its cameras.

    Args:
        task: the task section (env id, cameras, image size, record_fps, episode length).
        render: render quality (default: no shadows, no multisampling).
    """
    return SimEnv(task, render or RenderConfig())
