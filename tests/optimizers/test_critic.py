"""ValueBaseline (GAE + a fitted V(s)), shared by TRPO and LEM's credit="gae"."""

import copy

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.objectives.value import GAE

import torchrl_em.optimizers.critic as critic_module
from tests.conftest import make_actor, make_trajectories
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import LEM, ValueBaseline, make_value_network


def _td():
    td = make_trajectories(mu=8, T=10, seed=3, reward_scale=4.0)
    return td


@pytest.mark.parametrize("truncate", [False, True])
def test_advantages_are_torchrl_gae_standardised_over_valid_steps(truncate):
    """V on the valid states only gives TorchRL's GAE over the whole padded batch, on
    every valid step (terminated and time-limit-truncated episode ends)."""
    torch.manual_seed(0)
    network = make_value_network(4, (8,))
    critic = ValueBaseline(network, gamma=0.9, gae_lambda=0.8)
    td = _td()
    mask = td["collector", "mask"]
    if truncate:  # half the episodes end on the time limit: GAE bootstraps V(s_T)
        td["next", "terminated"][::2] = False
        td["next", "truncated"] = td["next", "done"] & ~td["next", "terminated"]
    assert mask.sum() > 20 and not mask.all()  # padding exercised
    advantage, target = critic.advantages(td, mask)
    full = GAE(gamma=0.9, lmbda=0.8, value_network=network)(td.copy())
    raw = full["advantage"].squeeze(-1)
    valid = raw[mask]
    torch.testing.assert_close(advantage[mask], (valid - valid.mean()) / valid.std())
    torch.testing.assert_close(target[mask], full["value_target"][mask])
    assert (advantage[~mask] == 0).all() and target.shape == (*mask.shape, 1)
    if truncate:  # the bootstrap mattered: terminated-everywhere targets differ
        ended = td.copy()
        ended["next", "terminated"] = ended["next", "done"].clone()
        ended_target = GAE(gamma=0.9, lmbda=0.8, value_network=network)(ended)["value_target"]
        assert not torch.allclose(ended_target[mask], target[mask])


def _chained(td):
    """``td`` whose next observations are the following observations within each
    episode (as a collector stores them)."""
    td = td.clone()
    mask = td["collector", "mask"]
    follows = mask[:, :-1] & mask[:, 1:] & ~td["next", "done"].squeeze(-1)[:, :-1]
    td["next", "observation"][:, :-1][follows] = td["observation"][:, 1:][follows]
    return td


@pytest.mark.parametrize("chained, shared", [(True, True), (False, True), (True, False)])
def test_following_states_lend_their_values_to_the_next_states(chained, shared, monkeypatch):
    """``V(s_{t+1})`` of a step followed by its episode's next step is that step's
    ``V(s)``: in float64 the same floats as evaluating every next state, from a forward
    of about one state per valid step; next observations of their own are evaluated."""
    td = make_trajectories(mu=8, T=10, seed=3, reward_scale=4.0)
    td = td.apply(lambda x: x.double() if x.is_floating_point() else x)
    td = _chained(td) if chained else td
    monkeypatch.setattr(critic_module, "SHARED_VALUES", shared)  # False: the reference path
    mask = td["collector", "mask"]
    torch.manual_seed(0)
    critic = ValueBaseline(make_value_network(4, (8,)).double(), gamma=0.9, gae_lambda=0.8)
    rows = []
    critic.value_network.module.register_forward_hook(
        lambda _m, inputs, _o: rows.append(inputs[0].shape[0])
    )
    value, next_value = critic._state_values(td, mask, critic._estimator_input(td))
    n = int(mask.sum())
    with torch.no_grad():
        states = td["observation"][mask]
        next_states = td["next", "observation"][mask]
        expected = critic.value_network.module(torch.cat([states, next_states]))
    assert torch.equal(value[mask], expected[:n]) and torch.equal(next_value[mask], expected[n:])
    assert (value[~mask] == 0).all() and (next_value[~mask] == 0).all()
    episodes = mask.shape[0]
    # the shortcut was taken, or not
    assert rows[0] == (n + episodes if chained and shared else 2 * n)
    assert n > 3 * episodes  # most steps have a following step


