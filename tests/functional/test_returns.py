import pytest
import torch

from torchrl_em.functional import discounted_returns, undiscounted_returns


def test_discounted_returns_match_explicit_sum():
    reward = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    mask = torch.tensor([[True, True, True], [True, True, False]])
    expected = torch.tensor([1 + 0.9 * 2 + 0.81 * 3, 4 + 0.9 * 5])
    torch.testing.assert_close(discounted_returns(reward, mask, 0.9), expected)
    torch.testing.assert_close(discounted_returns(reward[..., None], mask, 0.9), expected)
    torch.testing.assert_close(undiscounted_returns(reward, mask), torch.tensor([6.0, 9.0]))


def test_padding_never_leaks_into_returns():
    reward = torch.tensor([[1.0, 100.0]])
    assert discounted_returns(reward, torch.tensor([[True, False]]), 0.99).item() == 1.0


@pytest.mark.parametrize("gamma", [0.0, -0.5, 1.5])
def test_bad_gamma_raises(gamma):
    with pytest.raises(ValueError, match="gamma"):
        discounted_returns(torch.ones(1, 2), torch.ones(1, 2, dtype=torch.bool), gamma)


def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match="does not match"):
        discounted_returns(torch.ones(2, 3), torch.ones(2, 4, dtype=torch.bool), 0.9)


@pytest.mark.parametrize("dtype", [torch.int64, torch.int32, torch.bool])
def test_integer_rewards_are_discounted_as_floats(dtype):
    """gamma 0.99 was truncated to 0 on int64 rewards (every later step dropped)."""
    reward = torch.tensor([[1, 1, 1], [1, 0, 1]]).to(dtype)
    mask = torch.ones(2, 3, dtype=torch.bool)
    got = discounted_returns(reward, mask, 0.99)
    assert got.dtype == torch.get_default_dtype()
    torch.testing.assert_close(got, torch.tensor([1 + 0.99 + 0.99**2, 1 + 0.99**2]))
    torch.testing.assert_close(
        discounted_returns(reward, mask, 0.5, dtype=torch.float64),
        torch.tensor([1.75, 1.25], dtype=torch.float64),
    )
    assert undiscounted_returns(reward, mask).tolist() == [3.0, 2.0]


def test_non_tensor_rewards_raise():
    with pytest.raises(TypeError, match="must be tensors"):
        discounted_returns([[1.0]], torch.ones(1, 1, dtype=torch.bool), 0.9)
