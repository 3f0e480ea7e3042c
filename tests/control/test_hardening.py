"""What can reach the motors: a NaN in the first (or any) state reading, a robot that errors, unsafe
settings, a truncated graph, and the SO-101's stale cameras and hold-on-fault.

The SO-101 tests build LeRobot's real BiSOFollower and stop at the hardware: its buses and cameras
are replaced by stand-ins that behave like LeRobot's (``sync_read``/``sync_write``/``disconnect``,
reader-thread timestamps), since no arm is attached here.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from edgeflow.control.config import ControlConfig, SafetyConfig
from edgeflow.control.loop import ControlLoop
from edgeflow.control.robots.base import ActResult, RobotObservation, now_s
from edgeflow.control.safety import JointLimits, SafetyFilter, UnsafeActionError, UnsafeStateError
from edgeflow.core.config import from_dict
from edgeflow.core.errors import ConfigError, DataError

from .conftest import DIM

LIMITS = JointLimits(low=np.full(DIM, -1.0), high=np.full(DIM, 1.0), max_step=np.full(DIM, 0.1))


class ConstantPolicy:
    def __init__(self, value: float = 0.2, chunk: int = 10) -> None:
        self.chunk_size, self.action_dim = chunk, DIM
        self.value = value

    def reset(self) -> None:
        pass

    def predict_chunk(self, obs):
        return np.full((self.chunk_size, DIM), self.value, dtype=np.float32)


class ScriptedRobot:
    """A robot whose state readings follow ``states`` (then repeat the last); records commands.
    ``fail_at``: observe() raises OSError on that reading (an unplugged USB device)."""

    name = "scripted"
    cameras: list[str] = []

    def __init__(self, states: list[np.ndarray], fail_at: int | None = None) -> None:
        self.state_dim = self.action_dim = DIM
        self.states, self.fail_at = states, fail_at
        self.reads, self.commands, self.held = 0, [], 0

    def start_episode(self, seed):
        self.reads, self.commands = 0, []

    def observe(self):
        i = self.reads
        self.reads += 1
        if self.fail_at is not None and i >= self.fail_at:
            raise OSError(5, "Input/output error: /dev/ttyACM0")
        s = self.states[min(i, len(self.states) - 1)]
        return RobotObservation(obs={"observation.state": s.astype(np.float32)})

    def act(self, action):
        self.commands.append(np.array(action, copy=True))
        return ActResult()

    def hold(self):
        self.held += 1

    def close(self):
        pass


def run(robot, steps=8, **cfg):
    control = ControlConfig(rate_hz=100.0, n_action_steps=5, **cfg)
    with ControlLoop(ConstantPolicy(), control, SafetyFilter(LIMITS)) as loop:
        return loop.run_episode(robot, max_steps=steps, seed=0)


def test_nan_in_the_first_state_reading_sends_nothing_and_is_a_fault():
    nan_first = np.zeros(DIM)
    nan_first[2] = np.nan
    robot = ScriptedRobot([nan_first, np.zeros(DIM)])
    res = run(robot)
    assert res.stop_reason == "non_finite_state" and "joints [2]" in res.detail
    assert robot.commands == [] and robot.held == 1


def test_nan_state_mid_episode_stops_before_any_nan_command():
    states = [np.zeros(DIM)] * 4 + [np.full(DIM, np.inf)]
    robot = ScriptedRobot(states)
    res = run(robot, steps=20)
    assert res.stop_reason == "non_finite_state"
    # Readings 0-3 are finite (the first one serves tick 0): four commands, then the stop.
    assert len(robot.commands) == 4 and all(np.isfinite(c).all() for c in robot.commands)


def test_every_command_is_finite_and_inside_the_limits_or_speed_limited_toward_them():
    # A policy far outside the limits: every command inside them.
    robot = ScriptedRobot([np.zeros(DIM)])
    control = ControlConfig(rate_hz=100.0, n_action_steps=2, on_late="hold")
    with ControlLoop(ConstantPolicy(value=50.0), control, SafetyFilter(LIMITS)) as loop:
        res = loop.run_episode(robot, max_steps=10, seed=0)
    assert res.n_steps == 10
    for c in robot.commands:
        assert np.isfinite(c).all() and (c >= -1.0).all() and (c <= 1.0).all()
    # A robot that starts (and holds at tick 0) at 5.0, outside the limits [-1, 1], with a policy
    # far outside them: it is brought toward the range one max_step (0.1) a tick, never put at the
    # limit in one tick (that was a jump of 4.0).
    robot = ScriptedRobot([np.full(DIM, 5.0)])
    with ControlLoop(ConstantPolicy(value=50.0), control, SafetyFilter(LIMITS)) as loop:
        res = loop.run_episode(robot, max_steps=10, seed=0)
    assert res.n_steps == 10
    previous = np.full(DIM, 5.0)
    for c in robot.commands:
        assert np.isfinite(c).all()
        np.testing.assert_allclose(c, previous - 0.1, rtol=1e-5)
        previous = c


def test_the_safety_filter_refuses_a_non_finite_state_and_names_the_source():
    f = SafetyFilter(LIMITS)
    with pytest.raises(UnsafeStateError, match=r"joints \[0\]"):
        f.reset(np.array([np.nan] + [0.0] * (DIM - 1)))
    f.reset(np.zeros(DIM))
    with pytest.raises(UnsafeActionError, match="^hold produced a non-finite action"):
        f.apply(np.full(DIM, np.nan), "hold")


def test_a_robot_io_error_is_a_fault_with_a_hold_not_a_traceback():
    robot = ScriptedRobot([np.zeros(DIM)], fail_at=3)
    res = run(robot, steps=20)
    assert res.stop_reason == "robot_error" and "Input/output error" in res.detail
    assert robot.held == 1 and len(robot.commands) == 3  # readings 0-2 served ticks 0-2
    robot = ScriptedRobot([np.zeros(DIM)], fail_at=0)  # unplugged before the first reading
    res = run(robot)
    assert res.stop_reason == "robot_error" and robot.commands == []


@pytest.mark.parametrize(
    ("section", "key", "value", "message"),
    [
        ("safety", "joint_margin_fraction", float("inf"), "joint_margin_fraction must be in"),
        ("safety", "joint_margin_fraction", float("nan"), "joint_margin_fraction must be in"),
        ("safety", "joint_margin_fraction", 5.0, "joint_margin_fraction must be in"),
        (
            "safety",
            "max_joint_speed_fraction_per_s",
            float("inf"),
            "max_joint_speed_fraction_per_s must be in",
        ),
        ("safety", "max_joint_speed_fraction_per_s", 30.0, "max_joint_speed_fraction_per_s must be in"),
        ("safety", "max_step_change_fraction", 0.1, "no longer read; it was per control tick"),
        ("control", "camera_timeout_s", float("inf"), "camera_timeout_s must be a finite number"),
        ("control", "camera_timeout_s", 3600.0, "camera_timeout_s must be in"),
        ("control", "rate_hz", float("inf"), "rate_hz must be a finite number"),
        ("control", "inference_drain_timeout_s", float("inf"), "must be a finite number"),
        ("control", "temporal_ensemble_coeff", float("nan"), "temporal_ensemble_coeff must be a finite"),
        ("control", "temporal_ensemble_coeff", -0.5, r"temporal_ensemble_coeff must be in \[0, 1\]"),
        ("control", "temporal_ensemble_coeff", 5.0, r"temporal_ensemble_coeff must be in \[0, 1\]"),
    ],
)
def test_unsafe_settings_are_refused_at_load_in_one_line(section, key, value, message):
    data = {"safety": {key: value}} if section == "safety" else {key: value}
    if key == "temporal_ensemble_coeff":
        data["n_action_steps"] = 1
    with pytest.raises(ConfigError, match=message) as info:
        from_dict(ControlConfig, data, prefix="control")
    assert "\n" not in str(info.value)
    SafetyConfig(joint_margin_fraction=0.05, max_joint_speed_fraction_per_s=1.0)  # the defaults pass


def test_an_eval_condition_with_a_bad_ensemble_coefficient_is_refused_at_load():
    from edgeflow.control.trials import ConditionConfig

    for bad in (float("inf"), -0.01, 2.0):
        with pytest.raises(ValueError, match=r"temporal_ensemble_coeff must be"):
            ConditionConfig(policy="p", trials=1, n_action_steps=1, temporal_ensemble_coeff=bad)
    ConditionConfig(policy="p", trials=1, n_action_steps=1, temporal_ensemble_coeff=0.0)  # uniform: fine


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("max_relative_target", "inf", r"max_relative_target=inf is refused; valid: a number in \(0, 180\]"),
        ("max_relative_target", "nan", "max_relative_target=nan is refused"),
        ("max_relative_target", "-5", "max_relative_target=-5 is refused"),
        ("max_relative_target", "0", "max_relative_target=0 is refused"),
        ("max_relative_target", "1e9", "max_relative_target=1e9 is refused"),
        ("max_relative_target", "fast", "max_relative_target=fast is refused"),
        ("camera_timeout_s", "inf", r"camera_timeout_s=inf is refused; valid: a number in \[0.001, 10\]"),
        ("camera_timeout_s", "-1", "camera_timeout_s=-1 is refused"),
        ("camera_timeout_s", "nan", "camera_timeout_s=nan is refused"),
        ("camera_fps", "inf", r"camera_fps=inf is refused; valid: a whole number in \[1, 240\]"),
        ("camera_fps", "29.5", "camera_fps=29.5 is refused"),
    ],
)
def test_so101_robot_options_out_of_range_are_one_line_at_load(tmp_path, key, value, message):
    from edgeflow.control.robots.so101 import build_lerobot_config

    from .test_robots import so101_task

    with pytest.raises(ConfigError, match=message) as info:
        build_lerobot_config(so101_task(), {"calibration_dir": str(tmp_path), key: value})
    assert "\n" not in str(info.value) and "so101 robot: --robot-option" in str(info.value)


def test_so101_robot_options_in_range_build_the_lerobot_config(tmp_path):
    pytest.importorskip("lerobot")
    from edgeflow.control.robots.so101 import SO101Robot

    from .test_robots import so101_task

    opts = {"calibration_dir": str(tmp_path), "max_relative_target": "12.5", "camera_timeout_s": "0.3"}
    robot = SO101Robot(so101_task(), {**opts, "camera_fps": "15"})
    assert robot.config.left_arm_config.max_relative_target == 12.5 and robot.camera_timeout_s == 0.3
    assert robot.config.cameras["head"].fps == 15
    robot = SO101Robot(so101_task(), {"calibration_dir": str(tmp_path), "max_relative_target": "none"})
    assert robot.config.right_arm_config.max_relative_target is None and robot.camera_timeout_s == 0.5


def test_a_truncated_onnx_policy_is_one_line(tmp_path, onnx_policy_path):
    from edgeflow.control.policies import load_policy

    cut = tmp_path / "cut.onnx"
    cut.write_bytes(onnx_policy_path.read_bytes()[:2000])
    with pytest.raises(DataError, match="cut.onnx: not a loadable ONNX graph .*truncated or damaged") as info:
        load_policy(cut)
    assert "\n" not in str(info.value)


# ---------------------------------------------------------------------------------------- SO-101


class StandInBus:
    """What LeRobot's FeetechMotorsBus offers the target, recording what reaches the motors."""

    def __init__(self, value: float = 1.0) -> None:
        self.value = value
        self.writes: list[dict] = []
        self.disconnected_with_torque_off: bool | None = None

    def sync_read(self, what, num_retry=0):
        from edgeflow.control.robots.so101 import SO_MOTORS

        return dict.fromkeys(SO_MOTORS, self.value)

    def sync_write(self, what, values):
        self.writes.append(dict(values))

    def disconnect(self, disable_torque: bool = True):
        self.disconnected_with_torque_off = disable_torque


