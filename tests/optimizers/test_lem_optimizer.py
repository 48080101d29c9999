import copy

import pytest
import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import mean_state_kl, policy_distribution
from torchrl_em.functional.policy import state_kls, step_log_prob
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import LEM


def _one_try_kl(actor, td, lmbda, lr):
    """KL of a single SGD step at ``lmbda`` from the current parameters (on a copy)."""
    clone = copy.deepcopy(actor)
    loss = LEMLoss(clone)
    opt = torch.optim.SGD(loss.parameters(), lr=lr)
    with torch.no_grad():
        ref = policy_distribution(clone, td)
        ref = type(ref)(logits=ref.logits.detach())
    loss(td, lmbda=lmbda)["loss_lem"].backward()
    opt.step()
    with torch.no_grad():
        return mean_state_kl(
            ref, policy_distribution(clone, td), td["collector", "mask"]
        ).item(), clone


def _setup():
    torch.manual_seed(0)
    actor = make_actor(hidden=16)
    td = make_trajectories(mu=10, T=12, seed=5, reward_scale=5.0)
    return actor, td


def test_lambda_search_stops_at_first_lambda_within_delta_and_restores_between_tries():
    actor, td = _setup()
    lr = 5.0
    kls = [_one_try_kl(actor, td, 10.0**k, lr)[0] for k in range(5)]
    assert kls == sorted(kls, reverse=True), "KL should shrink as lambda grows (SGD)"
    delta = (kls[1] + kls[2]) / 2  # lambda = 1 and 10 fail, 100 is the first to pass
    expected_params = list(_one_try_kl(actor, td, 100.0, lr)[1].parameters())

    loss = LEMLoss(actor)
    lem = LEM(loss, torch.optim.SGD(loss.parameters(), lr=lr), delta=delta)
    out = lem.step(td)
    assert out["tries"].item() == 3
    assert out["lambda"].item() == 100.0
    assert out["accepted"].item() and out["applied"].item()
    assert out["kl"].item() <= delta
    assert out["kl"].item() == pytest.approx(kls[2], rel=1e-4)
    # parameters equal ONE step at lambda = 100 from theta: the failed tries were undone
    for p, q in zip(actor.parameters(), expected_params, strict=True):
        torch.testing.assert_close(p, q)


def test_no_lambda_fits_keep_last_vs_reject():
    actor, td = _setup()
    theta = [p.detach().clone() for p in actor.parameters()]
    loss = LEMLoss(actor)
    lem = LEM(
        loss,
        torch.optim.SGD(loss.parameters(), lr=5.0),
        delta=1e-12,
        max_tries=3,
        on_failure="reject",
    )
    out = lem.step(td)
    assert out["tries"].item() == 3 and not out["accepted"].item() and not out["applied"].item()
    assert out["kl"].item() == 0.0
    for p, q in zip(actor.parameters(), theta, strict=True):
        assert torch.equal(p, q)

    lem.on_failure = "keep_last"
    out = lem.step(td)
    assert not out["accepted"].item() and out["applied"].item()
    assert out["lambda"].item() == 100.0
    assert out["kl"].item() > 1e-12
    assert any(not torch.equal(p, q) for p, q in zip(actor.parameters(), theta, strict=True))


def test_optimizer_state_is_restored_between_tries():
    actor, td = _setup()
    loss = LEMLoss(actor)
    optimizer = torch.optim.Adam(loss.parameters(), lr=0.5)
    lem = LEM(loss, optimizer, delta=1e-12, max_tries=4, on_failure="keep_last")
    lem.step(td)
    # four tries, each from a restored state: Adam has taken exactly one step
    steps = {int(state["step"]) for state in optimizer.state.values()}
    assert steps == {1}


def test_several_epochs_take_several_steps():
    actor, td = _setup()
    loss = LEMLoss(actor)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)
    out = LEM(loss, optimizer, delta=1.0, epochs=5).step(td)
    assert out["accepted"].item() and out["tries"].item() == 1
    assert {int(s["step"]) for s in optimizer.state.values()} == {5}


