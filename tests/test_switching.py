"""Trajectory regularity metrics (mode switches, path crossings) on hand-made trajectories whose
switch and crossing counts are known by construction. Each test says what it would catch."""
import numpy as np
import pytest

from genfilter.metrics import mode_switching, mode_weight_error, path_crossings, truth_switching


def _traj(*steps):
    """(T+1, N, n) from per-time lists of particles (each a list of n-vectors)."""
    return np.array(steps, dtype=float)


# -- mode_switching ------------------------------------------------------------------------------------
def test_mode_switching_counts_known_flips():
    """4 particles, signs of x_1 at analyses 1, 2, 3: (+,+,-,-), (+,-,-,+), (+,-,-,+): 2 of 4 flip,
    then none -> [0.5, 0.0]. The initial ensemble (index 0) is all negative: counting the 0 -> 1
    transition would give 3 values / a different first one (catches using index 0 as an analysis).
    x_2 flips everywhere but is not asked for (catches ignoring ``coords``)."""
    p = _traj(
        [[-1, 1], [-1, 1], [-1, 1], [-1, 1]],        # initial
        [[1, 1], [2, -1], [-1, 1], [-3, -1]],        # analysis 1
        [[1, -1], [-2, 1], [-1, -1], [3, 1]],        # analysis 2: particles 1 and 3 flip x_1
        [[4, 1], [-1, -1], [-2, 1], [1, -1]],        # analysis 3: no x_1 flip
    )
    out = mode_switching(p, (0,))
    assert out.shape == (2,)
    np.testing.assert_allclose(out, [0.5, 0.0])
    # both coordinates: x_2 flips for all 4 particles at both transitions -> (2+4)/8, (0+4)/8
    np.testing.assert_allclose(mode_switching(p, (0, 1)), [0.75, 0.5])
    assert mode_switching(p, 0).tolist() == out.tolist()   # a single index is accepted


def test_mode_switching_follows_particle_identity_not_the_cloud():
    """The cloud {+1, -1} at both analyses but each particle changes side: all switch (1.0). A
    measure built from the marginal (fraction positive, or sorted values) gives 0 here (catches
    comparing the clouds instead of particle i with particle i)."""
    p = _traj([[0.5], [0.5]], [[1.0], [-1.0]], [[-1.0], [1.0]])
    np.testing.assert_allclose(mode_switching(p, [0]), [1.0])


def test_zero_counts_as_the_positive_side():
    """Modes are x < 0 and x >= 0: 0 -> 2 is no switch, 0 -> -2 is one (catches a strict product
    test x_t * x_{t+1} < 0, which misses the sign change out of zero)."""
    p = _traj([[0.0], [0.0]], [[0.0], [0.0]], [[2.0], [-2.0]])
    np.testing.assert_allclose(mode_switching(p, (0,)), [0.5])


# -- path_crossings --------------------------------------------------------------------------------------
def test_path_crossings_uses_neighbours_in_value_order():
    """x_1 at analysis 1 = (2, 0, 3, 1): in value order p1 < p3 < p0 < p2. At analysis 2,
    (2, 1.5, 3, 0.5): the neighbouring pair (p1, p3) reverses, (p3, p0) and (p0, p2) do not -> 1/3.
    Neighbours by *index* (p0,p1), (p1,p2), (p2,p3) all keep their order here, so a version that
    skips the sort gives 0 (catches it). Analysis 3 negates analysis 2: every pair reverses -> 1."""
    x1 = [2.0, 0.0, 3.0, 1.0]
    x2 = [2.0, 1.5, 3.0, 0.5]
    x3 = [-v for v in x2]
    p = np.array([np.zeros(4), x1, x2, x3])[:, :, None]
    np.testing.assert_allclose(path_crossings(p, (0,)), [1 / 3, 1.0])


def test_path_crossings_average_over_coords_and_monotone_maps_never_cross():
    """Coordinate 0 as above (1/3 at the first transition); coordinate 1 moves by an increasing map
    (2x + 1: no crossing) -> mean 1/6 (catches a sum over coords instead of the mean, and any
    crossing count that a monotone relabelling changes)."""
    x1 = np.array([2.0, 0.0, 3.0, 1.0])
    x2 = np.array([2.0, 1.5, 3.0, 0.5])
    y1 = np.array([5.0, -1.0, 0.2, 3.0])
    p = np.zeros((3, 4, 2))
    p[1, :, 0], p[2, :, 0] = x1, x2
    p[1, :, 1], p[2, :, 1] = y1, 2 * y1 + 1
    np.testing.assert_allclose(path_crossings(p, (1,)), [0.0])
    np.testing.assert_allclose(path_crossings(p, (0, 1)), [1 / 6])


