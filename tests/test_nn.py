"""The shared atoms: networks, time embedding, training loop, and the LearnedFilter driver."""
import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch

import genfilter as gf
from genfilter.errors import NonFiniteError
from genfilter.filters.learned import LearnedFilter, TrainingParams
from genfilter.nn import EMA, ConditionalNet, OptimConfig, ResMLP, TimeEmbedding, fit, make_optimizer, make_schedule
from genfilter.nn.mlp import ACTIVATIONS
from genfilter.params import param


def test_zero_initialised_output_starts_at_zero():
    net = ResMLP(3, 2, width=16, depth=2)
    assert torch.all(net(torch.randn(10, 3)) == 0)


def test_time_embedding_separates_nearby_times_and_validates():
    emb = TimeEmbedding(16, scale=100.0, max_period=50.0)
    e = emb(torch.tensor([0.0, 0.01, 0.5, 1.0]))
    assert e.shape == (4, 16)
    assert torch.linalg.norm(e[0] - e[1]) > 0.1  # unit-time frequencies: 0.01 apart is visible
    with pytest.raises(ValueError, match="even"):
        TimeEmbedding(7)


def test_conditional_net_broadcasts_one_observation_and_time():
    """One observation row and a scalar time give the same values as the rows repeated; the
    output depends on y and tau; a time-embedded net without tau raises; features/head split the
    call exactly. Catches a broadcast that pairs the wrong rows or a time input that is ignored."""
    torch.manual_seed(0)
    net = ConditionalNet(2, 3, 2, width=8, depth=1, time_dim=4, zero_out=False)
    x, y = torch.randn(5, 2), torch.randn(1, 3)
    out = net(x, y, torch.tensor(0.3))
    assert torch.equal(out, net(x, y.expand(5, 3), torch.full((5,), 0.3)))
    assert torch.equal(out, net(x, y, 0.3))
    for i in range(5):
        assert torch.allclose(out[i], net(x[i:i + 1], y, 0.3)[0], atol=1e-6)
    assert (out - net(x, y, 0.6)).abs().min() > 0 and (out - net(x, y + 1, 0.3)).abs().min() > 0
    assert torch.equal(net.head(net.features(x, y, 0.3)), out)
    with pytest.raises(ValueError, match="tau"):
        net(x, y)


@pytest.mark.parametrize("act", sorted(ACTIVATIONS))
@pytest.mark.parametrize("layernorm,linear", [(False, False), (True, False), (False, True)])
def test_value_and_divergence_match_autograd(act, layernorm, linear):
    """The closed-form tangent pass gives the network output and the trace of its x-Jacobian
    (torch.func reference) for every activation, with and without LayerNorm and the affine path;
    Hutchinson probes average to it within their standard error; ``ResMLP.jvp`` equals
    torch.func.jvp for general tangents. Catches a wrong activation derivative, a missing
    residual/LayerNorm/affine term or the y/time columns leaking into the divergence."""
    torch.manual_seed(0)
    net = ConditionalNet(3, 2, 3, width=16, depth=2, act=act, layernorm=layernorm, zero_out=False,
                         time_dim=4, linear=linear).double()
    if linear:  # the affine path starts at zero: give it weights, or the test could not see it
        torch.nn.init.normal_(net.net.skip.weight)
        torch.nn.init.normal_(net.net.skip.bias)
    x, y, t = torch.randn(6, 3).double(), torch.randn(6, 2).double(), torch.rand(6).double()
    out, div = net.value_and_divergence(x, y, t)
    jac = torch.func.vmap(torch.func.jacrev(lambda a, b, c: net(a[None], b[None], c[None])[0]))(x, y, t)
    exact = torch.diagonal(jac, dim1=1, dim2=2).sum(-1)
    assert torch.allclose(out, net(x, y, t), atol=1e-12)
    assert torch.allclose(div, exact, atol=1e-10), (act, layernorm)
    probes = torch.randint(0, 2, (6, 4000, 3)).double() * 2 - 1
    _, est = net.value_and_divergence(x, y, t, probes)
    scale = jac.pow(2).sum((1, 2)).sqrt()          # Hutchinson std <= |J|_F sqrt(2 / P)
    assert torch.all((est - exact).abs() < 5 * scale * math.sqrt(2 / 4000) + 1e-6), (act, layernorm)
    z, v = net.inputs(x, y, t), torch.randn(6, 2, 4).double()   # 2 tangents of the first 4 inputs
    _, jv = net.net.jvp(z, v)
    for p in range(2):
        pad = torch.cat([v[:, p], torch.zeros(6, z.shape[1] - 4).double()], 1)
        assert torch.allclose(jv[:, p], torch.func.jvp(net.net, (z,), (pad,))[1], atol=1e-10)


