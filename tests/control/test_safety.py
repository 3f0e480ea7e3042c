"""Every command is clamped to the dataset's joint limits (+ margin) and rate limited; NaN is refused."""

from __future__ import annotations

import numpy as np
import pytest

from edgeflow.control.config import SafetyConfig
from edgeflow.control.safety import SafetyFilter, UnsafeActionError, limits_from_stats, load_limits
from edgeflow.core.artifacts import write_json
from edgeflow.core.errors import DataError

STATS = {"action": {"min": [-1.0, 0.0, 2.0], "max": [1.0, 1.0, 2.0], "mean": [0, 0.5, 2], "std": [1, 1, 0]}}


def test_limits_are_dataset_min_max_widened_by_the_margin():
    lim = limits_from_stats(STATS, SafetyConfig(joint_margin_fraction=0.1, max_step_change_fraction=0.25))
    np.testing.assert_allclose(lim.low, [-1.2, -0.1, 2.0])
    np.testing.assert_allclose(lim.high, [1.2, 1.1, 2.0])  # a joint that never moved stays put
    np.testing.assert_allclose(lim.max_step, [0.5, 0.25, 0.0])


def test_commands_are_clamped_then_rate_limited_from_the_previous_command():
    f = SafetyFilter(
        limits_from_stats(STATS, SafetyConfig(joint_margin_fraction=0.1, max_step_change_fraction=0.25))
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
        limits_from_stats(STATS, SafetyConfig(joint_margin_fraction=0.0, max_step_change_fraction=None))
    )
    f.reset(np.zeros(3))
    np.testing.assert_allclose(f.apply(np.array([0.9, -3.0, 9.0])).action, [0.9, 0.0, 2.0])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_are_refused_and_nothing_changes(bad):
    f = SafetyFilter(limits_from_stats(STATS, SafetyConfig()))
    f.reset(np.array([0.0, 0.5, 2.0]))
    with pytest.raises(UnsafeActionError, match="joints \\[1\\]"):
        f.apply(np.array([0.0, bad, 2.0]))
    np.testing.assert_allclose(f.last_command, [0.0, 0.5, 2.0])


def test_wrong_dimension_and_bad_stats_are_one_line_errors(tmp_path):
    f = SafetyFilter(limits_from_stats(STATS, SafetyConfig()))
    with pytest.raises(DataError, match="do not belong together"):
        f.apply(np.zeros(14))
    with pytest.raises(DataError, match="dvc repro dataset"):
        load_limits(tmp_path / "nope.json", SafetyConfig())
    write_json(tmp_path / "s.json", {"action": {"min": [1.0], "max": [0.0]}})
    with pytest.raises(DataError, match="inconsistent"):
        load_limits(tmp_path / "s.json", SafetyConfig())
    with pytest.raises(DataError, match="lack 'action'"):
        limits_from_stats({"observation.state": {}}, SafetyConfig())
