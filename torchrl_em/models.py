"""The paper's policy: ``pi_theta(a|s) = softmax(MLP(s))`` with tanh hidden layers (Table I),
its Gaussian counterpart for continuous actions (beyond the paper), and the Q-network of
the DQN baseline. :func:`make_actor` picks categorical or Gaussian from the env's action
spec."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import AddStateIndependentNormalScale, NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, QValueActor, TanhNormal

from torchrl_em.data.validate import check_actor_action_spec


def tanh_mlp(in_features: int, out_features: int, hidden: Sequence[int]) -> MLP:
    """The paper's network body: tanh hidden layers of widths ``hidden`` (Table I)."""
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden),
        activation_class=nn.Tanh,
    )


def _action_count(action_spec, needed_by: str) -> int:
    n_actions = getattr(getattr(action_spec, "space", None), "n", None)
    if n_actions is None:
        raise TypeError(
            f"the env's action spec is {type(action_spec).__name__}, not discrete. {needed_by}: "
            "discretize continuous actions first (torchrl_em.envs.JointActionDiscretizer), "
            "or use a Gaussian policy (make_gaussian_actor, or make_actor, which picks from "
            "the spec; LEM, CBEM, TRPO, REINFORCE and PPO all train one)."
        )
    return n_actions


class UniformMixture(nn.Module):
    """Logits ``z`` to the log-probabilities of ``(1 - eps) softmax(z) + eps / A``: the
    policy mixed with the uniform one, every action kept at probability ``>= eps / A``
    (beyond the paper). The output is normalised, so ``Categorical(logits=...)`` of it is
    the mixture and every KL and Fisher product of the algorithms applies unchanged.

    ``epsilon`` is a buffer, so it travels with the policy's weights (to collectors in
    other processes, into checkpoints); :meth:`lift` sets it to 0, after which the output
    is ``log_softmax(z)``, the plain policy.
    """

    def __init__(self, epsilon: float, n_actions: int):
        super().__init__()
        if not 0.0 < epsilon < 1.0:
            raise ValueError(f"action_epsilon must be in (0, 1), got {epsilon}")
        self.n_actions = int(n_actions)
        self.register_buffer("epsilon", torch.tensor(float(epsilon), dtype=torch.float64))

    def lift(self) -> None:
        """Remove the floor: from now on the plain policy ``softmax(z)``."""
        self.epsilon.zero_()

    def forward(self, logits: torch.Tensor) -> torch.Tensor:
        log_probs = logits.log_softmax(-1)
        epsilon = float(self.epsilon)
        if epsilon <= 0.0:
            return log_probs
        mixed = math.log1p(-epsilon) + log_probs
        return torch.logaddexp(mixed, mixed.new_tensor(math.log(epsilon / self.n_actions)))

    def extra_repr(self) -> str:
        return f"epsilon={float(self.epsilon)}, n_actions={self.n_actions}"


def uniform_mixture_epsilon(module: nn.Module) -> float:
    """The ``epsilon`` of the first :class:`UniformMixture` inside ``module`` (0 if none)."""
    for sub in module.modules():
        if isinstance(sub, UniformMixture):
            return float(sub.epsilon)
    return 0.0


def lift_uniform_mixture(module: nn.Module) -> bool:
    """:meth:`UniformMixture.lift` on every mixture inside ``module``; whether any was
    still on (``action_epsilon_until``)."""
    lifted = False
    for sub in module.modules():
        if isinstance(sub, UniformMixture) and bool(sub.epsilon > 0):
            sub.lift()
            lifted = True
    return lifted


