"""What differs between gym-aloha's two bimanual tasks: model files, objects, initial poses, reward."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from edgeflow.core.errors import ConfigError

# gym-aloha's joint layout: per arm 6 joints + 1 normalized gripper (0 closed, 1 open).
ALOHA_STATE_DIM = 14
# Physics control period of gym-aloha's tasks (constants.DT) in seconds: 50 Hz.
ALOHA_CONTROL_DT_S = 0.02


@dataclass(frozen=True)
class SimTaskSpec:
    """One gym-aloha task: what edgeflow needs to build its joint-space and end-effector envs."""

    # gym id edgeflow accepts in task.env_id.
    env_id: str
    # Short name (gym-aloha's task name).
    name: str
    # Joint-space model XML in gym_aloha/assets.
    joint_xml: str
    # End-effector (mocap) model XML in gym_aloha/assets.
    ee_xml: str
    # Number of free-floating objects (each 7 qpos: xyz + wxyz quaternion).
    n_objects: int
    # seed → initial object poses, concatenated [7 * n_objects] (gym-aloha's own sampler).
    sample_pose: Callable[[int | None], np.ndarray]
    # Name of gym-aloha's joint-space task class in gym_aloha.tasks.sim (its reward is the criterion).
    joint_task_class: str
    # Name of gym-aloha's end-effector task class in gym_aloha.tasks.sim_end_effector.
    ee_task_class: str

    @property
    def object_pose_dim(self) -> int:
        return 7 * self.n_objects


def _box_pose(seed: int | None) -> np.ndarray:
    from gym_aloha.utils import sample_box_pose

    return np.asarray(sample_box_pose(seed), dtype=np.float64)


def _insertion_pose(seed: int | None) -> np.ndarray:
    from gym_aloha.utils import sample_insertion_pose

    peg, socket = sample_insertion_pose(seed)
    return np.concatenate([peg, socket]).astype(np.float64)


SIM_TASKS: dict[str, SimTaskSpec] = {
    spec.env_id: spec
    for spec in (
        SimTaskSpec(
            env_id="gym_aloha/AlohaTransferCube-v0",
            name="transfer_cube",
            joint_xml="bimanual_viperx_transfer_cube.xml",
            ee_xml="bimanual_viperx_end_effector_transfer_cube.xml",
            n_objects=1,
            sample_pose=_box_pose,
            joint_task_class="TransferCubeTask",
            ee_task_class="TransferCubeEndEffectorTask",
        ),
        SimTaskSpec(
            env_id="gym_aloha/AlohaInsertion-v0",
            name="insertion",
            joint_xml="bimanual_viperx_insertion.xml",
            ee_xml="bimanual_viperx_end_effector_insertion.xml",
            n_objects=2,
            sample_pose=_insertion_pose,
            joint_task_class="InsertionTask",
            ee_task_class="InsertionEndEffectorTask",
        ),
    )
}


def sim_task_spec(env_id: str) -> SimTaskSpec:
    """The spec of a gym-aloha env id; unknown ids raise a one-line ConfigError listing the known ones."""
    try:
        return SIM_TASKS[env_id]
    except KeyError:
        raise ConfigError(
            f"task.env_id: unknown simulator task '{env_id}'; known: {', '.join(SIM_TASKS)}"
        ) from None