def test_value_loss_is_the_last_pass_before_each_step():
    """One full-batch step: ``value_loss`` is the batch's MSE before it."""
    torch.manual_seed(0)
    td = _td()
    mask = td["collector", "mask"]
    critic = ValueBaseline(make_value_network(4, (8,)), epochs=1, minibatches=1)
    _, target = critic.advantages(td, mask)
    with torch.no_grad():
        before = (critic.value_network(td.copy())["state_value"][mask] - target[mask]).pow(2)
    loss = critic.fit(td, mask, target)
    torch.testing.assert_close(loss, before.mean())
    unfitted = ValueBaseline(critic.value_network, epochs=0)
    with torch.no_grad():
        now = (critic.value_network(td.copy())["state_value"][mask] - target[mask]).pow(2)
    torch.testing.assert_close(unfitted.fit(td, mask, target), now.mean())
    assert not torch.allclose(now.mean(), before.mean())  # the step changed V


def test_fit_reduces_the_value_loss_and_state_round_trips():
    torch.manual_seed(0)
    critic = ValueBaseline(gamma=0.9, lr=1e-2, epochs=20, minibatches=4, hidden=(16,))
    td = _td()
    mask = td["collector", "mask"]
    _, target = critic.advantages(td, mask)  # builds the default network
    before = (critic.value_network(td.copy())["state_value"][mask] - target[mask]).pow(2).mean()
    after = critic.fit(td, mask, target)
    assert after < 0.5 * before
    other = ValueBaseline(make_value_network(4, (16,)), lr=1e-2)
    other.load_state_dict(critic.state_dict())
    for p, q in zip(
        critic.value_network.parameters(), other.value_network.parameters(), strict=True
    ):
        torch.testing.assert_close(p, q)


def test_lem_with_gae_credit_updates_policy_and_critic_within_delta():
    torch.manual_seed(0)
    actor = make_actor(hidden=16)
    td = _td()
    loss = LEMLoss(actor, credit="advantage", return_transform="shift")
    critic = ValueBaseline(make_value_network(4, (16,)), lr=1e-2)
    lem = LEM(loss, torch.optim.Adam(loss.parameters(), lr=0.05), delta=1e-3, critic=critic)
    value_before = [p.detach().clone() for p in critic.value_network.parameters()]
    applied = 0
    for _ in range(4):
        out = lem.step(td)
        assert out["kl"].item() <= 1e-3 * (1 + 1e-6)
        assert torch.isfinite(out["value_loss"])
        applied += int(out["applied"])
    assert applied >= 3
    assert any(
        not torch.equal(p, q)
        for p, q in zip(value_before, critic.value_network.parameters(), strict=True)
    )
    state = lem.state_dict()
    assert "critic" in state and "value_network" in state["critic"]


def _fitted(max_states, td, mask, target, seed=0):
    torch.manual_seed(seed)
    critic = ValueBaseline(
        make_value_network(4, (16,)), lr=1e-2, epochs=3, minibatches=4, max_states=max_states
    )
    steps = []
    critic.optimizer.register_step_post_hook(lambda *_: steps.append(1))
    seen = []
    network = critic.value_network.module
    network.register_forward_hook(lambda _m, inputs, _o: seen.append(inputs[0].shape[0]))
    torch.manual_seed(seed + 1)
    critic.fit(td, mask, target)
    return critic, len(steps), seen


