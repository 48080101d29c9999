"""TRPO+GAE on the shared trust-region engine, and CartPole learning."""

import pytest
import torch
from torchrl.objectives.value import GAE

from tests.conftest import make_actor, make_trajectories
from torchrl_em import preset, train
from torchrl_em.functional import policy_distribution
from torchrl_em.optimizers import TRPO, make_value_network

MASK = ("collector", "mask")
DIAGNOSTICS = {
    "kl",
    "accepted",
    "applied",
    "backtracks",
    "step_fraction",
    "cg_residual",
    "skipped",
    "surrogate_improvement",
    "value_loss",
}


def _snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def _kl(ref_logits, actor, td):
    mask = td[MASK]
    with torch.no_grad():
        new = torch.log_softmax(policy_distribution(actor, td).logits, -1)
        p = torch.softmax(ref_logits, -1)
        kl = (p * (torch.log_softmax(ref_logits, -1) - new)).sum(-1)
    return (kl[mask].sum() / mask.sum()).item()


def _surrogate(actor, td, ref_log_prob, advantage):
    mask = td[MASK]
    with torch.no_grad():
        lp = policy_distribution(actor, td).log_prob(td["action"])
    return ((lp - ref_log_prob).exp() * advantage)[mask].mean().item()


def _normalised_gae(value_net, td):
    with torch.no_grad():
        adv = GAE(gamma=0.99, lmbda=0.97, value_network=value_net)(td.copy())["advantage"].squeeze(
            -1
        )
    valid = adv[td[MASK]]
    return (adv - valid.mean()) / valid.std()


def test_accepted_step_satisfies_kl_and_improves_the_surrogate():
    """Property test over random policies and batches: KL <= delta and L improves on every
    accepted step, rejected ones leave the policy untouched; most steps are accepted, so
    the property is exercised."""
    accepted = 0
    for seed in range(10):
        torch.manual_seed(seed)
        actor = make_actor(hidden=int(torch.randint(4, 24, ()).item()))
        value_net = make_value_network(4, (8,))
        td = make_trajectories(
            mu=int(torch.randint(3, 12, ()).item()), T=10, seed=seed, reward_scale=3.0
        )
        delta = 10 ** torch.empty(()).uniform_(-4, -1).item()
        ref = policy_distribution(actor, td)
        ref_logits, ref_log_prob = ref.logits.detach(), ref.log_prob(td["action"]).detach()
        advantage = _normalised_gae(value_net, td)  # before the step fits the value network
        before = _snapshot(actor)
        out = TRPO(actor, value_net, delta=delta, hessian_subsample=1 + seed % 2).step(td)
        assert out.batch_size == torch.Size([]) and DIAGNOSTICS <= set(out.keys())
        if out["accepted"]:
            accepted += 1
            assert _kl(ref_logits, actor, td) <= delta
            improvement = _surrogate(actor, td, ref_log_prob, advantage) - _surrogate(
                actor, td, ref_log_prob, torch.zeros_like(advantage)
            )
            assert improvement > 0
            assert improvement == pytest.approx(
                out["surrogate_improvement"].item(), rel=1e-3, abs=1e-6
            )
        else:
            assert all(torch.equal(p, s) for p, s in zip(actor.parameters(), before, strict=True))
    assert accepted >= 8, accepted  # measured: 10 of 10


def test_value_network_regression_reduces_the_value_loss():
    torch.manual_seed(0)
    actor = make_actor(hidden=8)
    td = make_trajectories(mu=8, T=10, seed=3, reward_scale=5.0)
    trpo = TRPO(
        actor, delta=1e-3, value_lr=1e-2, value_epochs=10, value_minibatches=2, value_hidden=(16,)
    )
    losses = [trpo.step(td)["value_loss"].item() for _ in range(8)]
    assert trpo.value_network is not None
    assert losses[-1] < 0.5 * losses[0]
    assert all(
        p.grad is None or torch.isfinite(p.grad).all() for p in trpo.value_network.parameters()
    )


