"""split_into_segments: padded [mu, T] trajectories cut into [n, L] segments."""

import pytest
import torch

from tests.conftest import make_trajectories
from torchrl_em.data.segments import split_into_segments

MASK = ("collector", "mask")


@pytest.mark.parametrize("length", [1, 3, 5, 7, 20])
def test_every_valid_step_lands_in_exactly_one_segment(length):
    td = make_trajectories(mu=9, T=7, seed=3)
    mask = td[MASK]
    segments, trajectory, start = split_into_segments(
        td, mask, length, keys=["observation", "action"], mask_key=MASK
    )
    seen = 0
    per_trajectory = -(-7 // length)  # ceil
    assert segments.batch_size == torch.Size([segments.shape[0], length])
    for k in range(segments.shape[0]):
        i, t0 = int(trajectory[k]), int(start[k])
        assert t0 % length == 0  # episodes are padded at the end: a segment starts valid
        valid = segments[MASK][k]
        for j in range(length):
            t = t0 + j
            if t < 7 and mask[i, t]:
                assert valid[j]
                assert torch.equal(segments["observation"][k, j], td["observation"][i, t])
                assert segments["action"][k, j] == td["action"][i, t]
                seen += 1
            else:
                assert not valid[j]
    assert seen == int(mask.sum()) >= 20  # exercised on every valid step
    # a segment per started block of `length` valid steps, none empty
    assert segments.shape[0] == int(((mask.sum(1) + length - 1) // length).sum())
    assert segments.shape[0] <= 9 * per_trajectory


def test_a_segment_as_long_as_the_trajectory_is_the_trajectory():
    td = make_trajectories(mu=5, T=6, seed=0)
    segments, trajectory, start = split_into_segments(
        td, td[MASK], 6, keys=["observation"], mask_key=MASK
    )
    assert trajectory.tolist() == list(range(5)) and start.tolist() == [0] * 5
    assert torch.equal(segments["observation"], td["observation"])
    assert torch.equal(segments[MASK], td[MASK])


def test_the_first_valid_step_is_found_when_a_segment_starts_padded():
    td = make_trajectories(mu=2, T=4, seed=0)
    mask = torch.tensor([[False, True, True, True], [True, True, False, False]])
    _, trajectory, start = split_into_segments(td, mask, 2, keys=["observation"], mask_key=MASK)
    assert trajectory.tolist() == [0, 0, 1] and start.tolist() == [1, 2, 0]


@pytest.mark.parametrize("length", [0, -3])
def test_bad_length_is_refused(length):
    td = make_trajectories()
    with pytest.raises(ValueError, match="segment length must be >= 1"):
        split_into_segments(td, td[MASK], length, keys=["observation"], mask_key=MASK)


def test_a_mask_of_the_wrong_shape_is_refused():
    td = make_trajectories(mu=3, T=4)
    with pytest.raises(ValueError, match="mask must be"):
        split_into_segments(td, td[MASK][:2], 2, keys=["observation"], mask_key=MASK)