def test_max_states_caps_each_pass_and_is_exact_when_the_batch_fits():
    td = _td()
    mask = td["collector", "mask"]
    n = int(mask.sum())
    _, target = ValueBaseline(make_value_network(4, (16,))).advantages(td, mask)
    full, full_steps, full_rows = _fitted(None, td, mask, target)
    assert full_steps == 12 and sum(full_rows) == 3 * n
    for cap in (n, n + 5):  # the batch fits: the same draws, the same parameters
        same, _, rows = _fitted(cap, td, mask, target)
        assert rows == full_rows
        for p, q in zip(
            same.value_network.parameters(), full.value_network.parameters(), strict=True
        ):
            assert torch.equal(p, q)
    cap = n // 3
    capped, steps, rows = _fitted(cap, td, mask, target)
    assert steps == 12 and sum(rows) == 3 * cap  # a third of the states per pass
    assert any(
        not torch.equal(p, q)
        for p, q in zip(
            capped.value_network.parameters(), full.value_network.parameters(), strict=True
        )
    )


def test_critic_and_credit_must_match():
    actor = make_actor()
    with pytest.raises(ValueError, match="needs a learned baseline"):
        loss = LEMLoss(actor, credit="advantage")
        LEM(loss, torch.optim.Adam(loss.parameters()))
    with pytest.raises(ValueError, match="does not use one"):
        loss = LEMLoss(actor)
        LEM(loss, torch.optim.Adam(loss.parameters()), critic=ValueBaseline())


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(gamma=0.0), "gamma"),
        (dict(gae_lambda=1.5), "gae_lambda"),
        (dict(lr=0.0), "value_lr"),
        (dict(minibatches=0), "value_minibatches"),
        (dict(max_states=0), "value_max_states"),
        (dict(max_states=True), "value_max_states"),
    ],
)
def test_bad_critic_settings_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ValueBaseline(**kwargs)


def test_lem_state_round_trips_with_its_critic_and_refuses_a_missing_one():
    torch.manual_seed(0)
    td = _td()

    def build(seed):
        torch.manual_seed(seed)
        actor = make_actor(hidden=16)
        loss = LEMLoss(actor, credit="advantage", return_transform="shift")
        critic = ValueBaseline(make_value_network(4, (16,)), lr=1e-2)
        return LEM(loss, torch.optim.Adam(loss.parameters(), lr=0.05), critic=critic)

    trained = build(0)
    for _ in range(2):
        trained.step(td)
    fresh = build(1)
    fresh.load_state_dict(trained.state_dict())
    for p, q in zip(
        fresh.critic.value_network.parameters(),
        trained.critic.value_network.parameters(),
        strict=True,
    ):
        torch.testing.assert_close(p, q)
    assert fresh.critic.optimizer.state_dict()["state"]  # Adam moments came along
    plain_loss = LEMLoss(make_actor(hidden=16))
    plain = LEM(plain_loss, torch.optim.Adam(plain_loss.parameters()))
    with pytest.raises(RuntimeError, match="holds a critic"):
        plain.load_state_dict(trained.state_dict())


def test_fit_on_tensors_equals_the_tensordict_path():
    """The default network's tensor fast path takes exactly the generic path's steps."""

    class Generic(torch.nn.Module):  # any TensorDict-in, TensorDict-out value module
        def __init__(self, inner):
            super().__init__()
            self.inner, self.in_keys = inner, inner.in_keys

        def forward(self, td):
            return self.inner(td)

    td = _td()
    mask = td["collector", "mask"]
    torch.manual_seed(0)
    network = make_value_network(4, (8,))
    twin = copy.deepcopy(network)
    initial = next(network.parameters()).detach().clone()
    fast = ValueBaseline(network, lr=1e-2, epochs=3, minibatches=4)
    generic = ValueBaseline(Generic(twin), lr=1e-2, epochs=3, minibatches=4)
    _, target = fast.advantages(td, mask)
    losses = []
    for critic in (fast, generic):
        torch.manual_seed(1)
        losses.append(critic.fit(td, mask, target))
    assert torch.equal(losses[0], losses[1])
    for p, q in zip(network.parameters(), twin.parameters(), strict=True):
        assert torch.equal(p, q)
    assert not torch.equal(next(network.parameters()), initial)  # the fit moved them