def test_diverging_update_is_rolled_back():
    actor, td = _setup()
    theta = [p.detach().clone() for p in actor.parameters()]
    loss = LEMLoss(actor)
    optimizer = torch.optim.SGD(loss.parameters(), lr=float("inf"))
    out = LEM(loss, optimizer, delta=1e-3, on_failure="keep_last").step(td)
    assert out["diverged"].item() and not out["applied"].item()
    for p, q in zip(actor.parameters(), theta, strict=True):
        assert torch.equal(p, q)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(delta=0.0), "delta"),
        (dict(delta=-1.0), "delta"),
        (dict(epochs=0), "epochs"),
        (dict(lambda_init=0.0), "lambda_init"),
        (dict(lambda_factor=1.0), "lambda_factor"),
        (dict(max_tries=0), "max_tries"),
        (dict(on_failure="retry"), "on_failure"),
        (dict(minibatches=0), "minibatches"),
        (dict(minibatches=2, max_samples=1), "max_samples"),
        (dict(minibatches=2, max_samples=True), "max_samples"),
        (dict(max_samples=100), "max_samples needs minibatches"),
    ],
)
def test_bad_settings_raise(kwargs, message):
    loss = LEMLoss(make_actor())
    with pytest.raises(ValueError, match=message):
        LEM(loss, torch.optim.Adam(loss.parameters()), **kwargs)


def _independent_kl(before, after, td) -> float:
    """D1 recomputed in float64 on copies of the policies before and after an update."""
    mask = td["collector", "mask"]
    td64 = td.clone()
    td64["observation"] = td["observation"].double()
    with torch.no_grad():
        p = policy_distribution(copy.deepcopy(before).double(), td64)
        q = policy_distribution(copy.deepcopy(after).double(), td64)
    return mean_state_kl(type(p)(logits=p.logits), q, mask).item()


@pytest.mark.parametrize("optimizer_name", ["adam", "sgd"])
@pytest.mark.parametrize("on_failure", ["backtrack", "reject"])
def test_every_applied_update_obeys_delta(optimizer_name, on_failure):
    """Property: over random small policies and batches, with lrs from timid to reckless,
    every update the optimizer applies has an independently measured D1 <= delta; the
    property must be exercised (enough applied updates, and failed searches too)."""
    applied = overshoots = 0
    for case in range(24):
        torch.manual_seed(case)
        actor = make_actor(hidden=int(torch.randint(4, 17, ()).item()))
        td = make_trajectories(mu=8, T=10, seed=100 + case, reward_scale=float(1 + case % 5))
        delta = [1e-4, 1e-3, 1e-2][case % 3]
        lr = [1e-3, 3e-2, 1.0, 30.0][case % 4]
        loss = LEMLoss(actor)
        cls = torch.optim.Adam if optimizer_name == "adam" else torch.optim.SGD
        lem = LEM(loss, cls(loss.parameters(), lr=lr), delta=delta, on_failure=on_failure)
        for _ in range(3):  # a warmed-up optimizer state after the first update
            before = copy.deepcopy(actor)
            out = lem.step(td)
            kl = _independent_kl(before, actor, td)
            if out["applied"]:
                applied += 1
                assert out["accepted"], "an applied step must be an accepted one"
                assert kl <= delta * (1 + 1e-4), (case, kl, delta)
                assert out["kl"].item() == pytest.approx(kl, rel=1e-3, abs=1e-9)
            else:
                assert kl < 1e-30, "an update that was not applied left the policy unchanged"
            # the bound had work to do: a lambda try or the whole search overshot delta
            overshoots += int(out["tries"].item() > 1 or out["backtracks"].item() > 0)
            overshoots += int(out["kl_search"].item() > delta)
    assert applied >= 30, applied
    assert overshoots >= 10, overshoots


def test_backtracking_keeps_a_fraction_of_the_last_try_under_adam():
    """Adam at a large lr: no lambda meets delta; the kept step is a fraction of the last
    try's, within delta, and the search stopped once lambda no longer shrank the KL."""
    actor, td = _setup()
    loss = LEMLoss(actor)
    lem = LEM(loss, torch.optim.Adam(loss.parameters(), lr=0.3), delta=1e-4)
    out = lem.step(td)
    assert out["kl_search"].item() > 1e-4
    assert out["tries"].item() < lem.max_tries  # stop_when_flat
    assert out["accepted"] and out["applied"] and out["backtracks"].item() >= 1
    assert 0 < out["step_fraction"].item() < 1
    assert 0 < out["kl"].item() <= 1e-4