def test_padding_does_not_change_the_update():
    """GAE on padded episodes: garbage past an episode's end must not leak in."""
    torch.manual_seed(0)
    actor_a = make_actor(hidden=8)
    actor_b = make_actor(hidden=8)
    actor_b.load_state_dict(actor_a.state_dict())
    value_a = make_value_network(4, (8,))
    value_b = make_value_network(4, (8,))
    value_b.load_state_dict(value_a.state_dict())
    td = make_trajectories(mu=6, T=10, seed=5)
    mask = td[MASK]
    noisy = td.clone()
    for key in ("observation", ("next", "observation")):
        noisy[key] = torch.where(mask[..., None], td[key], 50 * torch.randn_like(td[key]))
    noisy["next", "reward"] = torch.where(
        mask[..., None], td["next", "reward"], torch.full_like(td["next", "reward"], 7.0)
    )
    torch.manual_seed(1)
    out_a = TRPO(actor_a, value_a, delta=1e-2, value_epochs=0).step(td)
    torch.manual_seed(1)
    out_b = TRPO(actor_b, value_b, delta=1e-2, value_epochs=0).step(noisy)
    assert out_a["accepted"] and out_b["accepted"]
    for pa, pb in zip(actor_a.parameters(), actor_b.parameters(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-6)


def test_rank_transform_steps_along_the_centred_ranks_of_the_advantages():
    """Beyond standard TRPO: ``return_transform="rank"`` gives the step of a TRPO whose
    advantages are the centred ranks (mean 0, in [-1/2, 1/2]) of the raw GAE advantages,
    padding 0; property over several random batches, most steps accepted."""
    from torchrl_em.functional.returns import scaled_ranks

    accepted = 0
    for seed in range(4):
        torch.manual_seed(seed)
        actor_a, value_a = make_actor(hidden=8), make_value_network(4, (8,))
        actor_b, value_b = make_actor(hidden=8), make_value_network(4, (8,))
        actor_b.load_state_dict(actor_a.state_dict())
        value_b.load_state_dict(value_a.state_dict())
        td = make_trajectories(mu=6, T=10, seed=seed, reward_scale=3.0)
        mask = td[MASK]
        ranked = TRPO(actor_a, value_a, delta=1e-2, value_epochs=0, return_transform="rank")
        plain = TRPO(actor_b, value_b, delta=1e-2, value_epochs=0, normalize_advantage=False)
        raw, target = plain.critic.advantages(td, mask, normalize=False)
        expected = torch.zeros_like(raw)
        expected[mask] = scaled_ranks(raw[mask]) - 0.5
        assert expected[mask].mean().abs() < 1e-6 and expected.abs().max() <= 0.5
        plain.critic.advantages = lambda *args, _out=(expected, target), **kwargs: _out
        out_a, out_b = ranked.step(td), plain.step(td)
        assert bool(out_a["accepted"]) == bool(out_b["accepted"])
        accepted += int(out_a["accepted"])
        for pa, pb in zip(actor_a.parameters(), actor_b.parameters(), strict=True):
            torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-7)
    assert accepted >= 3, accepted
    with pytest.raises(ValueError, match="return_transform must be one of"):
        TRPO(make_actor(), return_transform="shift")


def test_trpo_and_cbem_share_the_engine():
    import torchrl_em.optimizers.cbem as cbem_module
    import torchrl_em.optimizers.trpo as trpo_module
    from torchrl_em.optimizers import trust_region_step

    assert trpo_module.trust_region_step is trust_region_step
    assert cbem_module.trust_region_step is trust_region_step


def test_preset_is_on_policy():
    from torchrl_em.envs import make_env
    from torchrl_em.training.algorithms import build_algorithm

    config = preset("trpo", "cartpole")
    assert config.trpo.delta == 1e-3
    assert config.repository_capacity == config.mu  # the latest mu episodes only
    algo = build_algorithm(config, make_env("cartpole", num_envs=1))
    assert isinstance(algo.update, TRPO) and algo.update.critic.hidden == config.hidden


def test_argument_validation():
    actor = make_actor()
    for kwargs in (
        dict(delta=-1.0),
        dict(gamma=0.0),
        dict(gae_lambda=1.5),
        dict(value_minibatches=0),
        dict(fvp="exact"),
    ):
        with pytest.raises(ValueError):
            TRPO(actor, **kwargs)


@pytest.mark.parametrize("seed", range(3))
def test_gauss_newton_and_double_backprop_give_the_same_update(seed):
    """The default Gauss-Newton Fisher-vector product changes no result beyond rounding
    (float64: in float32, CG on a nearly singular A amplifies rounding to ~1e-3)."""
    after = {}
    for fvp in ("double_backprop", "gauss_newton"):
        torch.manual_seed(seed)
        actor = make_actor(hidden=12).double()
        value_net = make_value_network(4, (8,)).double()
        td = make_trajectories(mu=8, T=10, seed=seed, reward_scale=3.0)
        td = td.apply(lambda x: x.double() if x.is_floating_point() else x)
        out = TRPO(actor, value_net, delta=1e-2, fvp=fvp).step(td)
        assert out["applied"]
        after[fvp] = torch.cat([p.detach().reshape(-1) for p in actor.parameters()])
    a, b = after.values()
    assert (a - b).norm() / a.norm() < 1e-6


@pytest.mark.learning
def test_trpo_solves_cartpole_with_the_paper_settings():
    """Table I (delta 1e-3, b 800, 32x32; mu = capacity = 20): avg100 >= 195 in 200 iterations."""
    config = preset("trpo", "cartpole", seed=0)
    assert config.iterations == 200
    result = train(config, progress=False, stop_when_solved=True)
    assert result.solved_at is not None
    assert result.solved_at["iteration"] <= 200
    rows = [r for r in result.rows if r.get("applied") is not None]
    assert all(r["kl"] <= 1e-3 for r in rows)