def test_ties_at_the_next_step_are_not_crossings():
    """Every particle lands on the same value: no pair is strictly reversed -> 0 (catches >=)."""
    p = _traj([[0.0], [0.0], [0.0]], [[1.0], [2.0], [3.0]], [[5.0], [5.0], [5.0]])
    np.testing.assert_allclose(path_crossings(p, (0,)), [0.0])


# -- truth_switching ---------------------------------------------------------------------------------------
def test_truth_switching_counts_coordinates_that_flip():
    """Truth (x_1, x_2, x_3) at analyses 1..4: x_1 flips at 1->2 and 3->4, x_2 at 2->3; x_3 (not
    asked for) flips every time; the initial state (index 0) is ignored -> [1/2, 1/2, 1/2]. It
    equals mode_switching of the truth as a one-particle ensemble (catches different indexing)."""
    truth = np.array([
        [9.0, 9.0, 9.0],          # initial: would add a flip of x_1 if counted
        [-1.0, 1.0, 1.0],
        [1.0, 1.0, -1.0],
        [1.0, -1.0, 1.0],
        [-1.0, -1.0, -1.0],
    ])
    out = truth_switching(truth, (0, 1))
    np.testing.assert_allclose(out, [0.5, 0.5, 0.5])
    np.testing.assert_allclose(out, mode_switching(truth[:, None, :], (0, 1)))
    np.testing.assert_allclose(truth_switching(truth, (2,)), [1.0, 1.0, 1.0])


# -- validation ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fn", [mode_switching, path_crossings])
@pytest.mark.parametrize("coords, match", [((2,), "out of range"), ((-1,), "out of range"), ((), "empty"),
                                           (None, "unknown"), ((0, 0), "repeated"), ((0.5,), "integers")])
def test_bad_coords_are_refused(fn, coords, match):
    """Coordinates outside 0..n-1 (a negative index would silently wrap), none, or repeated ones
    (double weight) raise a ValueError naming the problem (catches silent indexing)."""
    p = np.ones((4, 3, 2))
    with pytest.raises(ValueError, match=match):
        fn(p, coords)


def test_truth_switching_refuses_bad_coords_and_shapes():
    with pytest.raises(ValueError, match="out of range"):
        truth_switching(np.ones((4, 2)), (2,))
    with pytest.raises(ValueError, match="shape"):
        truth_switching(np.ones((4, 2, 1)), (0,))