@pytest.mark.parametrize("credit", ["trajectory", "reward_to_go"])
def test_shared_gradient_equals_one_loss_pass_per_try(credit):
    """The one-forward path (eq. 26 linear in the modified rewards) gives the same update
    as running the loss forward/backward for every lambda try, for whole-trajectory and
    (beyond the paper) per-step samples."""
    for name, lr in (("sgd", 5.0), ("adam", 0.05)):
        results = []
        for shared in (True, False):
            actor, td = _setup()
            actor.double()  # float64: Adam turns float32 rounding of tiny gradients into steps
            td["observation"] = td["observation"].double()
            td["next", "reward"] = td["next", "reward"].double()
            loss = LEMLoss(actor, credit=credit)
            cls = torch.optim.Adam if name == "adam" else torch.optim.SGD
            lem = LEM(loss, cls(loss.parameters(), lr=lr), delta=1e-3, shared_gradient=shared)
            outs = [lem.step(td) for _ in range(3)]
            results.append((outs, [p.detach().clone() for p in actor.parameters()]))
        (outs_a, params_a), (outs_b, params_b) = results
        assert sum(o["tries"].item() for o in outs_a) >= 4  # several lambdas were tried
        for a, b in zip(outs_a, outs_b, strict=True):
            assert a["tries"].item() == b["tries"].item()
            assert a["lambda"].item() == b["lambda"].item()
            assert a["kl"].item() == pytest.approx(b["kl"].item(), rel=1e-4, abs=1e-10)
        for p, q in zip(params_a, params_b, strict=True):
            torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


def test_sgd_step_is_eq26_with_alpha_equal_to_lr():
    """theta' = theta + alpha sum_i grad log Pr(xi_i) R_hat(xi_i, lambda) (eq. 26)."""
    actor, td = _setup()
    alpha, lmbda = 0.01, 10.0
    theta = torch.cat([p.detach().reshape(-1).clone() for p in actor.parameters()])
    mask = td["collector", "mask"]
    from torchrl_em.functional import trajectory_log_prob
    from torchrl_em.functional.returns import discounted_returns

    r_hat = LEMLoss.modified_rewards(discounted_returns(td["next", "reward"], mask, 0.99), lmbda)
    direction = torch.zeros_like(theta)
    for i in range(td.shape[0]):
        actor.zero_grad()
        trajectory_log_prob(
            policy_distribution(actor, td[i : i + 1]), td["action"][i : i + 1], mask[i : i + 1]
        ).sum().backward()
        direction += torch.cat([p.grad.reshape(-1) for p in actor.parameters()]) * r_hat[i]
    loss = LEMLoss(actor)
    out = LEM(
        loss, torch.optim.SGD(loss.parameters(), lr=alpha), delta=10.0, lambda_init=lmbda
    ).step(td)
    assert out["accepted"] and out["tries"].item() == 1
    theta_new = torch.cat([p.detach().reshape(-1) for p in actor.parameters()])
    assert direction.norm() > 0
    torch.testing.assert_close(theta_new, theta + alpha * direction, rtol=1e-5, atol=1e-7)


def test_equal_returns_batch_is_skipped_and_touches_nothing():
    actor, td = _setup()
    td["next", "reward"] = torch.zeros_like(td["next", "reward"])  # every return is 0
    loss = LEMLoss(actor)
    optimizer = torch.optim.Adam(loss.parameters(), lr=0.1)
    lem = LEM(loss, optimizer, delta=1e-2)
    lem.step(make_trajectories(mu=10, T=12, seed=5, reward_scale=5.0))  # Adam has momentum now
    theta = [p.detach().clone() for p in actor.parameters()]
    state = copy.deepcopy(optimizer.state_dict())
    out = lem.step(td)
    assert out["skipped"] and not out["applied"] and not out["accepted"]
    assert out["tries"].item() == 0 and out["kl"].item() == 0.0
    for p, q in zip(actor.parameters(), theta, strict=True):
        assert torch.equal(p, q)  # bit-identical, although Adam's momentum is non-zero
    after = optimizer.state_dict()["state"]
    for k, v in state["state"].items():
        assert torch.equal(after[k]["exp_avg"], v["exp_avg"])
        assert int(after[k]["step"]) == int(v["step"])
    from torchrl_em.training.metrics import update_status

    assert update_status({k: v.item() for k, v in out.items()}) == "skipped_degenerate"


