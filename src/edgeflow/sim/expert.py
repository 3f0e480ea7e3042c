"""The scripted expert of the ACT simulation recipe (Zhao et al., 2023), written for edgeflow.

1. Reset gym-aloha's end-effector model (mocap bodies welded to the grippers) with the episode's
   object pose and read that pose at step 0.
2. Plan time-stamped waypoints per arm (gripper position, orientation, opening) and interpolate
   them linearly every 50 Hz control step; roll the plan out open loop in the end-effector env and
   record the joint positions it produces, with each gripper's *commanded* opening.
3. Replay those joints in the joint-space env (:class:`~edgeflow.sim.env.SimEnv`) from the same
   object pose, at the task's recording rate, recording observations there. Success is judged on
   the replay (gym-aloha's reward reaching its maximum), because that is what the data shows.

The plan is written on ACT's 400-step (8 s) timeline and stretched to the task's episode length.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from edgeflow.core.policy import IMAGE_PREFIX, STATE_KEY
from edgeflow.core.sections import TaskConfig
from edgeflow.sim.config import RenderConfig
from edgeflow.sim.env import SimEnv, control_substeps, load_physics
from edgeflow.sim.tasks import SimTaskSpec, sim_task_spec

log = logging.getLogger(__name__)

# Length of ACT's scripted timeline in 50 Hz control steps (8 s); waypoint times below are on it.
PLAN_STEPS = 400

Waypoint = tuple[float, np.ndarray, np.ndarray, float]  # (t, xyz, quat wxyz, gripper 0 closed … 1 open)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of two wxyz quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def axis_angle_quat(axis: tuple[float, float, float], degrees: float) -> np.ndarray:
    """wxyz quaternion of a rotation of ``degrees`` about ``axis``."""
    half = np.deg2rad(degrees) / 2
    return np.concatenate([[np.cos(half)], np.sin(half) * np.asarray(axis, dtype=np.float64)])


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a (not necessarily unit) wxyz quaternion."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _wp(t: float, xyz: np.ndarray, quat: np.ndarray, gripper: float) -> Waypoint:
    return (float(t), np.asarray(xyz, dtype=np.float64), np.asarray(quat, dtype=np.float64), float(gripper))


@dataclass(frozen=True)
class Scene:
    """What a plan is made from: the start poses and the objects' resting positions at step 0."""

    # Left / right mocap pose at the start [xyz, wxyz].
    left0: np.ndarray
    right0: np.ndarray
    # Resting centre of each object [n_objects, 3] (xy as placed, z where it comes to rest).
    objects: np.ndarray


# Plans are written for the *grasp point* (midway between the finger pads), not the mocap body:
# waypoints give where the grasped object's centre should be. The ACT recipe's numbers assume
# MuJoCo 2.1's weld offsets; deriving the mocap target from the model's own weld and finger
# geometry keeps the plan right on the MuJoCo that is installed.
def plan_transfer_cube(scene: Scene) -> tuple[list[Waypoint], list[Waypoint]]:
    """Right arm picks the cube and meets the left arm at ~(0, 0.5, 0.25), which takes it over."""
    cube = scene.objects[0]
    left0, right0 = scene.left0, scene.right0
    pick = quat_mul(right0[3:], axis_angle_quat((0, 1, 0), -60))
    meet_left = axis_angle_quat((1, 0, 0), 90)
    meet = np.array([0.0, 0.5, 0.25])
    held = meet - [0, 0, CUBE_GRASP_DZ_M]  # where the cube hangs when the right grasp point is at meet
    left = [
        _wp(0, left0[:3], left0[3:], 0),  # rest
        _wp(100, meet + [-0.1, 0, 0], meet_left, 1),  # approach the meeting point, open
        _wp(260, held, meet_left, 1),  # move onto the cube
        _wp(310, held, meet_left, 0),  # close
        _wp(360, held + [-0.1, 0, 0], meet_left, 0),  # pull the cube away
        _wp(400, held + [-0.1, 0, 0], meet_left, 0),  # hold
    ]
    right = [
        _wp(0, right0[:3], right0[3:], 0),  # rest
        _wp(90, cube + [0, 0, 0.08], pick, 1),  # hover above the cube, open
        _wp(130, cube + [0, 0, CUBE_GRASP_DZ_M], pick, 1),  # descend around it
        _wp(170, cube + [0, 0, CUBE_GRASP_DZ_M], pick, 0),  # close
        _wp(200, meet + [0.05, 0, 0], pick, 0),  # carry towards the meeting point
        _wp(220, meet, pick, 0),  # arrive
        _wp(310, meet, pick, 1),  # open (the left arm holds it now)
        _wp(360, meet + [0.1, 0, 0.05], pick, 1),  # retreat
        _wp(400, meet + [0.1, 0, 0.05], pick, 1),  # hold
    ]
    return left, right


