"""The keys of CBEM, TRPO and ValueBaseline (``_AcceptedKeys`` / ``set_keys`` /
``tensor_keys``, as TorchRL's losses): every documented key is read where the class reads
it. For each key, a batch that keeps the entry under another name fails with an error
naming the key and ``set_keys`` (or, for the optional ``terminated``, gives another
result), and after ``set_keys`` gives exactly the result of the default batch."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor

from tests.conftest import make_trajectories
from torchrl_em.optimizers import CBEM, TRPO, ValueBaseline, make_value_network

MASK = ("collector", "mask")
#: key name -> (default entry, where the renamed batch keeps it)
RENAMES = {
    "action": ("action", ("agent", "action")),
    "mask": (MASK, "valid"),
    "reward": (("next", "reward"), ("next", "r")),
    "done": (("next", "done"), ("next", "finished")),
    "terminated": (("next", "terminated"), ("next", "ended")),
    "observation": ("observation", "state"),
}


def _actor(in_key="observation", plain_logits=None):
    """A categorical actor; ``plain_logits``: a plain ``TensorDictModule`` writing its
    logits there instead of a ``ProbabilisticActor``."""
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 3))
    if plain_logits is not None:
        return TensorDictModule(net, in_keys=[in_key], out_keys=[plain_logits])
    module = TensorDictModule(net, in_keys=[in_key], out_keys=["logits"])
    return ProbabilisticActor(
        module,
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
    )


def _batch(padded: bool = True) -> TensorDict:
    """Padded trajectories, half of them ending on a time limit; ``padded=False``: every
    step valid (the policy is then evaluated on the same ``[mu, T]`` states whatever the
    mask key: :func:`~torchrl_em.functional.policy.policy_distribution` packs the valid
    states of a padded batch only under the default key, the same values up to rounding,
    which CG amplifies)."""
    td = make_trajectories(mu=8, T=10, seed=3, reward_scale=4.0)
    if not padded:
        td[MASK] = torch.ones_like(td[MASK])
        td["next", "done"][:, -1] = True
    td["next", "terminated"] = td["next", "done"].clone()
    td["next", "terminated"][::2] = False  # half the episodes end on a time limit
    return td


def _renamed(td: TensorDict, *names: str) -> TensorDict:
    td = td.clone()
    for name in names:
        old, new = RENAMES[name]
        td.rename_key_(old, new)
        if name == "observation":
            td.rename_key_(("next", old), ("next", new))
    assert all(td.get(RENAMES[n][0], None) is None for n in names)
    return td


def _outputs(diagnostics: TensorDict, *modules) -> dict:
    out = {k: v for k, v in diagnostics.items() if not k.endswith("_seconds")}
    for i, module in enumerate(modules):
        for j, p in enumerate(module.parameters()):
            out[f"params{i}.{j}"] = p.detach().clone()
    return out


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, equal_nan=True, msg=key)


def _cbem(td, in_key="observation", plain_logits=None, **keys):
    actor = _actor(in_key, plain_logits)
    cbem = CBEM(
        actor, delta=1e-3, max_reuse=2, kernel="fisher+initial_state", hyperparameters="fitted"
    )
    assert cbem.set_keys(**keys) is cbem
    out = cbem.step(td)
    assert out["applied"]  # the update ran through every read of the keys
    return _outputs(out, actor)


def _trpo(td, in_key="observation", value_key=None, plain_logits=None, **keys):
    actor = _actor(in_key, plain_logits)
    value_network = None
    if value_key is not None:
        torch.manual_seed(1)
        value_network = make_value_network(4, (8,), value_key=value_key)
    trpo = TRPO(actor, value_network, delta=1e-2, value_hidden=(8,), value_epochs=2)
    assert trpo.set_keys(**keys) is trpo
    torch.manual_seed(1)  # the value network built on the first step, and its fit
    out = trpo.step(td)
    assert out["applied"]
    return _outputs(out, actor, trpo.value_network)


def _critic(td, in_key="observation", value_key=None, **keys):
    network = None
    torch.manual_seed(1)
    if value_key is not None:
        network = make_value_network(4, (8,), observation_key=in_key, value_key=value_key)
    critic = ValueBaseline(network, gamma=0.9, gae_lambda=0.8, hidden=(8,), epochs=2)
    assert critic.set_keys(**keys) is critic
    torch.manual_seed(1)
    mask = td.get(MASK, None)
    mask = td.get(RENAMES["mask"][1]) if mask is None else mask
    advantage, target = critic.advantages(td, mask)
    loss = critic.fit(td, mask, target)
    return _outputs(TensorDict(advantage=advantage, target=target, loss=loss), critic.value_network)


RUNS = {"CBEM": _cbem, "TRPO": _trpo, "ValueBaseline": _critic}
CASES = [
    ("CBEM", ["action", "mask", "reward", "observation"]),
    ("TRPO", ["action", "mask", "reward", "done", "terminated", "observation"]),
    ("ValueBaseline", ["reward", "done", "terminated", "observation"]),
]


def test_documented_defaults():
    """Each class's keys and defaults, and each is named in its docstring."""
    expected = {
        CBEM: dict(
            action="action",
            mask=MASK,
            reward=("next", "reward"),
            observation="observation",
            logits="logits",
        ),
        TRPO: dict(
            action="action",
            mask=MASK,
            reward=("next", "reward"),
            done=("next", "done"),
            terminated=("next", "terminated"),
            observation="observation",
            value="state_value",
            logits="logits",
        ),
        ValueBaseline: dict(
            observation="observation",
            reward=("next", "reward"),
            done=("next", "done"),
            terminated=("next", "terminated"),
            value="state_value",
        ),
    }
    instances = {CBEM: CBEM(_actor()), TRPO: TRPO(_actor()), ValueBaseline: ValueBaseline()}
    for cls, defaults in expected.items():
        assert dataclasses.asdict(instances[cls].tensor_keys) == defaults
        assert cls.default_keys is cls._AcceptedKeys
        doc = " ".join(cls.__doc__.split())
        for name, key in defaults.items():
            shown = repr(key).replace("'", '"')  # ("next", "reward")
            assert f"- {name} (NestedKey):" in doc, (cls, name)
            entry = doc.split(f"- {name} (NestedKey):")[1]
            assert entry.split("Default ``")[1].startswith(f"{shown}``"), (cls, name)


