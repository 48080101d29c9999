"""Gaussian policies (continuous actions, beyond the paper): the closed-form state KL
(eq. 13), per-state log-probs summed over action dimensions, the distribution-aware
checks, and the actor builders of :mod:`torchrl_em.models`."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from torch import distributions as D
from torchrl.data import Bounded, Categorical, Unbounded
from torchrl.modules import IndependentNormal, TanhNormal

from torchrl_em.functional import (
    check_supported_policy,
    detached_distribution,
    gaussian_state_kl,
    mean_state_kl,
    policy_distribution,
    step_log_prob,
    trajectory_log_prob,
)
from torchrl_em.functional.policy import distribution_rows, gaussian_parameters
from torchrl_em.models import make_actor, make_gaussian_actor


def fake_env(obs_dim: int = 3, n_actions: int = 2, low: float = -1.0, high: float = 1.0):
    """What the actor builders read from an env: its action and observation specs."""
    return SimpleNamespace(
        action_spec=Bounded(low=low, high=high, shape=(n_actions,)),
        observation_spec={"observation": Unbounded(shape=(obs_dim,))},
    )


def gaussian_actor(obs_dim=3, n_actions=2, hidden=(8,), seed=0, dtype=torch.float32, **kwargs):
    torch.manual_seed(seed)
    actor = make_gaussian_actor(fake_env(obs_dim, n_actions), hidden, **kwargs).to(dtype)
    with torch.no_grad():  # a non-trivial log-std, different per dimension
        for name, p in actor.named_parameters():
            if "state_independent_scale" in name:
                p.copy_(torch.linspace(-0.5, 0.3, p.numel(), dtype=dtype).view_as(p))
    return actor


def gaussian_trajectories(mu=6, T=7, obs_dim=3, n_actions=2, seed=0, dtype=torch.float32):
    """``mu`` padded trajectories with continuous actions (as tests.conftest's, but
    ``action [mu, T, A]``)."""
    g = torch.Generator().manual_seed(seed)
    lengths = torch.randint(1, T + 1, (mu,), generator=g)
    lengths[0] = T
    mask = torch.arange(T)[None] < lengths[:, None]  # [mu, T]
    obs = torch.randn(mu, T, obs_dim, generator=g, dtype=dtype) * mask[..., None]
    action = 0.8 * torch.randn(mu, T, n_actions, generator=g, dtype=dtype).tanh() * mask[..., None]
    reward = torch.rand(mu, T, 1, generator=g, dtype=dtype) * mask[..., None]
    done = torch.zeros(mu, T, 1, dtype=torch.bool)
    done[torch.arange(mu), lengths - 1] = True
    return TensorDict(
        {
            "observation": obs,
            "action": action,
            ("collector", "mask"): mask,
            ("next", "reward"): reward,
            ("next", "done"): done,
            ("next", "terminated"): done.clone(),
            ("next", "observation"): torch.zeros_like(obs),
        },
        batch_size=[mu, T],
    )


def _pair(shape=(5, 3), seed=0, dtype=torch.float64, step=0.3):
    g = torch.Generator().manual_seed(seed)
    loc_p = torch.randn(shape, generator=g, dtype=dtype)
    log_p = 0.3 * torch.randn(shape, generator=g, dtype=dtype)
    loc_q = loc_p + step * torch.randn(shape, generator=g, dtype=dtype)
    log_q = log_p + step * torch.randn(shape, generator=g, dtype=dtype)
    return loc_p, log_p.exp(), loc_q, log_q.exp()


def test_normal_kl_equals_torch_kl_divergence_summed_over_action_dims():
    loc_p, s_p, loc_q, s_q = _pair()
    p, q = D.Normal(loc_p, s_p), D.Normal(loc_q, s_q)
    ours = gaussian_state_kl(p, q, batch_dims=1)  # [5], summed over the 3 action dims
    torch.testing.assert_close(ours, D.kl_divergence(p, q).sum(-1), rtol=1e-12, atol=1e-14)
    ind_p, ind_q = D.Independent(p, 1), IndependentNormal(loc_q, s_q)
    torch.testing.assert_close(gaussian_state_kl(ind_p, ind_q, 1), ours, rtol=1e-12, atol=0)
    torch.testing.assert_close(
        D.kl_divergence(ind_p, D.Independent(q, 1)), ours, rtol=1e-12, atol=1e-14
    )


def test_normal_kl_equals_monte_carlo_estimate():
    loc_p, s_p, loc_q, s_q = _pair(shape=(4, 2), seed=1)
    p, q = D.Independent(D.Normal(loc_p, s_p), 1), D.Independent(D.Normal(loc_q, s_q), 1)
    n = 200_000
    torch.manual_seed(0)
    x = p.sample((n,))  # [n, 4, 2]
    log_ratio = p.log_prob(x) - q.log_prob(x)  # [n, 4]
    estimate, stderr = log_ratio.mean(0), log_ratio.std(0) / n**0.5
    exact = gaussian_state_kl(p, q, 1)
    assert (exact > 0).all()
    assert ((estimate - exact).abs() < 5 * stderr).all(), (estimate, exact, stderr)


def test_tanh_normal_kl_is_the_pre_tanh_normal_kl_and_matches_monte_carlo():
    loc_p, s_p, loc_q, s_q = _pair(shape=(3, 2), seed=2)
    s_p, s_q = 0.4 * s_p, 0.4 * s_q  # keep tanh away from saturation for the MC inverse
    p = TanhNormal(loc_p * 0.5, s_p, low=-2.0, high=2.0)
    q = TanhNormal(loc_q * 0.5, s_q, low=-2.0, high=2.0)
    exact = gaussian_state_kl(p, q, 1)
    base = D.kl_divergence(
        D.Independent(D.Normal(loc_p * 0.5, s_p), 1), D.Independent(D.Normal(loc_q * 0.5, s_q), 1)
    )
    torch.testing.assert_close(exact, base, rtol=1e-12, atol=1e-14)
    n = 100_000
    torch.manual_seed(0)
    x = p.sample((n,))  # [n, 3, 2], squashed onto (-2, 2)
    log_ratio = p.log_prob(x) - q.log_prob(x)  # the tanh Jacobians cancel
    estimate, stderr = log_ratio.mean(0), log_ratio.std(0) / n**0.5
    assert ((estimate - exact).abs() < 5 * stderr + 1e-6).all(), (estimate, exact, stderr)


def test_tanh_normals_with_different_bounds_are_rejected():
    loc = torch.zeros(2, 1)
    p = TanhNormal(loc, torch.ones(2, 1), low=-1.0, high=1.0)
    q = TanhNormal(loc, torch.ones(2, 1), low=-2.0, high=2.0)
    with pytest.raises(TypeError, match="same bounds"):
        gaussian_state_kl(p, q, 1)
    with pytest.raises(TypeError, match="same bounds"):
        gaussian_state_kl(p, D.Independent(D.Normal(loc, torch.ones(2, 1)), 1), 1)


def test_small_gaussian_kl_is_accurate_in_float32():
    """Trust-region KLs are ~1e-4; the closed form keeps its digits in float32."""
    checked = 0
    for seed in range(20):
        loc_p, s_p, loc_q, s_q = _pair(shape=(64, 2), seed=seed, step=1e-3)
        exact = gaussian_state_kl(D.Normal(loc_p, s_p), D.Normal(loc_q, s_q), 1)  # float64
        ours = gaussian_state_kl(
            D.Normal(loc_p.float(), s_p.float()), D.Normal(loc_q.float(), s_q.float()), 1
        )
        torch.testing.assert_close(ours.double(), exact, rtol=2e-3, atol=0)
        checked += exact.numel()
    assert checked >= 1000


def test_mean_state_kl_masks_padding_for_a_gaussian_actor():
    actor = gaussian_actor()
    td = gaussian_trajectories()
    mask = td["collector", "mask"]
    reference = detached_distribution(policy_distribution(actor, td))
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    new = policy_distribution(actor, td)
    per_state = D.kl_divergence(reference, new)  # [mu, T], torch's closed form
    expected = per_state[mask].mean()
    torch.testing.assert_close(mean_state_kl(reference, new, mask), expected, rtol=1e-5, atol=0)
    assert 0 < expected < 1


def test_plain_normal_log_prob_is_summed_over_the_action_dimension_once():
    loc_p, s_p, _, _ = _pair(shape=(4, 5, 3))
    mask = torch.ones(4, 5, dtype=torch.bool)
    mask[1, 3:] = False
    action = torch.randn(4, 5, 3, dtype=torch.float64)
    plain = D.Normal(loc_p, s_p)  # log_prob [4, 5, 3]
    independent = D.Independent(plain, 1)  # log_prob [4, 5]
    torch.testing.assert_close(step_log_prob(plain, action, mask), independent.log_prob(action))
    expected = (plain.log_prob(action).sum(-1) * mask).sum(-1)  # [mu]
    for dist in (plain, independent):
        torch.testing.assert_close(trajectory_log_prob(dist, action, mask), expected)


def test_policy_distribution_gives_one_distribution_per_state():
    td = gaussian_trajectories()
    for distribution in ("normal", "tanh_normal"):
        dist = policy_distribution(gaussian_actor(distribution=distribution), td)
        assert dist.batch_shape == td.shape and dist.event_shape == (2,)
        assert step_log_prob(dist, td["action"], td["collector", "mask"]).shape == td.shape


def test_detached_distribution_and_rows_of_each_gaussian():
    loc = torch.randn(4, 3, 2, requires_grad=True)
    scale = torch.rand(4, 3, 2) + 0.5
    for dist in (
        D.Normal(loc, scale),
        IndependentNormal(loc, scale),
        TanhNormal(loc, scale, low=-2.0, high=2.0),
    ):
        detached = detached_distribution(dist)
        loc_d, log_scale_d, _ = gaussian_parameters(detached)
        assert not loc_d.requires_grad
        torch.testing.assert_close(loc_d, loc.detach())
        torch.testing.assert_close(log_scale_d.exp(), scale)
        assert type(detached.base_dist if hasattr(detached, "base_dist") else detached) in (
            D.Normal,
            D.Independent,
        )
        rows = distribution_rows(detached, slice(None, None, 2))
        torch.testing.assert_close(gaussian_parameters(rows)[0], loc.detach()[::2])
        assert gaussian_state_kl(rows, rows, 2).abs().max() == 0
    sub_tanh = distribution_rows(TanhNormal(loc, scale, low=-2.0, high=2.0), [0])
    assert isinstance(sub_tanh, TanhNormal) and float(sub_tanh.high.max()) == 2.0


def test_unsupported_distributions_are_rejected_with_a_clear_error():
    check_supported_policy(D.Categorical(logits=torch.zeros(2, 3)))
    check_supported_policy(D.Normal(torch.zeros(2), torch.ones(2)))
    check_supported_policy(TanhNormal(torch.zeros(2, 1), torch.ones(2, 1)))
    for bad in (
        D.Beta(torch.ones(2), torch.ones(2)),
        D.Independent(D.Laplace(torch.zeros(2, 1), torch.ones(2, 1)), 1),
        D.MultivariateNormal(torch.zeros(2, 2), torch.eye(2).expand(2, 2, 2)),
    ):
        with pytest.raises(TypeError, match="do not support a .* policy distribution"):
            check_supported_policy(bad)
        with pytest.raises(TypeError, match="do not support"):
            detached_distribution(bad)


def test_make_actor_picks_categorical_or_gaussian_from_the_action_spec():
    discrete = SimpleNamespace(
        action_spec=Categorical(n=3, shape=()),
        observation_spec={"observation": Unbounded(shape=(4,))},
    )
    states = TensorDict({"observation": torch.randn(5, 4)}, batch_size=[5])
    categorical = make_actor(discrete, (8,))
    assert type(policy_distribution(categorical, states)) is torch.distributions.Categorical
    gaussian = make_actor(fake_env(4, 2), (8,))
    assert type(policy_distribution(gaussian, states)) is IndependentNormal
    n_log_std = sum(
        p.numel() for n, p in gaussian.named_parameters() if "state_independent_scale" in n
    )
    assert n_log_std == 2  # one state-independent log-std per action dimension
    with pytest.raises(TypeError, match="discrete"):
        make_gaussian_actor(discrete, (8,))
    with pytest.raises(ValueError, match="distribution"):
        make_gaussian_actor(fake_env(), (8,), distribution="beta")
    with pytest.raises(ValueError, match="log_std"):
        make_gaussian_actor(fake_env(), (8,), log_std="learned")


@pytest.mark.parametrize("log_std", ["state_independent", "state_dependent"])
def test_gaussian_actor_samples_and_scores_actions(log_std):
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    env = fake_env(3, 2, low=-2.0, high=2.0)
    td = TensorDict({"observation": torch.randn(500, 3)}, batch_size=[500])
    for distribution in ("normal", "tanh_normal"):
        torch.manual_seed(0)
        actor = make_gaussian_actor(env, (8,), distribution=distribution, log_std=log_std)
        with set_exploration_type(ExplorationType.RANDOM):
            out = actor(td.clone())
        assert out["action"].shape == (500, 2)
        if distribution == "tanh_normal":
            assert out["action"].abs().max() < 2.0
        dist = policy_distribution(actor, out)
        torch.testing.assert_close(
            dist.log_prob(out["action"]), out["action_log_prob"], rtol=1e-4, atol=1e-4
        )


def test_a_plain_normal_actor_gives_the_same_policy_quantities_as_an_independent_one():
    """``distribution_class=torch.distributions.Normal`` (event shape ``[]``): the helpers
    treat it per state, so LEM's loss equals that of the same net over IndependentNormal."""
    from torchrl.modules import ProbabilisticActor

    from torchrl_em.objectives import LEMLoss

    independent = gaussian_actor()
    plain = ProbabilisticActor(
        independent.module[0],  # the same loc/scale network and parameters
        in_keys=["loc", "scale"],
        distribution_class=D.Normal,
        return_log_prob=True,
    )
    td = gaussian_trajectories()
    mask = td["collector", "mask"]
    dist_plain, dist_ind = policy_distribution(plain, td), policy_distribution(independent, td)
    assert dist_plain.batch_shape == td.shape
    torch.testing.assert_close(
        trajectory_log_prob(dist_plain, td["action"], mask),
        trajectory_log_prob(dist_ind, td["action"], mask),
    )
    torch.testing.assert_close(
        mean_state_kl(detached_distribution(dist_plain), dist_ind, mask), torch.tensor(0.0)
    )
    loss_plain = LEMLoss(plain, return_transform="shift")(td)["loss_lem"]
    loss_ind = LEMLoss(independent, return_transform="shift")(td)["loss_lem"]
    torch.testing.assert_close(loss_plain, loss_ind)
