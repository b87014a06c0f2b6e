"""Trajectory regularity metrics (mode switches, path crossings) on hand-made trajectories whose
switch and crossing counts are known by construction. Each test says what it would catch."""
import numpy as np
import pytest

from genfilter.metrics import mode_switching, path_crossings, truth_switching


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