def test_divergence_of_a_one_layer_net_in_closed_form():
    """depth 0, tanh: f(x) = W2 tanh(W1 x + c) + d has divergence Σ_ij W2_ij (1 − tanh²)_j W1_ji;
    a net whose output is not x-sized has no divergence."""
    torch.manual_seed(1)
    net = ConditionalNet(2, 1, 2, width=5, depth=0, act="tanh", zero_out=False).double()
    x, y = torch.randn(4, 2).double(), torch.randn(4, 1).double()
    w1, w2 = net.net.inp.weight[:, :2], net.net.out.weight
    slope = 1 - torch.tanh(net.net.inp(net.inputs(x, y))) ** 2          # (4, 5)
    expect = torch.einsum("ij,bj,ji->b", w2, slope, w1)
    assert torch.allclose(net.value_and_divergence(x, y)[1], expect, atol=1e-12)
    with pytest.raises(ValueError, match="out_dim"):
        ConditionalNet(2, 1, 1).value_and_divergence(x.float(), y.float())


def test_fit_minimises_a_regression_loss():
    torch.manual_seed(0)
    net = ResMLP(1, 1, width=32, depth=1)
    x = torch.linspace(-1, 1, 256)[:, None]
    losses = fit(net, lambda k: ((net(x) - x**2) ** 2).mean(), 400, OptimConfig(lr=1e-2, grad_clip=1.0),
                 where="test", step=1)
    assert len(losses) == 400 and losses[-1] < 0.05 * losses[0]


def test_fit_raises_on_non_finite_loss_with_filter_and_step():
    net = ResMLP(1, 1, width=4, depth=1)
    with pytest.raises(NonFiniteError, match=r"filter 'x'.*analysis step 7"):
        fit(net, lambda k: net(torch.ones(1, 1)).sum() * float("nan"), 5, OptimConfig(lr=1e-3),
            where="filter 'x'", step=7)


def test_schedule_warms_up_then_decays():
    p = torch.nn.Parameter(torch.zeros(1))
    opt = make_optimizer([p], OptimConfig(lr=1.0))
    sched = make_schedule(opt, 100, OptimConfig(lr=1.0, warmup_frac=0.1, min_lr_frac=0.01))
    lrs = []
    for _ in range(100):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(0.1) and lrs[9] == pytest.approx(1.0)
    assert lrs[-1] < 0.02 and all(a >= b for a, b in zip(lrs[10:], lrs[11:]))


def test_ema_tracks_parameters():
    net = torch.nn.Linear(1, 1)
    ema = EMA(net, decay=0.5)
    with torch.no_grad():
        net.weight.fill_(1.0)
    start = ema.module.weight.item()
    for _ in range(20):
        ema.update(net)
    assert ema.module.weight.item() == pytest.approx(1.0, abs=1e-5) and start != pytest.approx(1.0)


# -- the LearnedFilter driver, with a minimal learned filter: a shift x + b(y) ------------------------
@dataclass(frozen=True, kw_only=True)
class ShiftParams(TrainingParams):
    owner = "shift"
    spinup_iters: int = param(5, lo=0, hi=1000)
    online_iters: int = param(2, lo=0, hi=1000)


