"""Wilson intervals and Newcombe's paired difference, against cases worked by hand."""

import pytest

from common.stats import paired_difference, paired_table, wilson

# z = 1.959964 (95%), z^2 = 3.841459; Wilson: (k + z^2/2 -+ z sqrt(k(n-k)/n + z^2/4)) / (n + z^2)
WILSON = {
    # 0/10: lo = 0 exactly; hi = (z^2/2 + z * z/2) / (10 + z^2) = 3.841459 / 13.841459 = 0.277533
    (0, 10): (0.0, 0.277533),
    # 5/10: (5 + 1.920729 -+ z sqrt(2.5 + 0.960365)) / 13.841459 = (6.920729 -+ 3.645936) / 13.841459
    (5, 10): (0.236593, 0.763407),
    # 95/100: (95 + 1.920729 -+ z sqrt(4.75 + 0.960365)) / 103.841459 = (96.920729 -+ 4.683602) / 103.841459
    (95, 100): (0.888250, 0.978456),
    # 100/100: lo = (100 + z^2/2 - z * z/2) / 103.841459 = 100 / 103.841459 = 0.963007; hi = 1 exactly
    (100, 100): (0.963007, 1.0),
}


@pytest.mark.parametrize("k,n", list(WILSON))
def test_wilson_matches_the_hand_computed_intervals(k, n):
    lo, hi = wilson(k, n)
    assert lo == pytest.approx(WILSON[k, n][0], abs=1e-6) and hi == pytest.approx(WILSON[k, n][1], abs=1e-6)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_wilson_ends_are_exact_and_bad_counts_are_refused():
    assert wilson(0, 1)[0] == 0.0 and wilson(7, 7)[1] == 1.0
    assert wilson(5, 10, confidence=0.5)[1] < wilson(5, 10)[1] < wilson(5, 10, confidence=0.99)[1]
    for k, n in ((0, 0), (-1, 5), (6, 5)):
        with pytest.raises(ValueError, match="successes"):
            wilson(k, n)
    with pytest.raises(ValueError, match="confidence"):
        wilson(1, 2, confidence=1.0)


def _pairs(both, first_only, second_only, neither):
    first = [True] * both + [True] * first_only + [False] * second_only + [False] * neither
    second = [True] * both + [False] * first_only + [True] * second_only + [False] * neither
    return first, second


def test_paired_difference_phi_zero_by_hand():
    # a=1 both, b=1 first only, c=7 second only, d=12 neither; n=21.
    # p1 = 2/21 = 0.095238, p2 = 8/21 = 0.380952, D = (b - c)/n = -6/21 = -0.285714.
    # Wilson 2/21: (3.920729 -+ z sqrt(38/21 + 0.960365)) / 24.841459 = (3.920729 -+ 3.261965) / 24.841459
    #   -> l1 = 0.026519, u1 = 0.289141.  Wilson 8/21: (9.920729 -+ z sqrt(104/21 + 0.960365)) / 24.841459
    #   = (9.920729 -+ 4.765875) / 24.841459 -> l2 = 0.207510, u2 = 0.591213.
    # ad - bc = 12 - 7 = 5 lies in [0, n/2 = 10.5]: phi = 0.
    # lo = D - sqrt((p1 - l1)^2 + (u2 - p2)^2) = -0.285714 - sqrt(0.068719^2 + 0.210261^2) = -0.506920
    # hi = D + sqrt((p2 - l2)^2 + (u1 - p1)^2) = -0.285714 + sqrt(0.173442^2 + 0.193903^2) = -0.025559
    r = paired_difference(*_pairs(1, 1, 7, 12))
    assert (r["both"], r["first_only"], r["second_only"], r["neither"], r["episodes"]) == (1, 1, 7, 12, 21)
    assert r["diff"] == pytest.approx(-0.285714, abs=1e-6)
    assert r["lo"] == pytest.approx(-0.506920, abs=1e-5) and r["hi"] == pytest.approx(-0.025559, abs=1e-5)


def test_paired_difference_with_correlated_outcomes_by_hand():
    # a=59, b=6, c=16, d=80; n=161: p1 = 65/161 = 0.403727, p2 = 75/161 = 0.465839, D = -10/161 = -0.062112.
    # Wilson 65/161: (66.920729 -+ 12.352148) / 164.841459 -> l1 = 0.331037, u1 = 0.480904;
    # Wilson 75/161: (76.920729 -+ 12.553332) / 164.841459 -> l2 = 0.390481, u2 = 0.542789.
    # ad - bc = 4720 - 96 = 4624 > n/2: phi = (4624 - 80.5) / sqrt(65 * 96 * 75 * 86) = 4543.5 / 6344.131 = 0.716174.
    # lo: p1 - l1 = 0.072690, u2 - p2 = 0.076950: 0.005284 + 0.005921 - 2 phi 0.072690 0.076950 (0.008012)
    #     = 0.003193, sqrt 0.056509 -> lo = -0.118621
    # hi: p2 - l2 = 0.075358, u1 - p1 = 0.077177: 0.005679 + 0.005956 - 0.008330 = 0.003305, sqrt 0.057487
    #     -> hi = -0.004625
    r = paired_difference(*_pairs(59, 6, 16, 80))
    assert r["diff"] == pytest.approx(-0.062112, abs=1e-6)
    assert r["lo"] == pytest.approx(-0.118621, abs=2e-6) and r["hi"] == pytest.approx(-0.004625, abs=2e-6)
    # the same margins without the pairing's correlation would give a wider interval (phi = 0)
    assert r["hi"] - r["lo"] < 0.5 * (wilson(65, 161)[1] - wilson(65, 161)[0] + wilson(75, 161)[1] - wilson(75, 161)[0])


def test_identical_drivers_give_zero_inside_an_interval_and_a_margin_of_zero_is_handled():
    # all 10 succeed for both: the margins (c+d), (b+d) are 0, so phi = 0; D = 0,
    # lo = -(1 - l), hi = 1 - l with l = 10 / 13.841459 = 0.722467: +-0.277533 (Wilson 10/10's width)
    r = paired_difference([True] * 10, [True] * 10)
    assert r["diff"] == 0.0 and r["lo"] == pytest.approx(-0.277533, abs=1e-6) and r["hi"] == pytest.approx(0.277533,
                                                                                                          abs=1e-6)
    with pytest.raises(ValueError, match="same episodes"):
        paired_table([True, False], [True])
    with pytest.raises(ValueError, match="same episodes"):
        paired_table([], [])