def test_lambda_scale_returns_is_relative_to_the_spread():
    loss = LEMLoss(make_actor())
    lem = LEM(loss, torch.optim.Adam(loss.parameters()), lambda_init=0.5, lambda_scale="returns")
    lambdas = lem.lambdas(torch.tensor([10.0, 30.0, 50.0]))
    assert lambdas[0] == pytest.approx(20.0) and lambdas[1] == pytest.approx(200.0)
    assert len(lambdas) == lem.max_tries


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(lambda_scale="relative"), "lambda_scale"),
        (dict(flat_ratio=1.0), "flat_ratio"),
        (dict(backtrack_factor=1.0), "backtrack_factor"),
        (dict(max_backtracks=0), "max_backtracks"),
        (dict(lambda_init=float("inf")), "lambda_init"),
        (dict(max_state_kl=0.0), "max_state_kl"),
        (dict(max_state_kl=float("inf")), "max_state_kl"),
    ],
)
def test_bad_bound_settings_raise(kwargs, message):
    loss = LEMLoss(make_actor())
    with pytest.raises(ValueError, match=message):
        LEM(loss, torch.optim.Adam(loss.parameters()), **kwargs)


@pytest.mark.parametrize(
    "credit, cap",
    [("trajectory", None), ("reward_to_go", None), ("reward_to_go", 12), ("reward_to_go", 10**6)],
)
def test_minibatches_step_on_each_random_part_of_the_samples(credit, cap):
    """minibatches=k: k SGD steps per epoch, each the loss gradient of 1/k of the samples
    (trajectories, or valid steps), drawn by one randperm per epoch; ``max_samples`` the
    first of that permutation (all of it when the batch fits)."""
    actor, td = _setup()
    reference = copy.deepcopy(actor)
    kwargs = dict(credit=credit, return_transform="shift")
    loss = LEMLoss(actor, **kwargs)
    lem = LEM(
        loss,
        torch.optim.SGD(loss.parameters(), lr=0.05),
        delta=10.0,
        epochs=2,
        minibatches=3,
        max_samples=cap,
    )
    torch.manual_seed(7)
    out = lem.step(td)
    assert out["tries"].item() == 1 and out["applied"].item()

    # the same steps by hand on the copy
    ref_loss = LEMLoss(reference, **kwargs)
    opt = torch.optim.SGD(ref_loss.parameters(), lr=0.05)
    mask = td["collector", "mask"]
    with torch.no_grad():
        dist = policy_distribution(reference, td)
        td = td.copy()
        td["reference_log_prob"] = step_log_prob(dist, td["action"], mask)
    returns = ref_loss.transformed_returns(td)
    samples = (
        td
        if credit == "trajectory"
        else td.select("observation", "action", "reference_log_prob")[mask]
    )
    n = returns.shape[0]
    assert n >= 10  # 10 trajectories, or every valid step
    if cap == 12:
        assert n > 2 * cap  # the cap binds
    torch.manual_seed(7)
    steps = 0
    for _ in range(2):
        for index in torch.randperm(n)[: cap or n].tensor_split(3):
            opt.zero_grad()
            ref_loss(samples[index], lmbda=out["lambda"].item(), returns=returns[index])[
                "loss_lem"
            ].backward()
            opt.step()
            steps += 1
    assert steps == 6
    for p, q in zip(actor.parameters(), reference.parameters(), strict=True):
        torch.testing.assert_close(p, q)


def test_minibatches_keep_every_applied_update_within_delta():
    actor, td = _setup()
    loss = LEMLoss(actor, credit="reward_to_go", return_transform="shift")
    lem = LEM(
        loss, torch.optim.Adam(loss.parameters(), lr=0.05), delta=1e-3, epochs=3, minibatches=4
    )
    applied = 0
    for _ in range(6):
        before = copy.deepcopy(actor)
        out = lem.step(td)
        if out["applied"].item():
            applied += 1
            assert _independent_kl(before, actor, td) <= 1e-3 * (1 + 1e-4)
    assert applied >= 4


@pytest.mark.parametrize("start_lr", [1e-4, 0.1])
def test_adapt_lr_moves_the_rate_until_delta_binds(start_lr):
    """From a timid Adam rate adapt_lr doubles the rate after each step below delta / 2;
    from a reckless one it halves it after each step that overshot delta. Either way the
    applied KL settles near delta (within the x4 band one factor of 2 in the rate
    makes), every applied step meets delta, and the rate is the optimizer's own (so
    checkpoints carry it)."""
    actor, td = _setup()
    loss = LEMLoss(actor)
    optimizer = torch.optim.Adam(loss.parameters(), lr=start_lr)
    lem = LEM(loss, optimizer, delta=1e-3, adapt_lr=2.0)
    grew = shrank = 0
    late_kls = []
    for i in range(20):
        before_rate = optimizer.param_groups[0]["lr"]
        before = copy.deepcopy(actor)
        out = lem.step(td)
        rate = optimizer.param_groups[0]["lr"]
        assert out["lr"].item() == pytest.approx(rate)
        if out["applied"].item():
            assert _independent_kl(before, actor, td) <= 1e-3 * (1 + 1e-4)
        if out["backtracks"].item() > 0 or not out["accepted"].item():
            shrank += 1
            assert rate == pytest.approx(before_rate / 2)
        elif out["kl"].item() < 5e-4:
            grew += 1
            assert rate == pytest.approx(before_rate * 2)
        else:
            assert rate == before_rate
        if i >= 14:
            late_kls.append(out["kl"].item())
    assert (grew >= 3) if start_lr < 1e-3 else (shrank >= 3), (grew, shrank)
    assert all(1e-3 / 10 <= kl <= 1e-3 for kl in late_kls), late_kls
    assert 1e-4 < rate < 0.1


