"""The joint-Gaussianity test behind ``decorrelate="auto"``: it must pass Gaussian ensembles of any
covariance and reject the laws on which decorrelation costs (a sign-folded y = x², two modes)."""
import numpy as np
import pytest

import genfilter as gf
from genfilter.gaussianity import gaussianity


@pytest.mark.parametrize("n, d", [(100, 4), (300, 12), (3000, 20)])
def test_gaussian_ensembles_of_any_covariance_pass(n, d):
    """False alarms at most 1 in 100 draws (the level is 10⁻⁵): catches a null law off by a factor
    (the z then drifts by several units) or a test on unwhitened coordinates (a correlated, shifted
    Gaussian would then fail)."""
    rng = np.random.default_rng(d)
    fails = sum(not gaussianity(rng.standard_normal((n, d)) @ rng.standard_normal((d, d)) + 5.0).gaussian
                for _ in range(100))
    assert fails <= 1, fails


def test_non_gaussian_laws_are_rejected():
    """Departures of each kind: y = x² (skewed), an equal two-mode mixture (symmetric, light-tailed), a
    Student-t with 5 degrees of freedom (heavy-tailed), and Lorenz-63's first forecast at N = 100, which
    Mardia's kurtosis let pass on 15 % of seeds (measured z ≥ 7.2 on 200 seeds)."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((1000, 4))
    assert not gaussianity(np.hstack([x, x[:, :2] ** 2 + 0.3 * rng.standard_normal((1000, 2))])).gaussian
    two_modes = rng.standard_normal((1000, 3)) + 2.0 * rng.choice([-1.0, 1.0], size=(1000, 1))
    assert not gaussianity(two_modes).gaussian
    assert not gaussianity(rng.standard_t(5, size=(2000, 3))).gaussian
    model = gf.models.make("lorenz63")
    for seed in range(10):
        r = np.random.default_rng(seed)
        xf = model.transition(model.sample_initial(100, r), r)
        test = gaussianity(np.hstack([xf, model.observe(xf, r)]))
        assert test.z > 1.5 * test.threshold, (seed, test)   # measured at least 7.6 on these seeds


def test_the_z_value_follows_its_null_law_and_subsampling_keeps_it():
    """Over 300 Gaussian draws the z values have mean near 0 and standard deviation near 1 (the
    lognormal null law; a wrong moment shifts or scales them), and an ensemble above ``MAX_ROWS``
    gives the same verdict from its fixed subset, deterministically."""
    rng = np.random.default_rng(5)
    zs = np.array([gaussianity(rng.standard_normal((400, 6))).z for _ in range(300)])
    assert abs(zs.mean()) < 0.25 and 0.7 < zs.std() < 1.3, (zs.mean(), zs.std())
    big = rng.standard_normal((5000, 3))
    assert gaussianity(big).z == gaussianity(big).z and gaussianity(big).gaussian
    assert not gaussianity(np.exp(big)).gaussian


def test_too_few_samples_or_a_degenerate_coordinate_are_not_called_gaussian():
    rng = np.random.default_rng(1)
    assert np.isnan(gaussianity(rng.standard_normal((50, 10))).z)
    z = rng.standard_normal((500, 3))
    assert not gaussianity(np.hstack([z, z[:, :1]])).gaussian          # a repeated coordinate
    with pytest.raises(ValueError, match="level"):
        gaussianity(z, level=0.0)
    with pytest.raises(ValueError, match="array"):
        gaussianity(z[:, 0])


def test_auto_decorrelation_follows_the_first_pairs_and_is_recorded():
    """A linear-Gaussian problem gets the decorrelated transport, the quadratic benchmark does not, an
    explicit setting is kept, and every step's ``info`` says which was used (the run's records keep
    it). Catches a decision made per step (the warm-started network's input would change meaning) or
    one that ignores the setting."""
    lg = gf.models.make("linear-gaussian", dim=4, obs_dim=2)
    quad = gf.models.make("quadratic", dim=4)
    fast = dict(spinup_iters=5, online_iters=1)
    for model, expected in ((lg, True), (quad, False)):
        flt = gf.filters.make("fmf", seed=0, **fast)
        steps = gf.run(model, flt, n_particles=400, n_steps=3, seed=0).info["steps"]
        assert [s["decorrelated"] for s in steps] == [expected] * 3
        assert steps[0]["gaussianity_gaussian"] is expected and "gaussianity_gaussian" not in steps[1]
    flt = gf.filters.make("fmf", seed=0, decorrelate=False, **fast)
    assert not any(s["decorrelated"] for s in gf.run(lg, flt, n_particles=400, n_steps=2, seed=0).info["steps"])


def test_auto_decorrelation_ends_for_good_once_the_pairs_stop_looking_gaussian():
    """Gaussian pairs, then two-mode pairs, then Gaussian again: the second step ends the decorrelation
    and trains afresh (a spin-up, flagged ``respun``), and the third does not switch back. Catches a
    network kept warm across the change of its input (u = x − K y to x) or a switch back and forth."""
    rng = np.random.default_rng(0)
    flt = gf.filters.make("fmf", seed=0, spinup_iters=5, online_iters=1)

    def step(x):
        y = x[:, :1] + 0.5 * rng.standard_normal((len(x), 1))
        flt.assimilate(x, y, np.array([0.3]))
        return flt.info

    first = step(rng.standard_normal((600, 2)))
    assert first["decorrelated"] and first["spinup"]
    second = step(rng.standard_normal((600, 2)) + 2.5 * rng.choice([-1.0, 1.0], size=(600, 1)))
    assert second["respun"] and second["spinup"] and not second["decorrelated"]
    assert not second["gaussianity_gaussian"]
    third = step(rng.standard_normal((600, 2)))
    assert not third["decorrelated"] and not third["spinup"] and "respun" not in third


def test_decorrelate_reads_auto_and_true_false_from_the_command_line():
    """``--set decorrelate=...`` takes "auto" and the one set of boolean words (true/false, 1/0, any case), and
    another word (on/off included) names the allowed values (catches "auto" read as a boolean, or a message
    that says "as str")."""
    from genfilter.filters.otf import OTFParams
    from genfilter.params import parse_value

    assert [parse_value(OTFParams, "decorrelate", t) for t in ("auto", "true", "FALSE", "1", "0")] == \
        ["auto", True, False, True, False]
    for word in ("maybe", "off"):
        with pytest.raises(ValueError, match="one of 'auto', True, False"):
            parse_value(OTFParams, "decorrelate", word)
    with pytest.raises(ValueError, match="invalid"):
        gf.filters.make("otf", decorrelate="yes")