def make_categorical_actor(
    env: EnvBase,
    hidden: Sequence[int] = (32, 32),
    *,
    observation_key="observation",
    action_epsilon: float = 0.0,
) -> ProbabilisticActor:
    """A ``ProbabilisticActor`` over a categorical distribution for a discrete-action env.

    Writes ``"logits"``, ``"action"`` and the log-prob key (``actor.log_prob_keys``).
    ``action_epsilon > 0`` mixes the policy with the uniform one (:class:`UniformMixture`,
    beyond the paper).
    """
    action_spec = env.action_spec
    n_actions = _action_count(action_spec, "A categorical policy needs discrete actions")
    net = tanh_mlp(env.observation_spec[observation_key].shape[-1], n_actions, hidden)
    if action_epsilon:
        net = nn.Sequential(net, UniformMixture(action_epsilon, n_actions))
    module = TensorDictModule(net, in_keys=[observation_key], out_keys=["logits"])
    actor = ProbabilisticActor(
        module,
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        spec=action_spec,
    )
    check_actor_action_spec(actor, action_spec)  # a one-hot spec would misread its actions
    return actor


def _is_discrete(action_spec) -> bool:
    return getattr(getattr(action_spec, "space", None), "n", None) is not None


def make_gaussian_actor(
    env: EnvBase,
    hidden: Sequence[int] = (32, 32),
    *,
    distribution: str = "normal",
    log_std: str = "state_independent",
    init_log_std: float = 0.0,
    observation_key="observation",
) -> ProbabilisticActor:
    """A ``ProbabilisticActor`` over a diagonal Gaussian for a continuous-action env.

    ``pi_theta(a|s) = N(a; mu_theta(s), diag(sigma^2))``, ``mu_theta`` a tanh MLP with the
    paper's hidden layers. Writes ``"loc"``, ``"scale"``, ``"action"`` and the log-prob key
    (``actor.log_prob_keys``); ``log_prob`` sums over the action dimensions.

    Keyword Args:
        distribution (str): ``"normal"`` (default; for LEM, CBEM and TRPO): an unbounded
            ``IndependentNormal`` whose samples the env clips to its bounds (gymnasium's
            Pendulum, LunarLanderContinuous, BipedalWalker and MuJoCo tasks all clip), as
            rllab and DBQPG do; the clip is part of the dynamics, so the log-probs of the
            unclipped samples are the right scores. ``"tanh_normal"``: TorchRL's
            ``TanhNormal`` squashed onto the action bounds (PPO's usual choice); its state
            KL is the pre-tanh Normal's, exactly (see
            :func:`torchrl_em.functional.policy.gaussian_parameters`).
        log_std (str): ``"state_independent"`` (default; the rllab / DBQPG
            parameterisation): one learned ``log sigma_k`` per action dimension,
            ``sigma = exp(log sigma)`` (TensorDict's ``AddStateIndependentNormalScale``);
            ``"state_dependent"``: the MLP outputs ``2A`` values, split by
            ``NormalParamExtractor`` (``sigma = biased_softplus(.)``, 1 at output 0).
        init_log_std (float): initial ``log sigma`` of the state-independent scale (0.0:
            ``sigma = 1``, which covers Pendulum's ``[-2, 2]`` and ``[-1, 1]`` elsewhere).
    """
    action_spec = env.action_spec
    if _is_discrete(action_spec):
        raise TypeError(
            f"the env's action spec is {type(action_spec).__name__} (discrete): use "
            "make_categorical_actor (or make_actor, which picks from the spec)"
        )
    if distribution not in ("normal", "tanh_normal"):
        raise ValueError(f"distribution must be 'normal' or 'tanh_normal', got {distribution!r}")
    if log_std not in ("state_independent", "state_dependent"):
        raise ValueError(
            f"log_std must be 'state_independent' or 'state_dependent', got {log_std!r}"
        )
    n_actions = action_spec.shape[-1]
    n_obs = env.observation_spec[observation_key].shape[-1]
    if log_std == "state_independent":
        net = nn.Sequential(
            tanh_mlp(n_obs, n_actions, hidden),
            AddStateIndependentNormalScale(n_actions, scale_mapping="exp", init_value=init_log_std),
        )
    else:
        net = nn.Sequential(tanh_mlp(n_obs, 2 * n_actions, hidden), NormalParamExtractor())
    module = TensorDictModule(net, in_keys=[observation_key], out_keys=["loc", "scale"])
    if distribution == "normal":
        distribution_class, distribution_kwargs = IndependentNormal, {}
    else:
        low, high = action_bounds(action_spec, needed_by="distribution='tanh_normal'")
        distribution_class = TanhNormal
        distribution_kwargs = {"low": low, "high": high}
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        distribution_class=distribution_class,
        distribution_kwargs=distribution_kwargs,
        return_log_prob=True,
        spec=action_spec,
    )