def test_adapt_lr_respects_its_bounds_and_off_leaves_the_rate_alone():
    actor, td = _setup()
    loss = LEMLoss(actor)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-4)
    lem = LEM(loss, optimizer, delta=1e-1, adapt_lr=10.0, lr_bounds=(1e-5, 2e-3))
    for _ in range(3):
        lem.step(td)
    assert optimizer.param_groups[0]["lr"] == 2e-3  # 1e-4 x 10 x 10, capped
    other = LEMLoss(make_actor(hidden=16))
    plain = LEM(other, torch.optim.Adam(other.parameters(), lr=1e-4))
    out = plain.step(td)
    assert "lr" not in out.keys() and plain.optimizer.param_groups[0]["lr"] == 1e-4


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(adapt_lr=1.0), "adapt_lr"),
        (dict(adapt_lr=float("inf")), "adapt_lr"),
        (dict(adapt_lr=1.5, lr_bounds=(1e-2, 1e-3)), "lr_bounds"),
        (dict(adapt_lr=1.5, lr_bounds=(0.0, 1e-3)), "lr_bounds"),
    ],
)
def test_bad_adapt_lr_settings_raise(kwargs, message):
    loss = LEMLoss(make_actor())
    with pytest.raises(ValueError, match=message):
        LEM(loss, torch.optim.Adam(loss.parameters()), **kwargs)


def test_adapt_lambda_carries_the_search_over_updates_until_delta_binds():
    """Beyond the paper: with plain SGD (where lambda sets the step, KL ~ 1 / lambda^2)
    and a start far too cautious (KL ~1e-8 against delta), the search starts each
    update where the last one ended, one factor lower after a step below delta / 2. The
    transitions follow that rule exactly, the start both falls and is pushed back up by
    the search, every applied step meets delta, and the late steps use most of it."""
    actor, td = _setup()
    loss = LEMLoss(actor)
    delta, factor = 1e-3, 2.0
    lem = LEM(
        loss,
        torch.optim.SGD(loss.parameters(), lr=5.0),
        delta=delta,
        lambda_init=1e6,
        lambda_factor=factor,
        adapt_lambda=factor,
    )
    lowered = searched = 0
    late_kls = []
    for i in range(30):
        start = lem.lambda_init * lem.lambda_start
        before = copy.deepcopy(actor)
        out = lem.step(td)
        tries, lmbda, kl = out["tries"].item(), out["lambda"].item(), out["kl"].item()
        assert lmbda == pytest.approx(start * factor ** (tries - 1))
        assert out["applied"].item() and _independent_kl(before, actor, td) <= delta * (1 + 1e-4)
        searched += tries > 1
        expected = lmbda / factor if (kl < delta / 2 and out["backtracks"].item() == 0) else lmbda
        lowered += expected < lmbda
        assert lem.lambda_init * lem.lambda_start == pytest.approx(expected)
        if i >= 20:
            late_kls.append(kl)
    assert lowered >= 5 and searched >= 3, (lowered, searched)
    assert all(delta / 8 <= kl <= delta for kl in late_kls), late_kls
    # the paper (adapt_lambda off) starts every search at lambda_init: the KL stays tiny
    paper = LEMLoss(copy.deepcopy(actor))
    off = LEM(paper, torch.optim.SGD(paper.parameters(), lr=5.0), delta=delta, lambda_init=1e6)
    out = off.step(td)
    assert out["lambda"].item() == 1e6 and out["kl"].item() < delta / 100