def plan_insertion(scene: Scene) -> tuple[list[Waypoint], list[Waypoint]]:
    """Left arm lifts the socket, right arm the peg; they meet at ~(0, 0.5, 0.15) and insert."""
    peg, socket = scene.objects[0], scene.objects[1]
    left0, right0 = scene.left0, scene.right0
    pick_right = quat_mul(right0[3:], axis_angle_quat((0, 1, 0), -60))
    pick_left = quat_mul(right0[3:], axis_angle_quat((0, 1, 0), 60))
    meet = np.array([0.0, 0.5, 0.15])
    # The fingers reach no lower than GRASP_FLOOR_Z_M, so each object hangs below its grasp point
    # by (grasp height - centre height); offset the meeting heights so the centres line up.
    peg_grasp = np.array([*peg[:2], max(peg[2], GRASP_FLOOR_Z_M)])
    socket_grasp = np.array([*socket[:2], max(socket[2], GRASP_FLOOR_Z_M)])
    peg_hang, socket_hang = peg_grasp[2] - peg[2], socket_grasp[2] - socket[2]
    right_meet = meet + [0, 0, peg_hang]
    left_meet = meet + [0, 0, socket_hang]
    left = [
        _wp(0, left0[:3], left0[3:], 0),
        _wp(120, socket_grasp + [0, 0, 0.08], pick_left, 1),  # hover above the socket
        _wp(170, socket_grasp, pick_left, 1),  # descend around it
        _wp(220, socket_grasp, pick_left, 0),  # close
        _wp(285, left_meet + [-0.12, 0, 0], pick_left, 0),  # bring it to the meeting point
        _wp(340, left_meet + [-INSERT_GAP_M, 0, 0], pick_left, 0),  # push towards the peg
        _wp(400, left_meet + [-INSERT_GAP_M, 0, 0], pick_left, 0),
    ]
    right = [
        _wp(0, right0[:3], right0[3:], 0),
        _wp(120, peg_grasp + [0, 0, 0.08], pick_right, 1),  # hover above the peg
        _wp(170, peg_grasp, pick_right, 1),  # descend around it
        _wp(220, peg_grasp, pick_right, 0),  # close
        _wp(285, right_meet + [0.12, 0, 0], pick_right, 0),  # bring it to the meeting point
        _wp(340, right_meet + [INSERT_GAP_M, 0, 0], pick_right, 0),  # insert
        _wp(400, right_meet + [INSERT_GAP_M, 0, 0], pick_right, 0),
    ]
    return left, right


# Lowest height (m) the grasp point reaches with the gripper pitched 60° down before the
# fingertips touch the table (measured in the end-effector model).
GRASP_FLOOR_Z_M = 0.042
# Height above the cube's centre at which the right gripper grasps it (m; cube side 0.04 m): the
# grasp floor above a resting cube's centre (0.02 m). The cube then hangs this much below the grasp.
CUBE_GRASP_DZ_M = 0.022
# Half the distance between peg and socket centres at the end of the insertion (m): the peg
# (0.12 m) reaches the pin (0.08 m, centred in the socket) when the centres are < 0.10 m apart.
INSERT_GAP_M = 0.035

PLANNERS = {"transfer_cube": plan_transfer_cube, "insertion": plan_insertion}


def interpolate(waypoints: list[Waypoint], t: float) -> np.ndarray:
    """Mocap command ``[xyz(3), quat(4), gripper(1)]`` at time ``t`` (linear between waypoints)."""
    times = [w[0] for w in waypoints]
    i = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(waypoints) - 2))
    (t0, p0, q0, g0), (t1, p1, q1, g1) = waypoints[i], waypoints[i + 1]
    f = float(np.clip((t - t0) / (t1 - t0), 0.0, 1.0))
    return np.concatenate([p0 + (p1 - p0) * f, q0 + (q1 - q0) * f, [g0 + (g1 - g0) * f]])


