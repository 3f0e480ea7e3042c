"""edgeflow.core.stats, the one home of the success statistics (harness, eval stage, report)."""

from __future__ import annotations

import pytest

from edgeflow.core.stats import Z95, mcnemar_exact, paired_table, two_sided_z, wilson_interval


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [
        # Wilson 95 % score intervals (z = 1.959964), e.g. Brown, Cai & DasGupta (2001); R's prop.test(correct=FALSE)
        (19, 20, 0.763869, 0.991123),
        (0, 10, 0.0, 0.277540),
        (5, 10, 0.236590, 0.763410),
        (10, 10, 0.722460, 1.0),
        (1, 3, 0.061490, 0.792340),
    ],
)
def test_wilson_interval_known_values(k, n, low, high):
    for z in (Z95, two_sided_z(0.05)):  # the default and the report's alpha = 0.05
        lo, hi = wilson_interval(k, n, z)
        assert lo == pytest.approx(low, abs=1e-5) and hi == pytest.approx(high, abs=1e-5)


def test_wilson_interval_rejects_bad_counts():
    with pytest.raises(ValueError, match="trials must be > 0"):
        wilson_interval(0, 0)
    with pytest.raises(ValueError, match="successes must be in 0..3"):
        wilson_interval(4, 3)


def test_two_sided_z_is_the_normal_quantile():
    assert two_sided_z(0.05) == pytest.approx(Z95, abs=1e-12)
    assert two_sided_z(0.01) == pytest.approx(2.5758293035489, abs=1e-12)
    assert two_sided_z(0.1) == pytest.approx(1.6448536269514722, abs=1e-12)


def test_mcnemar_exact_is_the_two_sided_binomial_on_discordant_pairs():
    a = [True] * 6 + [False] * 4
    b = [True] * 2 + [False] * 4 + [True] * 1 + [False] * 3  # only_a = 4, only_b = 1
    t = paired_table(a, b)
    assert t == {"pairs": 10, "both": 2, "only_a": 4, "only_b": 1, "neither": 3}
    assert mcnemar_exact(t["only_a"], t["only_b"]) == pytest.approx(2 * (1 + 5) / 32)  # 0.375
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(3, 3) == 1.0
    assert mcnemar_exact(0, 5) == pytest.approx(0.0625)
    assert mcnemar_exact(8, 0) == pytest.approx(2 / 256)
    with pytest.raises(ValueError, match="differ in length"):
        paired_table([True], [True, False])
