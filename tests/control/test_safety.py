"""Every command is clamped to the dataset's joint limits (+ margin) and speed limited; NaN is refused."""

from __future__ import annotations

import numpy as np
import pytest

from edgeflow.control.config import SafetyConfig
from edgeflow.control.safety import SafetyFilter, UnsafeActionError, limits_from_stats, load_limits
from edgeflow.core.artifacts import write_json
from edgeflow.core.config import from_dict
from edgeflow.core.errors import ConfigError, DataError

STATS = {"action": {"min": [-1.0, 0.0, 2.0], "max": [1.0, 1.0, 2.0], "mean": [0, 0.5, 2], "std": [1, 1, 0]}}


def test_limits_are_dataset_min_max_widened_by_the_margin():
    lim = limits_from_stats(
        STATS, SafetyConfig(joint_margin_fraction=0.1, max_joint_speed_fraction_per_s=2.5), rate_hz=10.0
    )
    np.testing.assert_allclose(lim.low, [-1.2, -0.1, 2.0])
    np.testing.assert_allclose(lim.high, [1.2, 1.1, 2.0])  # a joint that never moved stays put
    np.testing.assert_allclose(lim.max_step, [0.5, 0.25, 0.0])


def test_commands_are_clamped_then_rate_limited_from_the_previous_command():
    f = SafetyFilter(
        limits_from_stats(
            STATS, SafetyConfig(joint_margin_fraction=0.1, max_joint_speed_fraction_per_s=2.5), rate_hz=10.0
        )
    )
    f.reset(np.array([0.0, 0.5, 2.0]))
    c = f.apply(np.array([5.0, 0.6, 2.5]))
    # clamp: [1.2, 0.6, 2.0]; then at most [0.5, 0.25, 0] from the measured state [0, 0.5, 2]
    np.testing.assert_allclose(c.action, [0.5, 0.6, 2.0], rtol=1e-6)
    assert (c.clamped_joints, c.rate_limited_joints) == (2, 1)
    c = f.apply(np.array([5.0, 0.6, 2.0]))
    np.testing.assert_allclose(c.action, [1.0, 0.6, 2.0], rtol=1e-6)  # next step: another 0.5
    c = f.apply(np.array([-5.0, -5.0, 2.0]))
    np.testing.assert_allclose(c.action, [0.5, 0.35, 2.0], rtol=1e-6)


def test_without_a_rate_limit_only_the_joint_limits_apply():
    f = SafetyFilter(
        limits_from_stats(
            STATS, SafetyConfig(joint_margin_fraction=0.0, max_joint_speed_fraction_per_s=None), rate_hz=10.0
        )
    )
    f.reset(np.zeros(3))
    np.testing.assert_allclose(f.apply(np.array([0.9, -3.0, 9.0])).action, [0.9, 0.0, 2.0])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_are_refused_and_nothing_changes(bad):
    f = SafetyFilter(limits_from_stats(STATS, SafetyConfig(), rate_hz=10.0))
    f.reset(np.array([0.0, 0.5, 2.0]))
    with pytest.raises(UnsafeActionError, match="joints \\[1\\]"):
        f.apply(np.array([0.0, bad, 2.0]))
    np.testing.assert_allclose(f.last_command, [0.0, 0.5, 2.0])


def test_wrong_dimension_and_bad_stats_are_one_line_errors(tmp_path):
    f = SafetyFilter(limits_from_stats(STATS, SafetyConfig(), rate_hz=10.0))
    with pytest.raises(DataError, match="do not belong together"):
        f.apply(np.zeros(14))
    with pytest.raises(DataError, match="dvc repro dataset"):
        load_limits(tmp_path / "nope.json", SafetyConfig(), rate_hz=10.0)
    write_json(tmp_path / "s.json", {"action": {"min": [1.0], "max": [0.0]}})
    with pytest.raises(DataError, match="inconsistent"):
        load_limits(tmp_path / "s.json", SafetyConfig(), rate_hz=10.0)
    with pytest.raises(DataError, match="lack 'action'"):
        limits_from_stats({"observation.state": {}}, SafetyConfig(), rate_hz=10.0)


# One joint, range [-10, 10] (span 20): margin 0.025 puts the limit at 10.5; 0.5 of the range per
# second at 10 Hz is a step of 1.0 per tick.
ONE_JOINT = {"action": {"min": [-10.0], "max": [10.0]}}


def test_a_start_outside_the_range_moves_toward_the_limit_by_one_step_not_onto_it(caplog):
    cfg = SafetyConfig(joint_margin_fraction=0.025, max_joint_speed_fraction_per_s=0.5)
    f = SafetyFilter(limits_from_stats(ONE_JOINT, cfg, rate_hz=10.0))
    with caplog.at_level("WARNING", logger="edgeflow.control.safety"):
        f.reset(np.array([40.0]))
    assert "starts outside the demonstrations' joint range" in caplog.text and "[0]" in caplog.text
    # Whatever the policy asks (inside the range, or a hold of the measured state), the first
    # command moves 1.0 toward the limit 10.5, not 29.5 onto it.
    for target in (0.0, 40.0, -100.0):
        f.reset(np.array([40.0]))
        c = f.apply(np.array([target]))
        np.testing.assert_allclose(c.action, [39.0])
        assert c.rate_limited_joints == 1
    # It keeps moving one step a tick, and from inside the range the limits hold again.
    commands = [float(f.apply(np.array([0.0])).action[0]) for _ in range(40)]
    assert np.all(np.abs(np.diff([39.0, *commands])) <= 1.0 + 1e-6)
    assert commands[28] == pytest.approx(10.0) and commands[-1] == pytest.approx(0.0)
    f.reset(np.array([0.0]))
    assert [float(f.apply(np.array([99.0])).action[0]) for _ in range(12)][-1] == pytest.approx(10.5)


def test_the_speed_limit_is_per_second_whatever_the_control_rate():
    cfg = SafetyConfig(joint_margin_fraction=0.0)  # the default: the whole range in one second
    for rate_hz in (10.0, 100.0, 1000.0):
        f = SafetyFilter(limits_from_stats(ONE_JOINT, cfg, rate_hz=rate_hz))
        np.testing.assert_allclose(f.limits.max_step, [20.0 / rate_hz])
        f.reset(np.array([-10.0]))
        ticks = 0
        while float(f.apply(np.array([10.0])).action[0]) < 10.0 - 1e-9:
            ticks += 1
        # a full-range move takes one second of ticks at every rate (it took 10 ms at 1000 Hz)
        assert (ticks + 1) / rate_hz == pytest.approx(1.0, abs=1.5 / rate_hz)
    with pytest.raises(DataError, match="rate_hz must be a positive finite number"):
        limits_from_stats(ONE_JOINT, cfg, rate_hz=0.0)


def test_the_old_per_tick_key_is_refused_naming_the_per_second_one():
    with pytest.raises(ConfigError) as info:
        from_dict(SafetyConfig, {"max_step_change_fraction": 0.1}, prefix="control.safety")
    msg = str(info.value)
    assert msg.startswith("control.safety.max_step_change_fraction: no longer read")
    assert "max_joint_speed_fraction_per_s" in msg and "rate_hz" in msg and "\n" not in msg
    assert SafetyConfig().max_joint_speed_fraction_per_s == 1.0  # 0.1 per tick at the default 10 Hz