def _popart_batch():
    """Trajectories whose value targets are in the hundreds (MuJoCo-sized returns)."""
    td = make_trajectories(mu=8, T=10, seed=5, reward_scale=4.0)
    reward = td["next", "reward"]
    td["next", "reward"] = reward * 50.0 + 100.0
    return td


def test_normalize_values_rescales_the_output_layer_without_changing_values():
    torch.manual_seed(0)
    critic = ValueBaseline(gamma=0.99, lr=1e-2, epochs=0, hidden=(16,), normalize_values=True)
    td = _popart_batch()
    mask = td["collector", "mask"]
    values_before, target = critic.advantages(td, mask, normalize=False)
    layer = critic_module._output_layer(critic.value_network)
    weight_before = layer.weight.detach().clone()
    critic.fit(td, mask, target)  # epochs=0: only the statistics move
    valid = target[mask]
    assert critic.loc == pytest.approx(float(valid.mean()), rel=1e-6)
    assert critic.scale == pytest.approx(float(valid.std()), rel=1e-6)
    assert critic.scale > 10  # the property was exercised: a large rescale
    assert not torch.allclose(layer.weight, weight_before)
    values_after, _ = critic.advantages(td, mask, normalize=False)
    torch.testing.assert_close(values_after, values_before, rtol=1e-4, atol=1e-3)


def test_normalize_values_fits_large_targets_where_the_raw_fit_lags():
    td = _popart_batch()
    mask = td["collector", "mask"]
    errors = {}
    for normalize in (False, True):
        torch.manual_seed(0)
        critic = ValueBaseline(
            gamma=0.99,
            lr=1e-2,
            epochs=10,
            minibatches=4,
            hidden=(16,),
            normalize_values=normalize,
        )
        _, target = critic.advantages(td, mask)
        critic.fit(td, mask, target)
        with torch.no_grad():
            value = critic._read_values(critic.value_network(td.copy()))
        errors[normalize] = float((value[mask] - target[mask]).pow(2).mean())
        # fit's value_loss is in the returns' units either way
        assert critic.fit(td, mask, target) == pytest.approx(errors[normalize], rel=0.5)
    # raw: 40 Adam steps barely move V toward targets near 700; standardised, the fit
    # reaches the targets' variance (what these random states cannot explain)
    variance = float(target[mask].var())
    assert errors[False] > 3 * variance
    assert errors[True] < 1.1 * variance


def test_normalize_values_state_round_trips_and_refuses_a_mismatch():
    torch.manual_seed(0)
    critic = ValueBaseline(gamma=0.99, epochs=2, hidden=(16,), normalize_values=True)
    td = _popart_batch()
    mask = td["collector", "mask"]
    _, target = critic.advantages(td, mask)
    critic.fit(td, mask, target)
    other = ValueBaseline(make_value_network(4, (16,)), normalize_values=True)
    other.load_state_dict(critic.state_dict())
    assert (other.loc, other.scale) == (critic.loc, critic.scale) != (0.0, 1.0)
    torch.testing.assert_close(other.advantages(td, mask)[0], critic.advantages(td, mask)[0])
    plain = ValueBaseline(make_value_network(4, (16,)))
    with pytest.raises(RuntimeError, match="normalize_values"):
        plain.load_state_dict(critic.state_dict())
    without_statistics = {k: v for k, v in critic.state_dict().items() if k != "value_statistics"}
    with pytest.raises(RuntimeError, match="normalize_values"):
        other.load_state_dict(without_statistics)


def test_normalize_values_needs_a_linear_output_layer():
    from tensordict.nn import TensorDictModule

    two_outputs = TensorDictModule(
        torch.nn.Linear(4, 2), in_keys=["observation"], out_keys=["state_value"]
    )
    with pytest.raises(ValueError, match="nn.Linear with one output"):
        ValueBaseline(two_outputs, normalize_values=True)
    ValueBaseline(two_outputs)  # without the option any network goes
    ValueBaseline(make_value_network(4, (16,)), normalize_values=True)