class StandInCamera:
    """LeRobot's OpenCVCamera as the target sees it: a reader thread stamping frames."""

    def __init__(self, hw=(4, 6)) -> None:
        self.frame_lock = threading.Lock()
        self.latest_frame = np.zeros((*hw, 3), dtype=np.uint8)
        self.latest_timestamp = now_s()
        self.stop = threading.Event()
        self.frozen = threading.Event()  # the thread runs on, but no new frame comes
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.wait(0.005):
            if not self.frozen.is_set():
                with self.frame_lock:
                    self.latest_timestamp = now_s()

    def disconnect(self):
        self.stop.set()


@pytest.fixture
def so101(tmp_path):
    pytest.importorskip("lerobot")
    from edgeflow.control.robots import make_robot

    from .test_robots import so101_task

    def make(**options):
        robot = make_robot("so101", so101_task(), {"calibration_dir": str(tmp_path), **options})
        cams = {}
        for arm in (robot.robot.left_arm, robot.robot.right_arm):
            arm.bus = StandInBus()
            arm.cameras = {k: StandInCamera() for k in arm.cameras}
            cams.update({id(c): c for c in arm.cameras.values()})
        robot._connected = True
        return robot, list(cams.values())

    made = []
    yield lambda **o: made.append(make(**o)) or made[-1]
    for _, cams in made:
        for c in cams:
            c.stop.set()