@pytest.mark.parametrize("cls", [CBEM, TRPO, ValueBaseline])
def test_unknown_key_raises(cls):
    consumer = cls(_actor()) if cls is not ValueBaseline else cls()
    with pytest.raises(ValueError, match=f"{cls.__name__}.set_keys: unknown key name 'actions'"):
        consumer.set_keys(actions="a")
    with pytest.raises(ValueError, match="unknown key name 'action_key'"):
        consumer.set_keys(action_key="a")  # the old constructor name is no key name


@pytest.mark.parametrize("cls", [CBEM, TRPO])
def test_the_key_arguments_of_the_constructor_are_gone(cls):
    with pytest.raises(TypeError, match="action_key"):
        cls(_actor(), action_key="a")


@pytest.mark.parametrize(
    "who,name", [(who, name) for who, names in CASES for name in names], ids=str
)
def test_a_renamed_entry_fails_clearly_before_set_keys_and_matches_after(who, name):
    run = RUNS[who]
    in_key = RENAMES["observation"][1] if name == "observation" else "observation"
    padded = name != "mask"
    reference = run(_batch(padded))
    renamed = _renamed(_batch(padded), name)
    if name == "terminated":  # optional: without it every episode end counts as terminal
        before = run(renamed, in_key)
        assert any(not torch.equal(before[k], reference[k]) for k in reference)
    else:
        default = RENAMES[name][0]
        with pytest.raises(ValueError, match=rf"{name} .*{default!r}.*set_keys\({name}=\.\.\.\)"):
            run(renamed, in_key)
    _assert_same(run(renamed, in_key, **{name: RENAMES[name][1]}), reference)


@pytest.mark.parametrize("who", ["TRPO", "ValueBaseline"])
def test_the_value_key_is_where_the_value_network_writes(who):
    run = RUNS[who]
    reference = run(_batch(), value_key="state_value")
    with pytest.raises(ValueError, match=r"wrote no 'state_value' entry.*set_keys\(value=\.\.\.\)"):
        run(_batch(), value_key="v")
    _assert_same(run(_batch(), value_key="v", value="v"), reference)


@pytest.mark.parametrize("who", ["CBEM", "TRPO"])
def test_the_logits_key_is_where_a_plain_actor_writes(who):
    run = RUNS[who]
    reference = run(_batch(), plain_logits="logits")
    with pytest.raises((KeyError, ValueError), match="logits"):  # no logits entry
        run(_batch(), plain_logits="scores")
    _assert_same(run(_batch(), plain_logits="scores", logits="scores"), reference)


def test_every_key_renamed_at_once():
    """A batch with every entry elsewhere (TRPO reads them all)."""
    reference = _trpo(_batch(padded=False))
    names = ["action", "mask", "reward", "done", "terminated", "observation"]
    keys = {name: RENAMES[name][1] for name in names}
    _assert_same(_trpo(_renamed(_batch(padded=False), *names), "state", **keys), reference)


def test_cbem_renames_its_critic_keys_too():
    """``credit="gae"``: CBEM.set_keys renames the critic's reward and observation."""

    def run(td, in_key="observation", **keys):
        actor = _actor(in_key)
        torch.manual_seed(1)
        critic = ValueBaseline(gamma=0.9, hidden=(8,), epochs=2)
        cbem = CBEM(actor, delta=1e-3, credit="gae", critic=critic, segment_length=4)
        cbem.set_keys(**keys)
        assert dataclasses.asdict(critic.tensor_keys).items() >= keys.items()
        torch.manual_seed(1)
        out = cbem.step(td)
        assert out["applied"] and out["segments"] > td.shape[0]
        return _outputs(out, actor, critic.value_network)

    reference = run(_batch())
    keys = {"reward": ("next", "r"), "observation": "state"}
    _assert_same(run(_renamed(_batch(), "reward", "observation"), "state", **keys), reference)
