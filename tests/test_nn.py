"""The shared atoms: networks, time embedding, training loop, and the LearnedFilter driver."""
from dataclasses import dataclass

import numpy as np
import pytest
import torch

import genfilter as gf
from genfilter.filters import NonFiniteError
from genfilter.filters.learned import LearnedFilter, TrainingParams
from genfilter.nn import EMA, ConditionalNet, OptimConfig, ResMLP, TimeEmbedding, fit, make_optimizer, make_schedule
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


def test_conditional_net_broadcasts_one_observation():
    net = ConditionalNet(2, 3, 2, width=8, depth=1, time_dim=4, zero_out=False)
    out = net(torch.randn(5, 2), torch.randn(1, 3), torch.tensor(0.3))
    assert out.shape == (5, 2)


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


def test_registry_register_and_make():
    gf.filters.register("shift", Shift)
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