def test_so101_frames_carry_their_capture_time_so_a_stopped_camera_is_stale(so101):
    robot, cams = so101()
    ro = robot.observe()
    assert set(ro.frame_time_s) == set(robot.cameras) and ro.obs["observation.state"].shape == (12,)
    # A camera that stops: its reader thread keeps running but stamps nothing new.
    cams[0].frozen.set()
    time.sleep(0.3)
    ro = robot.observe()
    assert now_s() - min(ro.frame_time_s.values()) > 0.25  # the age the loop's check compares
    # And the loop, with robot.camera_timeout_s from control.camera_timeout_s, stops on it.
    limits = JointLimits(low=np.full(12, -1e3), high=np.full(12, 1e3), max_step=None)
    pol = ConstantPolicy()
    pol.action_dim = 12
    pol.predict_chunk = lambda obs: np.ones((10, 12), dtype=np.float32)
    with ControlLoop(pol, ControlConfig(rate_hz=20.0, camera_timeout_s=0.2), SafetyFilter(limits)) as loop:
        res = loop.run_episode(robot, max_steps=5, seed=0)
    assert res.stop_reason == "camera_stale" and "delivered no frame for" in res.detail


def test_so101_unplugged_camera_is_a_stale_camera_not_a_traceback(so101):
    from edgeflow.control.robots.base import CameraStaleError

    robot, cams = so101()
    for c in cams:
        c.stop.set()
        c.thread.join()  # the reader thread ended (LeRobot's loop stops on DeviceNotConnectedError)
    with pytest.raises(CameraStaleError, match="capture thread is not running: unplugged"):
        robot.observe()


