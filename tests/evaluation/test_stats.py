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


# Cavo et al. (2012), complete response before and after consolidation therapy: the paired 2x2 table
# [[59, 6], [16, 80]] of Fagerland, Lydersen and Laake, "Statistical Analysis of Contingency Tables"
# (2017), chapter 8 (and Stat Med 2014; 33: 2850-75), whose published 95 % intervals for
# p_1+ - p_+1 (estimate -0.0621) are these.
CAVO = {"both": 59, "only_a": 6, "only_b": 16, "neither": 80}


def test_tango_interval_matches_the_published_value():
    from edgeflow.core.stats import tango_interval

    low, high = tango_interval(CAVO["only_a"], CAVO["only_b"], 161)
    assert (round(low, 4), round(high, 4)) == (-0.1240, -0.0054)


def test_newcombe_paired_interval_matches_the_published_value():
    from edgeflow.core.stats import newcombe_paired_interval

    low, high = newcombe_paired_interval(**CAVO)
    assert (round(low, 4), round(high, 4)) == (-0.1186, -0.0046)


def test_mcnemar_exact_matches_the_published_value():
    assert round(mcnemar_exact(6, 16), 6) == 0.052479  # the book's exact conditional McNemar test


def test_noninferiority_needs_evidence_not_the_absence_of_a_difference():
    from edgeflow.core.stats import paired_noninferiority

    # 20 pairs, identical outcomes: no difference seen, but 20 trials cannot exclude -10 points.
    small = paired_noninferiority(0, 0, 20, margin=0.10)
    assert small["diff"] == 0 and not small["noninferior"] and small["low"] < -0.10
    # the same agreement over 100 pairs does exclude it
    big = paired_noninferiority(0, 0, 100, margin=0.10)
    assert big["noninferior"] and big["p_value"] < 0.05 and big["low"] > -0.10
    # a candidate 12 points worse is never non-inferior at a 10-point margin
    worse = paired_noninferiority(0, 12, 100, margin=0.10)
    assert not worse["noninferior"] and worse["p_value"] > 0.5
    # test and interval agree: p < alpha exactly when the one-sided bound clears the margin
    for b, c, n in ((3, 5, 60), (1, 4, 50), (6, 2, 40), (0, 3, 80)):
        r = paired_noninferiority(b, c, n)
        assert r["noninferior"] == (r["p_value"] < 0.05)


def test_exact_power_agrees_with_simulation_and_the_trials_needed_reach_it():
    import numpy as np

    from edgeflow.core.stats import (
        paired_noninferiority,
        paired_noninferiority_power,
        paired_trials_needed,
    )

    rng = np.random.default_rng(0)
    n, pa, pb = 40, 0.06, 0.04
    draws = rng.multinomial(n, [pa, pb, 1 - pa - pb], size=4000)
    sim = np.mean([paired_noninferiority(int(b), int(c), n)["noninferior"] for b, c, _ in draws])
    exact = paired_noninferiority_power(n, pa, pb)
    assert abs(sim - exact) < 3 * np.sqrt(exact * (1 - exact) / 4000) + 1e-3
    need = paired_trials_needed(0.05, 0.05, margin=0.10, power=0.80)
    assert need is not None and 50 <= need <= 120
    assert paired_noninferiority_power(need, 0.05, 0.05) >= 0.80 > paired_noninferiority_power(20, 0.05, 0.05)
    # the asymptotic size (Lu and Bean) is the right order: (z_.95 + z_.8)^2 psi / margin^2 = 62
    assert abs(need - 62) < 25
    assert paired_trials_needed(0.0, 0.15, margin=0.10) is None  # truly 15 points worse