def test_adapt_lambda_start_is_checkpointed_and_bad_factors_raise():
    actor, td = _setup()
    loss = LEMLoss(actor)
    lem = LEM(loss, torch.optim.SGD(loss.parameters(), lr=5.0), lambda_init=1e6, adapt_lambda=3.0)
    for _ in range(3):
        lem.step(td)
    assert lem.lambda_start == pytest.approx(3.0**-3)
    other = LEMLoss(copy.deepcopy(actor))
    resumed = LEM(other, torch.optim.SGD(other.parameters(), lr=5.0), adapt_lambda=3.0)
    resumed.load_state_dict(lem.state_dict())
    assert resumed.lambda_start == lem.lambda_start
    plain = LEM(other, torch.optim.SGD(other.parameters(), lr=5.0))
    assert "lambda_start" not in plain.state_dict()
    resumed.load_state_dict(plain.state_dict())  # an older checkpoint: the paper's start
    assert resumed.lambda_start == 1.0
    for bad in (1.0, 0.5, float("inf")):
        with pytest.raises(ValueError, match="adapt_lambda"):
            LEM(loss, torch.optim.SGD(loss.parameters(), lr=1.0), adapt_lambda=bad)


def _largest_state_kl(before, after, td) -> float:
    """The largest valid state's KL, recomputed in float64 on copies of the policies."""
    td64 = td.clone()
    td64["observation"] = td["observation"].double()
    with torch.no_grad():
        p = policy_distribution(copy.deepcopy(before).double(), td64)
        q = policy_distribution(copy.deepcopy(after).double(), td64)
    return state_kls(type(p)(logits=p.logits), q, td["collector", "mask"]).max().item()


def test_kl_max_is_the_largest_state_kl_and_a_loose_bound_changes_nothing():
    """Without max_state_kl the update reports its largest state KL (``kl_max``); a bound
    that never binds gives the very same update, bit for bit."""
    results = []
    for bound in (None, 1e9):
        actor, td = _setup()
        before = copy.deepcopy(actor)
        loss = LEMLoss(actor)
        lem = LEM(
            loss, torch.optim.Adam(loss.parameters(), lr=0.05), delta=1e-3, max_state_kl=bound
        )
        out = lem.step(td)
        assert out["applied"]
        assert out["kl_max"].item() == pytest.approx(_largest_state_kl(before, actor, td), rel=1e-3)
        assert out["kl_max"].item() > out["kl"].item()  # the largest exceeds the mean
        results.append((out, [p.detach().clone() for p in actor.parameters()]))
    (a, pa), (b, pb) = results
    assert all(torch.equal(x, y) for x, y in zip(pa, pb, strict=True))
    assert a["kl"].item() == b["kl"].item() and a["kl_max"].item() == b["kl_max"].item()


@pytest.mark.parametrize("optimizer_name", ["adam", "sgd"])
def test_max_state_kl_bounds_every_state_of_every_applied_update(optimizer_name):
    """Property: with max_state_kl = m, every applied update keeps D1 <= delta and every
    state's KL <= m (measured independently); the bound must have bitten (updates that
    the mean alone would have let through with a state over m)."""
    applied = bitten = 0
    for case in range(16):
        torch.manual_seed(case)
        actor = make_actor(hidden=int(torch.randint(4, 17, ()).item()))
        td = make_trajectories(mu=8, T=10, seed=200 + case, reward_scale=float(1 + case % 5))
        delta = [1e-3, 1e-2][case % 2]
        bound = delta  # the largest state KL of a free update is 0.04x to 4x delta here
        lr = [3e-2, 1.0, 30.0][case % 3]
        cls = torch.optim.Adam if optimizer_name == "adam" else torch.optim.SGD
        free = copy.deepcopy(actor)
        free_loss = LEMLoss(free)
        free_lem = LEM(free_loss, cls(free_loss.parameters(), lr=lr), delta=delta)
        free_before = copy.deepcopy(free)
        if free_lem.step(td)["applied"]:
            bitten += int(_largest_state_kl(free_before, free, td) > bound)
        loss = LEMLoss(actor)
        lem = LEM(loss, cls(loss.parameters(), lr=lr), delta=delta, max_state_kl=bound)
        before = copy.deepcopy(actor)
        out = lem.step(td)
        if out["applied"]:
            applied += 1
            assert _independent_kl(before, actor, td) <= delta * (1 + 1e-4)
            largest = _largest_state_kl(before, actor, td)
            assert largest <= bound * (1 + 1e-4), (case, largest, bound)
            assert out["kl_max"].item() == pytest.approx(largest, rel=1e-3, abs=1e-9)
    assert applied >= 8, applied
    assert bitten >= 4, bitten