#: Action bounds at or beyond this size count as none (``TanhNormal`` would overflow).
_HUGE = 1e30


def action_bounds(action_spec, *, needed_by: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The finite ``(low, high)`` of a bounded continuous action spec, one value per action
    dimension; ``ValueError`` for an unbounded one (``TanhNormal`` would squash onto
    ``+-inf``, or the dtype's extremes of TorchRL's ``Unbounded``, and sample infinite
    actions).

    Examples:
        >>> from torchrl.data import Bounded, Unbounded
        >>> from torchrl_em.models import action_bounds
        >>> action_bounds(Bounded(low=-2.0, high=2.0, shape=(1,)), needed_by="x")
        (tensor([-2.]), tensor([2.]))
        >>> action_bounds(Unbounded(shape=(1,)), needed_by="x")
        Traceback (most recent call last):
        ...
        ValueError: x squashes actions onto the action bounds, but the env's action spec (Unbounded...
    """
    space = getattr(action_spec, "space", None)
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is not None and high is not None:
        low = low[(0,) * (low.dim() - 1)]
        high = high[(0,) * (high.dim() - 1)]
        # TorchRL's Unbounded specs give the dtype's extremes: as good as infinite here
        if (low.abs() < _HUGE).all() and (high.abs() < _HUGE).all():
            return low, high
    raise ValueError(
        f"{needed_by} squashes actions onto the action bounds, but the env's action spec "
        f"({type(action_spec).__name__}) is unbounded: its samples would be +-inf. Use "
        "distribution='normal', or give the env finite bounds (a Bounded action spec)"
    )


def make_actor(
    env: EnvBase,
    hidden: Sequence[int] = (32, 32),
    *,
    observation_key="observation",
    action_epsilon: float = 0.0,
    **gaussian,
) -> ProbabilisticActor:
    """The policy for ``env``'s action spec: :func:`make_categorical_actor` for discrete
    actions (the paper; ``action_epsilon`` its uniform mixture), :func:`make_gaussian_actor`
    (with ``gaussian`` keyword arguments) for continuous ones."""
    if _is_discrete(env.action_spec):
        return make_categorical_actor(
            env, hidden, observation_key=observation_key, action_epsilon=action_epsilon
        )
    if action_epsilon:
        raise ValueError(
            "action_epsilon mixes a categorical policy with the uniform one; the env's "
            "actions are continuous (use it with discrete actions, or leave it at 0)"
        )
    return make_gaussian_actor(env, hidden, observation_key=observation_key, **gaussian)


def make_qvalue_actor(
    env: EnvBase, hidden: Sequence[int] = (32, 32), *, observation_key="observation"
) -> QValueActor:
    """A greedy ``QValueActor``: a tanh MLP ``Q(s, .)`` and ``action = argmax_a Q(s, a)``.

    Writes ``"action_value"`` (``[..., n]``), ``"chosen_action_value"`` (``[..., 1]``) and
    ``"action"`` (an int64 index, like :func:`make_categorical_actor`'s). The DQN baseline
    wraps it with epsilon-greedy exploration for collection.
    """
    action_spec = env.action_spec_unbatched
    n_actions = _action_count(action_spec, "A Q-network needs a finite action set")
    net = tanh_mlp(env.observation_spec[observation_key].shape[-1], n_actions, hidden)
    return QValueActor(net, in_keys=[observation_key], spec=action_spec)


def make_state_value_network(
    env: EnvBase, hidden: Sequence[int] = (32, 32), *, observation_key="observation"
) -> TensorDictModule:
    """A tanh MLP critic ``V(s)`` writing ``"state_value"`` (``[..., 1]``), for the
    REINFORCE baseline and PPO."""
    net = tanh_mlp(env.observation_spec[observation_key].shape[-1], 1, hidden)
    return TensorDictModule(net, in_keys=[observation_key], out_keys=["state_value"])