@dataclass(frozen=True)
class _Arm:
    """Where an arm's grasp point sits relative to its mocap body (from the model's weld)."""

    # Grasp point in the mocap body's frame (weld offset + finger-pad midpoint in the gripper).
    grasp_in_mocap: np.ndarray

    def mocap_for(self, wp: Waypoint) -> Waypoint:
        t, grasp_xyz, quat, grip = wp
        return (t, grasp_xyz - quat_to_mat(quat) @ self.grasp_in_mocap, quat, grip)


def _arms(physics) -> tuple[_Arm, _Arm]:
    """Grasp-point offsets of the left and right arm, read from the end-effector model."""
    import mujoco

    model, data = physics.model.ptr, physics.data.ptr
    arms = []
    for i, side in enumerate(("left", "right")):
        weld = next(
            j
            for j in range(model.neq)
            if model.eq_type[j] == mujoco.mjtEq.mjEQ_WELD
            and model.eq_obj2id[j] == model.body(f"vx300s_{side}/gripper_link").id
        )
        rel_pos, rel_quat = model.eq_data[weld, 3:6].copy(), model.eq_data[weld, 6:10].copy()
        g = model.body(f"vx300s_{side}/gripper_link").id
        pads = [
            data.geom_xpos[model.geom(f"vx300s_{side}/10_{f}_gripper_finger").id] for f in ("left", "right")
        ]
        r_g = data.xmat[g].reshape(3, 3)
        pad_in_gripper = r_g.T @ (np.mean(pads, axis=0) - data.xpos[g])
        pad_in_gripper[1] = 0.0  # centred between the fingers whatever their opening
        pad_in_gripper[0] += GRASP_REACH_M
        arms.append(_Arm(grasp_in_mocap=rel_pos + quat_to_mat(rel_quat) @ pad_in_gripper))
        del i
    return arms[0], arms[1]


def _resting_centres(physics, n_objects: int) -> np.ndarray:
    """Each free object's centre where it rests on the table (z from its geoms' lowest face)."""
    model = physics.model.ptr
    out = []
    for k in range(n_objects):
        qadr = 16 + 7 * k
        body = next(
            b
            for b in range(model.nbody)
            if model.body_jntnum[b] and model.jnt_qposadr[model.body_jntadr[b]] == qadr
        )
        lows = [
            model.geom_pos[gi][2] - model.geom_size[gi][2]
            for gi in range(model.body_geomadr[body], model.body_geomadr[body] + model.body_geomnum[body])
        ]
        xyz = np.array(physics.data.qpos[qadr : qadr + 3])
        xyz[2] = TABLE_TOP_Z_M - min(lows)
        out.append(xyz)
    return np.stack(out)


# How far beyond the finger meshes' centres (towards the tips, m) objects are held: the pads
# sit near the tips, and holding there keeps the knuckles off the table.
GRASP_REACH_M = 0.02
# Height of the table top in gym-aloha's scene (m).
TABLE_TOP_Z_M = 0.0


# Impedance of the mocap welds (MuJoCo solimp: dmin, dmax, width). The XML's 0.25 lets gravity
# and contacts pull a gripper several centimetres off its target (measured: 8 cm at the meeting
# point); 0.95 tracks to millimetres.
WELD_SOLIMP = (0.95, 0.99, 0.001)


def stiffen_mocap_welds(physics) -> None:
    """Make the grippers follow their mocap targets closely (see WELD_SOLIMP)."""
    import mujoco

    model = physics.model.ptr
    for j in range(model.neq):
        if model.eq_type[j] == mujoco.mjtEq.mjEQ_WELD:
            model.eq_solimp[j, :3] = WELD_SOLIMP