def test_so101_after_a_fault_the_arms_keep_torque_on_unless_asked(so101):
    from edgeflow.control.deploy import release_robot

    robot, _ = so101()
    robot.hold()
    assert robot.robot.left_arm.bus.writes  # Goal_Position = present position
    release_robot(robot, hold=True)
    assert robot.robot.left_arm.bus.disconnected_with_torque_off is False
    assert robot.robot.right_arm.bus.disconnected_with_torque_off is False
    robot, _ = so101(release_torque_on_fault="true")
    robot.robot.disconnect = lambda: setattr(robot, "limp", True)
    release_robot(robot, hold=True)
    assert getattr(robot, "limp", False)


def test_so101_after_the_operators_stop_the_arms_keep_torque_on_unless_release_on_stop(so101):
    from edgeflow.control.deploy import close_mode, release_robot

    robot, _ = so101()
    robot.robot.disconnect = lambda: setattr(robot, "limp", True)  # LeRobot's close: torque off
    release_robot(robot, hold=close_mode("interrupted") == "hold")
    assert robot.robot.left_arm.bus.disconnected_with_torque_off is False
    assert robot.robot.right_arm.bus.disconnected_with_torque_off is False
    assert not getattr(robot, "limp", False)
    robot, _ = so101()
    robot.robot.disconnect = lambda: setattr(robot, "limp", True)
    release_robot(robot, hold=close_mode("interrupted", release_on_stop=True) == "hold")
    assert getattr(robot, "limp", False)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), None])
