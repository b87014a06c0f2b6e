"""aa-SW2 (paper ``eq:aasw2``) against closed forms."""
import numpy as np
import pytest

from genfilter.metrics import aa_sw2, rmse, spread, w2_per_coordinate


def test_identical_ensembles_have_zero_distance(rng):
    x = rng.standard_normal((500, 3))
    assert aa_sw2(x, x) == pytest.approx(0.0, abs=1e-12)


def test_shift_by_c_gives_abs_c(rng):
    """A common shift c of every coordinate moves each 1-D W2 by exactly |c| (catches a squared or
    summed metric instead of the mean of per-coordinate W2)."""
    x = rng.standard_normal((400, 4))
    assert aa_sw2(x - 0.7, x) == pytest.approx(0.7, rel=1e-10)
    shifts = np.array([0.5, -1.0, 2.0, 0.0])
    assert aa_sw2(x + shifts, x) == pytest.approx(np.abs(shifts).mean(), rel=1e-10)


def test_two_gaussians_match_closed_form(rng):
    """W2(N(m1,s1^2), N(m2,s2^2)) = sqrt((m1-m2)^2 + (s1-s2)^2) in 1-D."""
    a = 1.0 + 0.5 * rng.standard_normal((200_000, 1))
    b = -0.5 + 2.0 * rng.standard_normal((200_000, 1))
    assert aa_sw2(a, b) == pytest.approx(np.hypot(1.5, 1.5), rel=0.01)


def test_weighted_reference_equals_replicated_reference(rng):
    """A reference with integer weights equals the reference with each particle repeated that many
    times (catches ignored or unnormalised weights)."""
    ref = rng.standard_normal((50, 2))
    counts = rng.integers(1, 5, size=50)
    x = rng.standard_normal((73, 2))
    assert aa_sw2(x, ref, ref_weights=counts) == pytest.approx(aa_sw2(x, np.repeat(ref, counts, axis=0)), rel=1e-9)
    assert aa_sw2(x, ref, ref_weights=counts) != pytest.approx(aa_sw2(x, ref), rel=1e-3)


def test_unequal_sample_sizes_are_exact():
    """1 point at 0 vs 4 points at (-1,-1,1,1): exact W2 is 1 (no quantile-grid subsampling)."""
    assert aa_sw2(np.zeros((1, 1)), np.array([[-1.0], [-1.0], [1.0], [1.0]])) == pytest.approx(1.0)
    # 3 vs 2 points: u-quantiles of [0,1,2] vs [0,2]: W2^2 = (1/3)*0 + (1/6)*1 + (1/6)*1 + (1/3)*0 = 1/3
    assert w2_per_coordinate(np.array([[0.0], [1.0], [2.0]]), np.array([[0.0], [2.0]]))[0] == \
        pytest.approx(np.sqrt(1 / 3))


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="coordinates"):
        aa_sw2(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        aa_sw2(np.array([[np.nan]]), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="weights"):
        aa_sw2(np.zeros((3, 1)), np.zeros((3, 1)), ref_weights=[1, -1, 1])


def test_rmse_and_spread():
    x = np.array([[0.0, 1.0], [2.0, 3.0]])
    assert rmse(x, [1.0, 2.0]) == pytest.approx(0.0)
    assert spread(x) == pytest.approx(np.sqrt(2.0))
