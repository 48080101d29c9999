"""LEMLoss(return_transform="rank") (beyond the paper): each sample's rank in the batch."""

import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em.objectives import LEMLoss
from torchrl_em.objectives.lem import scaled_ranks


def test_scaled_ranks_order_the_values_from_0_to_1_and_share_ties():
    torch.testing.assert_close(
        scaled_ranks(torch.tensor([3.0, 1.0, 2.0, 2.0, 5.0])),
        torch.tensor([0.75, 0.0, 0.375, 0.375, 1.0]),
    )
    torch.testing.assert_close(scaled_ranks(torch.ones(4)), torch.full((4,), 0.5))
    torch.testing.assert_close(scaled_ranks(torch.tensor([7.0])), torch.zeros(1))
    g = torch.Generator().manual_seed(0)
    checked = 0
    for _ in range(20):  # against a direct count: rank = #smaller + (#equal - 1) / 2
        values = torch.randint(0, 6, (30,), generator=g).double()
        ranks = scaled_ranks(values)
        smaller = (values[None, :] < values[:, None]).sum(1)
        equal = (values[None, :] == values[:, None]).sum(1)
        torch.testing.assert_close(ranks, ((smaller + (equal - 1) / 2) / 29).double())
        checked += int((equal > 1).sum())
    assert checked >= 100  # ties were exercised


def test_rank_transform_feeds_the_loss_ranks_of_the_advantages():
    torch.manual_seed(0)
    td = make_trajectories(mu=8, T=10, seed=4)
    mask = td["collector", "mask"]
    advantage = torch.randn(mask.shape) * 5.0 * mask
    td["advantage"] = advantage.unsqueeze(-1)
    loss = LEMLoss(make_actor(), credit="advantage", return_transform="rank")
    returns = loss.transformed_returns(td)
    raw = advantage[mask]
    assert returns.min() == 0 and returns.max() == 1
    # the same order as the advantages, and scale-free: a monotone map of them gives the same
    torch.testing.assert_close(torch.argsort(returns), torch.argsort(raw))
    td["advantage"] = (torch.sinh(advantage) * 100.0).unsqueeze(-1)
    torch.testing.assert_close(loss.transformed_returns(td), returns)
    out = loss(td, lmbda=0.5)
    assert torch.isfinite(out["loss_lem"])