@pytest.mark.parametrize("fn", [mode_switching, path_crossings])
def test_too_few_steps_and_bad_arrays_are_refused(fn):
    """Two times (initial + one analysis) have no pair of analyses to compare; a 2-D array, or a
    NaN from a diverged filter, is refused rather than counted (NaN < 0 is False: a silent 'no
    switch')."""
    with pytest.raises(ValueError, match="at least two analyses"):
        fn(np.ones((2, 3, 1)), (0,))
    with pytest.raises(ValueError, match="shape"):
        fn(np.ones((4, 3)), (0,))
    bad = np.ones((4, 3, 1))
    bad[2, 1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fn(bad, (0,))


def test_path_crossings_needs_two_particles():
    with pytest.raises(ValueError, match="at least 2 particles"):
        path_crossings(np.ones((4, 1, 1)), (0,))


# -- analysis_crossings -----------------------------------------------------------------------------------
def test_analysis_crossings_is_zero_for_monotone_maps_one_for_reversing_and_half_for_scrambling():
    """Catches a metric that counts the forecast's own order (it must compare forecast with analysis
    particle by particle) or that ignores the coordinate chosen."""
    from genfilter.metrics import analysis_crossings

    rng = np.random.default_rng(0)
    f = rng.normal(size=(4000, 2))
    assert analysis_crossings(f, 2 * f + np.tanh(f), (0, 1)) == 0.0          # monotone per coordinate
    assert analysis_crossings(f, -f, (0,)) == 1.0                             # every neighbour pair reversed
    mixed = np.column_stack([f[:, 0], -f[:, 1]])
    assert analysis_crossings(f, mixed, (0,)) == 0.0 and analysis_crossings(f, mixed, (0, 1)) == 0.5
    assert abs(analysis_crossings(f, f[rng.permutation(4000)], (0,)) - 0.5) < 0.03   # scrambled
    with pytest.raises(ValueError):
        analysis_crossings(f, f[:10], (0,))


# -- mode_weight_error ---------------------------------------------------------------------------------
def test_mode_weight_error_is_the_share_gap_per_mode_coordinate():
    """Reference: x_1 split 50/50, x_2 all positive. An ensemble with 80 % of x_1 positive and
    x_2 split 50/50 is off by 0.3 and 0.5: the mean over both is 0.4, x_1 alone 0.3. A measure of
    the unasked coordinate, of distances rather than shares, or of |mean| would not give these."""
    ref = np.column_stack([np.repeat([-1.0, 1.0], 500), np.full(1000, 2.0)])
    x = np.column_stack([np.r_[np.full(2, -5.0), np.full(8, 0.1)], np.repeat([-1.0, 1.0], 5)])
    assert mode_weight_error(x, ref, (0,)) == pytest.approx(0.3)
    assert mode_weight_error(x, ref, (0, 1)) == pytest.approx(0.4)
    assert mode_weight_error(x, ref, [1]) == pytest.approx(0.5)


def test_mode_weight_error_of_reference_draws_is_sampling_noise_only():
    """N draws of an even bimodal law against a fine quantile grid of it: the expected error is
    0.4 / sqrt(N) (0.013 at N = 1000); five times that bounds it. All particles in one mode scores
    0.5 (catches a sign convention that puts zero or the grid's midpoints on the wrong side)."""
    rng = np.random.default_rng(3)
    u = (np.arange(10_000) + 0.5) / 10_000
    grid = np.where(u < 0.5, -1.0, 1.0)[:, None] + 0.1 * (u[:, None] - 0.5)
    x = rng.choice([-1.0, 1.0], size=(1000, 1)) + 0.05 * rng.standard_normal((1000, 1))
    assert mode_weight_error(x, grid, 0) < 5 * 0.4 / np.sqrt(1000)
    assert mode_weight_error(np.abs(x), grid, 0) == pytest.approx(0.5, abs=1e-3)


def test_mode_weight_error_refuses_mismatched_shapes_and_bad_coords():
    with pytest.raises(ValueError, match="coordinates"):
        mode_weight_error(np.zeros((5, 2)), np.zeros((5, 3)), (0,))
    with pytest.raises(ValueError, match="out of range"):
        mode_weight_error(np.zeros((5, 2)), np.zeros((5, 2)), (2,))


def test_runs_record_the_mode_weight_error_where_the_model_has_modes():
    """A quadratic run scores each step's mode weights against its reference (summary, record and
    the aggregated figures); a linear-Gaussian run, whose model has no modes, has none. The EnKF
    keeps a unimodal ensemble straddling zero, so its error is finite and at most 0.5 (catches the
    field computed from the forecast, left NaN, or attached to models without modes)."""
    import genfilter as gf
    from genfilter.experiment.aggregate import FIGURES

    res = gf.run(gf.models.make("quadratic", dim=2), gf.filters.make("enkf"), n_particles=200, n_steps=3,
                 seed=1, reference_size=20_000, cache=False)
    assert res.mode_weight_error.shape == (3,)
    assert np.all((res.mode_weight_error >= 0) & (res.mode_weight_error <= 0.5))
    xa = res.particles[-1]
    assert res.mode_weight_error[-1] == pytest.approx(mode_weight_error(xa, res.reference.quantiles[-1], (1,)))
    rec = res.to_record()
    assert len(rec["mode_weight_error"]) == 3
    assert rec["summary"]["mode_weight_error"] == pytest.approx(float(np.mean(res.mode_weight_error)))
    assert "mode_weight_error" in FIGURES
    lg = gf.run(gf.models.make("linear-gaussian", dim=2), gf.filters.make("enkf"), n_particles=100, n_steps=2,
                seed=1, cache=False)
    assert lg.mode_weight_error is None and "mode_weight_error" not in lg.to_record()["summary"]


def test_mode_weight_noise_is_the_mean_share_error_of_an_even_split():
    """0.4 / sqrt(N) against the exact E|p - 1/2| of N fair coins (binomial sum): within 2 % at
    N = 100 and 1000 (catches a wrong constant or sqrt(N) replaced by N)."""
    from math import comb
    from genfilter.metrics import mode_weight_noise

    for n in (100, 1000):
        exact = sum(comb(n, k) * abs(k / n - 0.5) for k in range(n + 1)) / 2 ** n
        assert mode_weight_noise(n) == pytest.approx(exact, rel=0.02)
