"""LEM update cost: one forward for every lambda try (``shared_gradient=True``) against the
loss forward/backward per try (the old path), side by side on the same batches.

A synthetic batch of Table I's LunarLander size (mu = 160 padded trajectories, 8
observations, 4 actions, 150x150 tanh policy) with lengths drawn in [T/4, T]; the
learning rate is set so that several lambda tries run per update (the search is what the
shared pass makes cheap). Prints milliseconds per update, tries per update, and checks
that both paths end at the same parameters.

    python benchmarks/bench_lem_update.py --T 200 --updates 10
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import MLP, ProbabilisticActor

from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import LEM


def make_batch(mu: int, T: int, obs_dim: int, n_actions: int, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    lengths = torch.randint(T // 4, T + 1, (mu,), generator=g)
    mask = torch.arange(T)[None] < lengths[:, None]
    reward = torch.randn(mu, T, 1, generator=g) * mask[..., None]
    return TensorDict(
        {
            "observation": torch.randn(mu, T, obs_dim, generator=g) * mask[..., None],
            "action": torch.randint(n_actions, (mu, T), generator=g) * mask,
            ("collector", "mask"): mask,
            ("next", "reward"): reward,
        },
        batch_size=[mu, T],
    )


def make_actor(obs_dim: int, n_actions: int, hidden: tuple[int, ...]) -> ProbabilisticActor:
    net = MLP(
        in_features=obs_dim,
        out_features=n_actions,
        num_cells=list(hidden),
        activation_class=torch.nn.Tanh,
    )
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["logits"])
    return ProbabilisticActor(
        module, in_keys=["logits"], distribution_class=torch.distributions.Categorical
    )


def run(actor, batches, shared: bool, lr: float, delta: float):
    loss = LEMLoss(actor, return_transform="shift")
    lem = LEM(loss, torch.optim.Adam(loss.parameters(), lr=lr), delta=delta, shared_gradient=shared)
    seconds, tries = [], []
    for td in batches:
        start = time.perf_counter()
        out = lem.step(td)
        seconds.append(time.perf_counter() - start)
        tries.append(int(out["tries"]))
    return seconds, tries


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--mu", type=int, default=160)
    parser.add_argument("--T", type=int, default=200)
    parser.add_argument("--updates", type=int, default=10)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--delta", type=float, default=1e-3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    actor = make_actor(8, 4, (150, 150))
    batches = [make_batch(args.mu, args.T, 8, 4, seed) for seed in range(args.updates)]
    results = {}
    for shared in (False, True):
        clone = copy.deepcopy(actor)
        results[shared] = run(clone, batches, shared, args.lr, args.delta), clone
    (s_old, t_old), actor_old = results[False]
    (s_new, t_new), actor_new = results[True]
    diff = max(
        (p - q).abs().max().item()
        for p, q in zip(actor_old.parameters(), actor_new.parameters(), strict=True)
    )
    print(f"LEM update, mu={args.mu}, T={args.T}, 150x150, Adam lr={args.lr}, delta={args.delta}")
    print("| path | ms per update (median) | tries per update (mean) |")
    print("|---|---|---|")
    print(
        f"| loss per try (old) | {1e3 * statistics.median(s_old):.0f} | {statistics.mean(t_old):.2f} |"
    )
    print(
        f"| one forward for every lambda (new) | {1e3 * statistics.median(s_new):.0f} | {statistics.mean(t_new):.2f} |"
    )
    print(
        f"speed-up {statistics.median(s_old) / statistics.median(s_new):.2f}x; "
        f"largest parameter difference after {args.updates} updates: {diff:.2e}"
    )


if __name__ == "__main__":
    main()
