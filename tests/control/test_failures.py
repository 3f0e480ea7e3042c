"""Failure classification of closed-loop trials from the simulator's privileged state."""

from __future__ import annotations

import pytest

from edgeflow.control.failures import FAILURE_MODES, classify_trial, failure_counts


def _c(**kw):
    base = dict(success=False, stop_reason="max_steps", steps=100, held_steps=0, rewards=[0.0] * 100)
    base.update(kw)
    return classify_trial(**base)


def test_each_rule_in_its_order():
    lifted = [0.0] * 20 + [2.0] * 30 + [0.0] * 50
    z_dropped = [0.02] + [0.02] * 20 + [0.15] * 30 + [0.02] * 50
    z_held = [0.02] + [0.02] * 20 + [0.15] * 80
    assert _c(success=True, rewards=[4.0]).mode == "success"
    # a fault stop wins over what the arm did
    assert _c(stop_reason="camera_stale", rewards=lifted).mode == "safety_stop"
    assert "camera_stale" in _c(stop_reason="camera_stale").detail
    # 10 % held commands: latency decided the trial
    assert _c(held_steps=10).mode == "stale_inference" and _c(held_steps=9).mode == "never_grasped"
    # touched (reward 1) is not grasped
    assert _c(rewards=[1.0] * 100).mode == "never_grasped"
    assert _c(rewards=lifted, object_z_m=z_dropped).mode == "dropped"
    out = _c(rewards=lifted, object_z_m=z_held)
    assert out.mode == "timeout" and out.final_lift_m == pytest.approx(0.13) and out.max_reward == 2.0
    # without heights, the last reward decides
    assert _c(rewards=[0.0] * 50 + [3.0] * 50).mode == "timeout"
    assert _c(rewards=lifted).mode == "dropped"


def test_counts_list_every_mode():
    counts = failure_counts(["success", "dropped", "dropped"])
    assert list(counts) == list(FAILURE_MODES) and counts["dropped"] == 2 and counts["timeout"] == 0