def _fit_with(direct, monkeypatch, *, hidden, dtype, normalize_values, max_states=None):
    """A fresh critic fitted on ``_td()`` with the hand-written gradients on or off;
    the critic, its returned loss and how many minibatches took the direct path."""
    monkeypatch.setattr(critic_module, "DIRECT_GRADIENTS", direct)
    calls = []
    step = critic_module.tanh_mlp_mse_step

    def counted(*args):
        calls.append(1)
        return step(*args)

    monkeypatch.setattr(critic_module, "tanh_mlp_mse_step", counted)
    td = _td().apply(lambda x: x.to(dtype) if x.is_floating_point() else x)
    mask = td["collector", "mask"]
    torch.manual_seed(0)
    network = make_value_network(4, hidden).to(dtype)
    critic = ValueBaseline(
        network,
        lr=1e-2,
        epochs=3,
        minibatches=4,
        max_states=max_states,
        normalize_values=normalize_values,
    )
    _, target = critic.advantages(td, mask)
    torch.manual_seed(1)
    loss = critic.fit(td, mask, target)
    return critic, loss, len(calls)


@pytest.mark.parametrize(
    "hidden, dtype, normalize_values, max_states",
    [
        ((8,), torch.float32, False, None),
        ((16, 16), torch.float64, False, None),
        ((16, 16), torch.float32, True, None),
        ((), torch.float64, False, 17),
    ],
)
def test_direct_gradients_are_autograds_bit_for_bit(
    hidden, dtype, normalize_values, max_states, monkeypatch
):
    """The hand-written minibatch gradients of the default tanh MLP leave the value
    network, Adam's moments and the returned loss exactly where autograd leaves them."""
    kwargs = dict(
        hidden=hidden, dtype=dtype, normalize_values=normalize_values, max_states=max_states
    )
    direct, direct_loss, direct_calls = _fit_with(True, monkeypatch, **kwargs)
    reference, reference_loss, reference_calls = _fit_with(False, monkeypatch, **kwargs)
    assert direct_calls == 12 and reference_calls == 0  # each path was the one taken
    assert torch.equal(direct_loss, reference_loss)
    for p, q in zip(
        direct.value_network.parameters(), reference.value_network.parameters(), strict=True
    ):
        assert p.dtype == dtype and torch.equal(p, q)
    moments, reference_moments = (c.optimizer.state_dict()["state"] for c in (direct, reference))
    for key, state in moments.items():
        for name in ("exp_avg", "exp_avg_sq"):
            assert torch.equal(state[name], reference_moments[key][name])


def test_networks_that_are_not_plain_tanh_mlps_keep_autograd(monkeypatch):
    """A ReLU network, a hooked one, or a bias-free layer: autograd fits them, and the
    hand-written path is never entered."""
    monkeypatch.setattr(critic_module, "tanh_mlp_mse_step", None)  # would fail if called
    relu = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 1))
    hooked = make_value_network(4, (8,)).module
    hooked.register_forward_hook(lambda *_: None)
    no_bias = torch.nn.Sequential(
        torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1, bias=False)
    )
    for module in (relu, hooked, no_bias):
        assert critic_module.tanh_mlp_layers(module) is None
    assert critic_module.tanh_mlp_layers(make_value_network(4, (8, 8)).module) is not None
    td = _td()
    mask = td["collector", "mask"]
    critic = ValueBaseline(
        TensorDictModule(relu, in_keys=["observation"], out_keys=["state_value"]), epochs=2
    )
    before = [p.detach().clone() for p in relu.parameters()]
    _, target = critic.advantages(td, mask)
    loss = critic.fit(td, mask, target)
    assert torch.isfinite(loss)
    assert any(not torch.equal(p, q) for p, q in zip(relu.parameters(), before, strict=True))