def test_so101_hold_never_writes_a_non_finite_present_position(so101, caplog, bad):
    robot, _ = so101()
    left, right = robot.robot.left_arm.bus, robot.robot.right_arm.bus
    left_read = left.sync_read
    left.sync_read = lambda what, num_retry=0: {**left_read(what), "elbow_flex": bad}
    with caplog.at_level("ERROR", logger="edgeflow.control.robots.so101"):
        robot.hold()
    assert left.writes == []  # nothing reached the left arm's goal; its torque untouched
    assert right.writes == [dict.fromkeys(right.sync_read("Present_Position"), 1.0)]  # the other arm holds
    msg = "\n".join(r.getMessage() for r in caplog.records)
    assert f"left arm's present position is not finite (elbow_flex={bad})" in msg and "no goal written" in msg


# ------------------------------------------------------------------------------ deploy integrity


@pytest.fixture
def deploy_dir(tmp_path, onnx_policy_path):
    import yaml

    from edgeflow.core.artifacts import stage_output, write_json
    from edgeflow.params.compose import compose_params

    from .test_deploy import REPO

    params = yaml.safe_load(compose_params(["profile=smoke"], conf_dir=REPO / "conf"))
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    write_json(
        tmp_path / "artifacts" / "dataset" / "stats.json",
        {"action": {"min": [-3.0] * DIM, "max": [3.0] * DIM}},
    )
    # The policy as a stage would have written it: inside an output folder with a manifest.
    with stage_output(tmp_path / "artifacts" / "export-onnx", stage="export-onnx") as tmp:
        (tmp / "policy.onnx").write_bytes(onnx_policy_path.read_bytes())
    return tmp_path


@pytest.mark.sim
def test_deploy_refuses_a_changed_policy_and_records_what_ran(deploy_dir):
    import json

    from edgeflow.core.artifacts import sha256_file
    from tests.core.test_integrity import flip_a_weight_byte

    from .test_deploy import _deploy

    policy = deploy_dir / "artifacts" / "export-onnx" / "policy.onnx"
    args = ["--engine", str(policy), "--max-steps", "3", "--quiet"]
    ok = _deploy([*args, "--log-dir", "ok"], deploy_dir)
    assert ok.returncode == 0, ok.stderr
    meta = json.loads((deploy_dir / "ok" / "deploy.json").read_text())
    assert meta["policy_integrity"]["verified"] is True
    assert meta["policy_integrity"]["sha256"] == {"policy.onnx": sha256_file(policy)}
    flip_a_weight_byte(policy)
    bad = _deploy([*args, "--log-dir", "bad"], deploy_dir)
    assert bad.returncode == 2
    lines = [ln for ln in bad.stderr.splitlines() if ln.startswith("edgeflow: error:")]
    assert len(lines) == 1 and "policy.onnx: does not match the sha256" in lines[0], bad.stderr
    assert not (deploy_dir / "bad").exists()
    forced = _deploy([*args, "--log-dir", "forced", "--allow-unverified"], deploy_dir)
    assert forced.returncode == 0, forced.stderr
    meta = json.loads((deploy_dir / "forced" / "deploy.json").read_text())
    assert meta["allow_unverified"] is True and meta["policy_integrity"]["verified"] is False
    assert meta["policy_integrity"]["sha256"] == {"policy.onnx": sha256_file(policy)}
    assert "loading it anyway (--allow-unverified)" in forced.stderr