def rollout_end_effector(
    spec: SimTaskSpec, object_pose: np.ndarray, n_steps: int
) -> tuple[np.ndarray, float]:
    """Roll the plan out open loop in the end-effector model for ``n_steps`` 50 Hz control steps.

    Returns the joint trajectory ``[n_steps + 1, 14]`` (state before each step and after the last;
    grippers are the commanded normalized opening) and the best reward the rollout reached.
    """
    import gym_aloha.tasks.sim_end_effector as aloha_ee
    from gym_aloha.constants import normalize_puppet_gripper_position

    physics = load_physics(spec.ee_xml)
    stiffen_mocap_welds(physics)
    task = getattr(aloha_ee, spec.ee_task_class)()
    try:
        with physics.reset_context():
            task.initialize_robots(physics)
            physics.data.qpos[16 : 16 + object_pose.size] = object_pose
        # Read the scene at step 0 and plan; the plan's waypoints are grasp points → mocap targets.
        scene = Scene(
            left0=np.concatenate([physics.data.mocap_pos[0], physics.data.mocap_quat[0]]),
            right0=np.concatenate([physics.data.mocap_pos[1], physics.data.mocap_quat[1]]),
            objects=_resting_centres(physics, spec.n_objects),
        )
        left_arm, right_arm = _arms(physics)
        left, right = PLANNERS[spec.name](scene)
        left = left[:1] + [left_arm.mocap_for(w) for w in left[1:]]  # the rest pose is a mocap pose
        right = right[:1] + [right_arm.mocap_for(w) for w in right[1:]]
        scale = PLAN_STEPS / n_steps
        substeps = control_substeps(physics)

        def joints() -> np.ndarray:
            q = np.asarray(task.get_qpos(physics), dtype=np.float64)
            ctrl = physics.data.ctrl
            q[6] = normalize_puppet_gripper_position(ctrl[0])
            q[13] = normalize_puppet_gripper_position(ctrl[2])
            return q

        traj = [joints()]
        best = 0.0
        for step in range(n_steps):
            action = np.concatenate([interpolate(left, step * scale), interpolate(right, step * scale)])
            task.before_step(action, physics)
            physics.step(substeps)
            best = max(best, float(task.get_reward(physics)))
            traj.append(joints())
        return np.stack(traj), best
    finally:
        physics.free()


@dataclass
class ExpertEpisode:
    """One scripted demonstration, replayed in the joint-space env at the recording rate."""

    # Seed the object pose was sampled from.
    seed: int
    # Initial object poses [7 * n_objects].
    object_pose: np.ndarray
    # observation.state per frame [frames, state_dim] float32.
    states: np.ndarray
    # Action (joint targets) per frame [frames, action_dim] float32.
    actions: np.ndarray
    # Camera name → frames [frames, H, W, 3] uint8 (empty when rendering was off).
    images: dict[str, np.ndarray] = field(default_factory=dict)
    # Whether the replay reached the task's success reward.
    success: bool = False
    # Best reward of the replay.
    reward_max: float = 0.0
    # Best reward of the end-effector rollout (the plan itself).
    plan_reward_max: float = 0.0

    @property
    def frames(self) -> int:
        return len(self.actions)


def scripted_episode(
    task: TaskConfig, render: RenderConfig, seed: int, *, env: SimEnv | None = None
) -> ExpertEpisode:
    """Plan, roll out and replay one expert demonstration for ``seed``.

    Args:
        task: a sim task (its episode length, record_fps and cameras shape the recording).
        render: render quality of the replay's cameras.
        seed: picks the object pose (gym-aloha's sampler, as ``SimEnv.reset(seed)``).
        env: a joint-space env to reuse across episodes (built and closed here if not given).
    """
    spec = sim_task_spec(task.env_id)
    own = env is None
    env = env or SimEnv(task, render)
    try:
        pose = spec.sample_pose(seed)
        k = env.control_steps_per_frame
        frames = task.episode_frames
        joint_traj, plan_best = rollout_end_effector(spec, pose, frames * k)
        # Frame f holds one target for k control steps: the plan's joints at the end of that hold
        # (k = 1 gives ACT's recipe exactly: the action at step t is the rollout's state at t).
        actions = joint_traj[np.arange(frames) * k + (k - 1)].astype(np.float32)
        obs = env.reset(object_pose=pose)
        states = np.empty((frames, task.state_dim), dtype=np.float32)
        images = {
            cam: np.empty((frames, task.image_height_px, task.image_width_px, 3), dtype=np.uint8)
            for cam in task.cameras
        }
        info: dict = {"is_success": False, "reward_max": 0.0}
        for f in range(frames):
            states[f] = obs[STATE_KEY]
            for cam in task.cameras:
                images[cam][f] = obs[IMAGE_PREFIX + cam]
            obs, _, _, _, info = env.step(actions[f])
        log.debug("seed %d: plan reward %.0f, replay reward %.0f", seed, plan_best, info["reward_max"])
        return ExpertEpisode(
            seed=seed,
            object_pose=pose,
            states=states,
            actions=actions,
            images=images,
            success=bool(info["is_success"]),
            reward_max=float(info["reward_max"]),
            plan_reward_max=plan_best,
        )
    finally:
        if own:
            env.close()
