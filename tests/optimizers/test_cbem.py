"""CBEM (Algorithm 1): the update on trajectory batches, and CartPole learning."""

import pytest
import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em import preset, train
from torchrl_em.functional import discounted_returns, policy_distribution
from torchrl_em.optimizers import CBEM, bayesian_quadrature_gradient, trajectory_scores

MASK = ("collector", "mask")
DIAGNOSTICS = {"kl", "accepted", "applied", "backtracks", "step_fraction", "cg_residual", "skipped"}


@pytest.fixture(autouse=True)
def _one_thread():
    """One BLAS thread: eigh and CG on small matrices run ~10x slower oversubscribed on
    the shared 2-core CI machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _snapshot(actor):
    return [p.detach().clone() for p in actor.parameters()]


def _bitwise_equal(actor, snapshot):
    return all(torch.equal(p, s) for p, s in zip(actor.parameters(), snapshot, strict=True))


def _kl(ref_logits, actor, td):
    mask = td[MASK]
    with torch.no_grad():
        new = torch.log_softmax(policy_distribution(actor, td).logits, -1)
        p = torch.softmax(ref_logits, -1)
        kl = (p * (torch.log_softmax(ref_logits, -1) - new)).sum(-1)
    return (kl[mask].sum() / mask.sum()).item()


@pytest.mark.parametrize("probabilistic", [True, False])
def test_step_returns_diagnostics_and_respects_delta(probabilistic):
    torch.manual_seed(0)
    actor = make_actor(hidden=16, probabilistic=probabilistic)
    td = make_trajectories(mu=10, T=12, seed=1, reward_scale=2.0)
    ref_logits = policy_distribution(actor, td).logits.detach()
    before = _snapshot(actor)
    out = CBEM(actor, delta=1e-3).step(td)
    assert out.batch_size == torch.Size([])
    assert DIAGNOSTICS <= set(out.keys())
    assert out["accepted"] and out["applied"] and not out["skipped"]
    assert not _bitwise_equal(actor, before)
    measured = _kl(ref_logits, actor, td)
    assert measured <= 1e-3 and measured == pytest.approx(out["kl"].item(), rel=1e-4)
    assert measured > 1e-3 * 0.8**15  # it moved by a step of the trust region's size


VARIANTS = [
    dict(kernel="fisher"),
    dict(kernel="identity"),
    dict(kernel="fisher", hyperparameters="fitted"),
    dict(kernel="fisher+initial_state", hyperparameters="fitted"),
]


def test_accepted_steps_have_measured_kl_within_delta():
    """Property test over random policies, batches, deltas, gradients (C = I, fixed and
    fitted BQ, the extension) and subsampling: every applied step has measured
    D1 <= delta, every rejected one leaves theta bit-identical, and most are accepted
    (so the test cannot pass vacuously)."""
    cases, accepted = 0, 0
    for seed in range(16):
        torch.manual_seed(seed)
        actor = make_actor(hidden=int(torch.randint(3, 24, ()).item()))
        with torch.no_grad():
            for p in actor.parameters():
                p.mul_(torch.empty(()).uniform_(0.3, 3.0))
        td = make_trajectories(
            mu=int(torch.randint(2, 16, ()).item()), T=10, seed=100 + seed, reward_scale=5.0
        )
        delta = 10 ** torch.empty(()).uniform_(-5, -1).item()
        ref_logits = policy_distribution(actor, td).logits.detach()
        before = _snapshot(actor)
        # hessian_subsample > 1: CG sees part of the batch, the constraint must still hold.
        cbem = CBEM(actor, delta=delta, hessian_subsample=1 + seed % 3, **VARIANTS[seed % 4])
        out = cbem.step(td)
        cases += 1
        assert not out["skipped"]
        if out["applied"]:
            accepted += 1
            assert out["accepted"]
            measured = _kl(ref_logits, actor, td)
            assert 0 < measured <= delta
            assert measured == pytest.approx(out["kl"].item(), rel=1e-3, abs=1e-9)
        else:
            assert _bitwise_equal(actor, before)
    assert cases == 16 and accepted >= 12, accepted


def test_fitted_hyperparameters_are_reported_in_the_diagnostics():
    torch.manual_seed(0)
    actor = make_actor(hidden=16)
    td = make_trajectories(mu=12, T=12, seed=1, reward_scale=2.0)
    out = CBEM(actor, delta=1e-3, hyperparameters="fitted").step(td)
    assert DIAGNOSTICS <= set(out.keys()) and out["accepted"]
    bq = {k: out[k] for k in out.keys() if k.startswith("bq_")}
    assert set(bq) >= {"bq_scale", "bq_noise", "bq_fisher_damping", "bq_weight_spread"}
    assert all(torch.isfinite(v) for v in bq.values())
    assert all(bq[k] > 0 for k in ("bq_scale", "bq_noise", "bq_fisher_damping"))
    assert bq["bq_weight_spread"] >= 1
    # The fixed settings report theirs: c = 1, sigma = noise x mu.
    fixed = CBEM(make_actor(hidden=16), noise=2.0).step(td)
    assert fixed["bq_scale"] == 1 and fixed["bq_noise"] == 2.0 * 12
    assert "bq_scale" not in CBEM(make_actor(hidden=16), kernel="identity").step(td).keys()
    # The extension runs on the batch's first observations.
    ext = CBEM(make_actor(hidden=16), kernel="fisher+initial_state", hyperparameters="fitted")
    assert ext.step(td)["accepted"]


def test_step_follows_the_bayesian_gradient():
    """The step is the CG solution of A Delta = g: to first order it increases g^T theta."""
    torch.manual_seed(0)
    actor = make_actor(hidden=16)
    td = make_trajectories(mu=10, T=12, seed=2, reward_scale=2.0)
    returns = discounted_returns(td["next", "reward"], td[MASK], 0.99)
    g = bayesian_quadrature_gradient(trajectory_scores(actor, td), returns)
    theta = torch.cat([p.detach().reshape(-1) for p in actor.parameters()])
    CBEM(actor, delta=1e-4).step(td)
    moved = torch.cat([p.detach().reshape(-1) for p in actor.parameters()]) - theta
    assert torch.dot(moved, g) > 0


def test_equal_returns_batch_is_skipped_without_touching_parameters():
    torch.manual_seed(0)
    actor = make_actor()
    td = make_trajectories(mu=6, T=5)
    td[MASK] = torch.ones(6, 5, dtype=torch.bool)  # every episode lasts T steps ...
    td["next", "reward"] = torch.ones(6, 5, 1)  # ... with reward 1: Y = 0 (CartPole at 200)
    before = _snapshot(actor)
    out = CBEM(actor).step(td)
    assert out["skipped"] and not out["accepted"] and not out["applied"]
    assert out["kl"] == 0
    assert _bitwise_equal(actor, before)


def test_return_fn_is_pluggable():
    torch.manual_seed(0)
    actor = make_actor(hidden=8)
    td = make_trajectories(mu=8, T=6, seed=3)
    calls = []

    def last_reward(reward, mask):
        calls.append(reward.shape)
        return (reward * mask).flip(-1).max(-1).values

    cbem = CBEM(actor, return_fn=last_reward)
    out = cbem.step(td)
    assert calls == [torch.Size([8, 6])] and out["accepted"]
    # A return_fn that makes every return equal makes the batch degenerate.
    out = CBEM(actor, return_fn=lambda r, m: torch.zeros(r.shape[0])).step(td)
    assert out["skipped"]


def test_argument_validation():
    actor = make_actor()
    for kwargs in (
        dict(delta=0.0),
        dict(delta=float("inf")),
        dict(kernel="rbf"),
        dict(hyperparameters="learned"),
        dict(kernel="fisher+initial_state"),  # the extension needs fitted hyperparameters
        dict(noise=0.0),
        dict(cg_iterations=0),
        dict(backtrack_factor=1.5),
        dict(max_backtracks=0),
    ):
        with pytest.raises(ValueError):
            CBEM(actor, **kwargs)


def test_preset_builds_cbem_with_the_paper_delta():
    from torchrl_em.envs import make_env
    from torchrl_em.training.algorithms import build_algorithm

    config = preset("cbem", "cartpole", "paper")
    assert config.cbem.delta == 1e-4 and config.mu == 20
    algo = build_algorithm(config, make_env("cartpole", num_envs=1))
    assert isinstance(algo.update, CBEM) and algo.update.delta == 1e-4
    assert algo.update.hyperparameters == "fixed" and algo.update.kernel == "fisher"
    fitted = preset("cbem", "cartpole", "paper", cbem=dict(hyperparameters="fitted", delta=3e-3))
    algo = build_algorithm(fitted, make_env("cartpole", num_envs=1))
    assert algo.update.hyperparameters == "fitted" and algo.update.delta == 3e-3


@pytest.mark.learning
def test_cbem_solves_cartpole_with_the_paper_settings():
    """Table I (delta 1e-4, mu 20, b 800, 32x32): avg100 >= 195 within 200 iterations."""
    config = preset("cbem", "cartpole", "paper", seed=0)
    assert config.iterations == 200
    result = train(config, progress=False, stop_when_solved=True)
    assert result.solved_at is not None
    assert result.solved_at["iteration"] <= 200
    rows = [r for r in result.rows if r.get("applied") is not None]
    assert all(r["kl"] <= 1e-4 for r in rows)


@pytest.mark.learning
def test_cbem_default_solves_a_cartpole_seed_the_former_default_stalls_on():
    """The recommended preset (the uniform mixture, lifted at a 100-episode mean of 185)
    on tuning seed 2003, where the former default stalls at a best mean of 190 over 100k
    env steps: solved within 50k, the mixture lifted before the solve, every accepted
    update within delta."""
    config = preset("cbem", "cartpole", seed=2003)
    assert config.action_epsilon == 0.05 and config.action_epsilon_until == 185
    result = train(config, progress=False, stop_when_solved=True)
    assert result.solved_at is not None and result.solved_at["env_steps"] <= 50_000
    epsilons = [row["action_epsilon"] for row in result.rows]
    assert epsilons[0] == 0.05 and epsilons[-1] == 0.0  # both phases exercised
    accepted = [r for r in result.rows if r.get("accepted")]
    assert accepted and all(r["kl"] <= config.cbem.delta for r in accepted)


def _sharp_actor(seed: int, scale: float = 4.0):
    """A near-deterministic policy (weights scaled up), where the entropy bonus matters."""
    torch.manual_seed(seed)
    actor = make_actor(hidden=16)
    with torch.no_grad():
        for p in actor.parameters():
            p.mul_(scale)
    return actor


def _mean_entropy(actor, td):
    mask = td[MASK]
    with torch.no_grad():
        entropy = policy_distribution(actor, td).entropy()
    return (entropy[mask].sum() / mask.sum()).item()


def test_entropy_diagnostic_is_the_mean_over_valid_states():
    actor = _sharp_actor(0, scale=1.0)
    td = make_trajectories(mu=8, T=12, seed=3, reward_scale=2.0)
    expected = _mean_entropy(actor, td)
    out = CBEM(actor, delta=1e-3).step(td)
    assert out["entropy"].item() == pytest.approx(expected, rel=1e-5)
    assert "entropy_weight" not in out.keys()  # the paper's update: no bonus


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_entropy_bonus_raises_entropy_within_delta(seed):
    """A strong bonus turns the step towards higher entropy, still under the KL bound."""
    td = make_trajectories(mu=8, T=12, seed=10 + seed, reward_scale=2.0)
    plain, bonus = _sharp_actor(seed), _sharp_actor(seed)
    before = _mean_entropy(plain, td)
    ref_logits = policy_distribution(bonus, td).logits.detach()
    CBEM(plain, delta=1e-3).step(td)
    out = CBEM(bonus, delta=1e-3, entropy_bonus=10.0).step(td)
    assert out["accepted"] and out["entropy_weight"].item() == 10.0
    assert _kl(ref_logits, bonus, td) <= 1e-3
    assert _mean_entropy(bonus, td) > before
    assert _mean_entropy(bonus, td) > _mean_entropy(plain, td)


def test_entropy_floor_switches_the_bonus_off_above_it():
    td = make_trajectories(mu=8, T=12, seed=5, reward_scale=2.0)
    plain, floored, below = _sharp_actor(3), _sharp_actor(3), _sharp_actor(3)
    entropy = _mean_entropy(plain, td)
    CBEM(plain, delta=1e-3).step(td)
    out = CBEM(floored, delta=1e-3, entropy_bonus=1.0, entropy_floor=entropy / 2).step(td)
    assert out["entropy_weight"].item() == 0.0
    assert _bitwise_equal(floored, list(plain.parameters()))  # the paper's step exactly
    out = CBEM(below, delta=1e-3, entropy_bonus=1.0, entropy_floor=entropy * 2).step(td)
    assert out["entropy_weight"].item() == 1.0
    assert not _bitwise_equal(below, list(plain.parameters()))


def test_entropy_options_are_validated():
    actor = make_actor()
    for kwargs in (
        dict(entropy_bonus=-0.1),
        dict(entropy_bonus=float("nan")),
        dict(entropy_bonus=1.0, entropy_floor=0.0),
        dict(entropy_bonus=1.0, entropy_floor=float("inf")),
    ):
        with pytest.raises(ValueError):
            CBEM(actor, **kwargs)


def test_max_reuse_leaves_used_up_trajectories_out():
    torch.manual_seed(0)
    actor = make_actor(hidden=16)
    td = make_trajectories(mu=6, T=12, seed=7, reward_scale=2.0)
    cbem = CBEM(actor, delta=1e-3, max_reuse=2)
    for _ in range(2):  # every trajectory is fresh twice
        out = cbem.step(td)
        assert out["fresh"].item() == 6 and not out["stale"] and out["accepted"]
    before = _snapshot(actor)
    out = cbem.step(td)  # used up: skipped, parameters untouched
    assert out["stale"] and out["skipped"] and out["fresh"].item() == 0
    assert _bitwise_equal(actor, before)
    mixed = torch.cat([td[:3], make_trajectories(mu=3, T=12, seed=8, reward_scale=2.0)], 0)
    out = cbem.step(mixed)  # only the 3 new ones enter the update
    assert out["fresh"].item() == 3 and out["accepted"]
    state = cbem.state_dict()
    restored = CBEM(actor, delta=1e-3, max_reuse=2)
    restored.load_state_dict(state)
    assert restored.step(td)["stale"]  # the counts survive a checkpoint
    assert CBEM(actor, delta=1e-3).state_dict() == {}  # the paper's CBEM: no state
    for bad in (0, 1.5):
        with pytest.raises(ValueError):
            CBEM(actor, max_reuse=bad)


def test_entropy_gate_closes_when_most_samples_share_the_best_return():
    td = make_trajectories(mu=6, T=12, seed=9, reward_scale=2.0)
    actor = _sharp_actor(4)
    floor = 2 * _mean_entropy(actor, td)
    lengths = td[MASK].sum(-1)
    cbem = CBEM(
        actor, delta=1e-3, entropy_bonus=1.0, entropy_floor=floor, entropy_gate="below_best"
    )
    returns = cbem.returns(td, td[MASK])
    assert (returns == returns.max()).sum() < 3  # distinct returns: the gate is open
    assert cbem.step(td)["entropy_weight"].item() == 1.0
    tied = CBEM(
        _sharp_actor(4),
        delta=1e-3,
        entropy_bonus=1.0,
        entropy_floor=floor,
        entropy_gate="below_best",
        return_fn=lambda r, m: (m.sum(-1) >= lengths.min() + 1).float(),  # most tie at 1
    )
    values = (lengths >= lengths.min() + 1).float()
    assert 2 * (values == values.max()).sum() >= values.numel() and values.min() < 1
    assert tied.step(td)["entropy_weight"].item() == 0.0
    with pytest.raises(ValueError):
        CBEM(actor, entropy_gate="sometimes")


def test_entropy_patience_waits_for_a_stall_of_the_running_return():
    td = make_trajectories(mu=6, T=12, seed=11, reward_scale=2.0)
    actor = _sharp_actor(5)
    floor = 2 * _mean_entropy(actor, td)
    cbem = CBEM(actor, delta=1e-4, entropy_bonus=1.0, entropy_floor=floor, entropy_patience=2)
    # the same batch again and again: its mean return sets no new best after the first
    weights = [cbem.step(td)["entropy_weight"].item() for _ in range(4)]
    assert weights == [0.0, 0.0, 1.0, 1.0]
    better = td.clone()
    better["next", "reward"] = better["next", "reward"] + 10.0  # a new best: the bonus waits
    assert cbem.step(better)["entropy_weight"].item() == 0.0
    restored = CBEM(actor, delta=1e-4, entropy_bonus=1.0, entropy_floor=floor, entropy_patience=2)
    restored.load_state_dict(cbem.state_dict())
    assert restored._progress == cbem._progress
    for bad in (0, 2.0):
        with pytest.raises(ValueError):
            CBEM(actor, entropy_patience=bad)