class Shift(LearnedFilter):
    name, Params, online_iters_per_level = "shift", ShiftParams, 3

    def build(self, dim_x, dim_y):
        self.net = torch.nn.Linear(dim_y, dim_x).to(self.device)
        self.seen = []

    def fit(self, x, y, *, iters, spinup):
        self.seen.append((float(x.mean()), float(x.std()), iters, spinup))
        opt = torch.optim.SGD(self.net.parameters(), lr=0.1)
        for _ in range(iters):
            i = self.batch_indices(len(x), 64)
            loss = ((self.net(y[i]) - x[i]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        return {"loss": float(loss.detach()) if iters else None}

    def transport(self, x, y, y_obs):
        return x - self.net(y) + self.net(y_obs)


def _data(seed=0):
    rng = np.random.default_rng(seed)
    x = 5.0 + 3.0 * rng.standard_normal((200, 2))
    return x, x[:, :1] + rng.standard_normal((200, 1)), np.array([6.0])


def test_learned_filter_standardises_and_switches_regimes():
    flt = Shift(seed=1)
    x, y, yo = _data()
    flt.assimilate(x, y, yo)
    flt.assimilate(x, y, yo)
    (m0, s0, it0, sp0), (_, _, it1, sp1) = flt.seen
    assert abs(m0) < 1e-5 and abs(s0 - 1.0) < 0.01  # the filter sees standardised data
    assert (it0, sp0, it1, sp1) == (5, True, 2, False)
    assert flt.info["spinup"] is False and flt.info["iters"] == 2 and flt.info["train_seconds"] >= 0


def test_budget_levels_set_online_iterations():
    assert Shift(budget=4).params.online_iters == 12
    assert Shift(budget=0).params.online_iters == 0
    with pytest.raises(ValueError, match="budget"):
        Shift(budget=-1)


def test_budget_zero_freezes_the_spin_up_network():
    flt = Shift(budget=0)
    x, y, yo = _data()
    flt.assimilate(x, y, yo)
    before = [p.detach().clone() for p in flt.net.parameters()]
    flt.assimilate(*_data(1))
    assert all(torch.equal(a, b) for a, b in zip(before, flt.net.parameters()))


def test_reset_forgets_training_and_seed_reproduces():
    x, y, yo = _data()
    a = Shift(seed=3)
    out1 = a.assimilate(x, y, yo)
    a.assimilate(x, y, yo)
    a.reset()
    out2 = a.assimilate(x, y, yo)
    np.testing.assert_array_equal(out1, out2)
    assert a.info["spinup"] is True
    np.testing.assert_array_equal(out1, Shift(seed=3).assimilate(x, y, yo))
    assert not np.array_equal(out1, Shift(seed=4).assimilate(x, y, yo))


def test_independent_pairs_never_pair_a_particle_with_itself():
    flt = Shift(seed=0)
    x = torch.arange(50.0)[:, None]
    xj, yj, xb = flt.independent_pairs(x, x, 50)
    assert torch.all(xj != xb) and torch.equal(xj, yj)


def test_dimension_change_needs_reset():
    flt = Shift()
    flt.assimilate(*_data())
    with pytest.raises(ValueError, match="reset"):
        flt.assimilate(np.zeros((10, 3)), np.zeros((10, 1)), np.zeros(1))


@pytest.fixture
def registry():
    """The filter registry, restored after the test (register() changes it for the process)."""
    saved = dict(gf.filters._REGISTRY)
    yield gf.filters._REGISTRY
    gf.filters._REGISTRY.clear()
    gf.filters._REGISTRY.update(saved)


def test_registry_register_and_make(registry):
    gf.filters.register("shift", Shift)
    assert "shift" in registry and "shift" in gf.filters.available()
    assert isinstance(gf.filters.make("shift", budget=1), Shift)
    with pytest.raises(TypeError):
        gf.filters.register("bad", dict)


def test_ema_warmup_follows_a_short_training_phase():
    """Restarted with warm-up, the average reaches the new weights within a few updates; a plain
    0.99 average would still sit near the old ones (the lag that broke short SBF half-steps)."""
    net = torch.nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        net.weight.fill_(0.0)
    plain, warm = EMA(net, 0.99), EMA(net, 0.99, warmup=True)
    with torch.no_grad():
        net.weight.fill_(1.0)
    warm.restart()
    for _ in range(10):
        plain.update(net)
        warm.update(net)
    assert warm.module.weight.item() > 0.9 and plain.module.weight.item() < 0.1


def test_pair_draws_never_pair_a_particle_with_itself_and_are_uniform():
    """``derangement`` is a permutation without fixed points whose images are uniform over the
    other particles; ``independent_pairs`` draws distinct joint indices and a source index uniform
    over the other n − 1. Catches a draw that can return j = i or favours neighbours."""
    from genfilter.nn import derangement, independent_pairs

    gen = torch.Generator().manual_seed(0)
    for n in (2, 3, 17):
        s = derangement(n, gen)
        assert torch.equal(torch.sort(s).values, torch.arange(n)) and torch.all(s != torch.arange(n))
    hits = torch.zeros(5, 5)
    for _ in range(3000):
        s = derangement(5, gen)
        hits[torch.arange(5), s] += 1
        i, j = independent_pairs(5, 3, gen)
        assert len(set(i.tolist())) == 3 and torch.all(i != j)
    off = hits[~torch.eye(5, dtype=torch.bool)] / 3000        # each ≈ 1/4, std 0.008
    assert torch.all(hits.diagonal() == 0) and torch.all((off - 0.25).abs() < 0.04), off
    i, j = independent_pairs(4, 10_000, gen)                   # size capped at n
    assert len(i) == 4
    with pytest.raises(ValueError, match="2 particles"):
        derangement(1, gen)


def test_learned_filters_share_the_parameter_groups():
    """OTF, the interpolants and SBF declare their architecture and time embedding through the
    shared groups: same ranges and choices everywhere, the even time_dim check included."""
    import dataclasses

    from genfilter.filters.learned import NetParams, TimeParams

    net = {f.name: f.metadata for f in dataclasses.fields(NetParams)}
    times = {f.name: f.metadata for f in dataclasses.fields(TimeParams)}
    for name in ("otf", "fmf", "sif-ode", "sif-sde", "sbf"):
        P = gf.filters.get_class(name).Params
        fields = {f.name: f.metadata for f in dataclasses.fields(P)}
        assert issubclass(P, NetParams) and issubclass(P, TrainingParams), name
        for k in net:
            assert (fields[k]["lo"], fields[k]["hi"], fields[k]["choices"]) == \
                (net[k]["lo"], net[k]["hi"], net[k]["choices"]), (name, k)
        if name != "otf":
            assert issubclass(P, TimeParams), name
            assert all(fields[k]["lo"] == times[k]["lo"] and fields[k]["hi"] == times[k]["hi"] for k in times)
            with pytest.raises(ValueError, match="time_dim"):
                gf.filters.make(name, time_dim=7)
