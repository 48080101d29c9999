"""The trajectory repository ``D`` of the paper (Algorithms 1-2, line 2).

TorchRL collectors cut trajectories at batch edges, and ``split_trajectories`` splits
each batch on its own, so a long episode arrives in pieces. The paper's algorithms need
*whole* episodes: :class:`EpisodeAssembler` (written here, TorchRL has no equivalent)
carries each environment's unfinished episode over to the next batch and emits only
complete ones, padded to ``T``; :class:`EpisodeRepository` stores them one item per
episode in a TorchRL :class:`~torchrl.data.ReplayBuffer`, FIFO by episode count.
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement

from torchrl_em.data.plain import td_from_plain, td_to_plain

#: Validity mask of padded trajectories, the key TorchRL's collectors and losses use.
MASK_KEY: NestedKey = ("collector", "mask")
DONE_KEY: NestedKey = ("next", "done")
REWARD_KEY: NestedKey = ("next", "reward")


class EpisodeAssembler:
    """Turns collector batches ``[n_envs, L]`` into complete episodes ``[E, T]``.

    Each call to :meth:`add` takes one batch (rows are environments, columns time, as a
    TorchRL ``Collector`` over a vector env yields them), prepends to each row what that
    environment left unfinished last time, and returns every episode that ended, padded
    to ``max_steps`` with ``MASK_KEY`` marking the real steps (padded values are zeros).
    Episodes come out ordered by the step at which they ended. No step is dropped or
    duplicated: every step is either in a returned episode or in :attr:`pending_steps`.

    Args:
        max_steps: ``T``, the longest episode the environment can produce (cap it with a
            time limit); a longer one raises ``ValueError``.
    """

    def __init__(self, max_steps: int):
        if max_steps <= 0:
            raise ValueError(f"max_steps (T) must be positive, got {max_steps}")
        self.max_steps = max_steps
        self._pending: list[TensorDictBase | None] = []

    @property
    def pending_steps(self) -> int:
        """Steps held back because their episode has not finished yet."""
        return sum(p.shape[0] for p in self._pending if p is not None)

    def reset(self) -> None:
        """Forget unfinished episodes (after the environments were reset)."""
        self._pending = []

    def state_dict(self) -> dict:
        """The unfinished episodes, as plain containers (``torch.load``-safe)."""
        return {"pending": [td_to_plain(p) for p in self._pending]}

    def load_state_dict(self, state: dict) -> None:
        self._pending = [td_from_plain(p) for p in state["pending"]]

    def add(self, batch: TensorDictBase) -> TensorDictBase | None:
        """Add one collector batch; return the episodes it completed (``None`` if none)."""
        if batch.batch_dims == 1:
            batch = batch.unsqueeze(0)
        batch = batch.reshape(-1, batch.shape[-1])  # [n_envs, L]
        # The collector's bookkeeping (trajectory ids, its own mask) is not episode data.
        batch = batch.exclude("collector")
        n_envs, length = batch.shape
        if not self._pending:
            self._pending = [None] * n_envs
        elif len(self._pending) != n_envs:
            raise ValueError(
                f"batch has {n_envs} environments, the assembler was fed {len(self._pending)}"
            )

        # One flat sequence: pending_0, row_0, pending_1, row_1, ...
        pieces, row_start = [], []
        offset = 0
        for env, pending in enumerate(self._pending):
            row_start.append(offset)
            if pending is not None:
                pieces.append(pending)
                offset += pending.shape[0]
            pieces.append(batch[env])
            offset += length
        row_start.append(offset)
        flat = torch.cat(pieces, 0) if len(pieces) > 1 else pieces[0]  # [S]
        done = flat.get(DONE_KEY).reshape(-1)  # [S]
        device = done.device  # index tensors live beside the data (CPU or CUDA)

        starts_row = torch.zeros_like(done)
        starts_row[torch.tensor(row_start[:-1], device=device)] = True
        is_start = starts_row.clone()
        is_start[1:] |= done[:-1]
        start_idx = is_start.nonzero().squeeze(-1)  # [n_segments]
        end_idx = torch.cat(
            [start_idx[1:], torch.tensor([flat.shape[0]], device=device)]
        )  # exclusive
        complete = done[end_idx - 1]
        lengths = end_idx - start_idx
        too_long = lengths > self.max_steps
        if too_long.any():
            raise ValueError(
                f"an episode of {int(lengths[too_long].max())} steps exceeds max_steps (T) = "
                f"{self.max_steps}; cap the environment with a time limit of T steps"
            )

        # What each environment leaves unfinished goes to the next batch.
        row_end = torch.tensor(row_start[1:], device=device)
        for env in range(n_envs):
            last = start_idx[(start_idx < row_end[env]).nonzero().max()]
            unfinished = not done[row_end[env] - 1]
            self._pending[env] = flat[int(last) : int(row_end[env])] if unfinished else None

        if not complete.any():
            return None
        start_idx, lengths = start_idx[complete], lengths[complete]
        # Order by the batch step at which each episode ended (rows hold a carried-over
        # prefix of varying length before the batch's own L steps).
        row_bounds = torch.tensor(row_start, device=device)
        row_of = torch.bucketize(start_idx, row_bounds[1:], right=True)
        batch_begin = row_bounds[1:] - length  # where each row's own steps begin
        end_step = start_idx + lengths - 1 - batch_begin[row_of]
        order = torch.argsort(end_step, stable=True)
        start_idx, lengths = start_idx[order], lengths[order]

        steps = torch.arange(self.max_steps, device=device)
        mask = steps < lengths[:, None]  # [E, T]
        index = torch.where(mask, start_idx[:, None] + steps, start_idx[:, None])
        episodes = flat[index]  # [E, T]
        episodes = episodes.apply(lambda x: _zero_where_not(x, mask))
        episodes.set(MASK_KEY, mask)
        return episodes


def _zero_where_not(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.reshape(mask.shape + (1,) * (x.dim() - mask.dim()))
    return torch.where(m, x, torch.zeros((), dtype=x.dtype, device=x.device))


class EpisodeRepository:
    """FIFO store of whole episodes, one ``ReplayBuffer`` item each, padded to ``[T]``.

    Args:
        capacity: number of episodes kept (the oldest is overwritten first).
        max_steps: ``T``.
        device: where the stored episodes live; ``"auto"`` (default) keeps them on the
            device of the first batch (CPU, or CUDA when the collector yields CUDA data).

    ``sample(mu)`` draws ``mu`` distinct episodes (fewer while the repository holds
    fewer), a fresh draw each call, as ``[mu, T_max]``: the time axis is cut after the
    last valid step of the longest episode drawn (:func:`trim_padding`). Every step cut
    is padding of every episode, and every update masks padding out, so the update is the
    same on a shorter batch; its passes over ``[mu, T]`` (GAE, the KL checks, the
    scatter of the policy's outputs) cost ``T_max / T`` of the full length.

    Args:
        trim (bool): cut the sampled batch to ``T_max`` (default ``True``); ``False``
            returns the full ``[mu, T]``. Can be changed on the instance.
    """

    def __init__(
        self,
        capacity: int,
        max_steps: int,
        *,
        device: torch.device | str = "auto",
        trim: bool = True,
    ):
        if capacity <= 0:
            raise ValueError(f"repository capacity must be positive, got {capacity}")
        self.capacity = capacity
        self.trim = trim
        self.assembler = EpisodeAssembler(max_steps)
        self._sampler = SamplerWithoutReplacement()
        self.buffer = ReplayBuffer(
            storage=LazyTensorStorage(capacity, device=device), sampler=self._sampler
        )

    def __len__(self) -> int:
        return len(self.buffer)

    @property
    def max_steps(self) -> int:
        return self.assembler.max_steps

    def state_dict(self) -> dict:
        """Stored episodes (in storage order), write cursor and unfinished episodes."""
        stored = td_to_plain(self.buffer[:]) if len(self) else None
        return {
            "capacity": self.capacity,
            "stored": stored,
            "writer": self.buffer._writer.state_dict(),
            "assembler": self.assembler.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(
                f"repository capacity {self.capacity} != checkpoint's {state['capacity']}"
            )
        self.buffer.empty()
        if state["stored"] is not None:
            self.buffer.extend(td_from_plain(state["stored"]))
        self.buffer._writer.load_state_dict(state["writer"])
        self.assembler.load_state_dict(state["assembler"])

    def extend(self, batch: TensorDictBase) -> TensorDictBase | None:
        """Add a collector batch; store and return the episodes it completed."""
        episodes = self.assembler.add(batch)
        if episodes is not None:
            self.buffer.extend(episodes)
        return episodes

    def sample(self, mu: int) -> TensorDict:
        """``mu`` episodes drawn without replacement, ``[min(mu, len(self)), T_max]``
        (``T_max`` the longest of them; ``T`` with ``trim=False``)."""
        if mu <= 0:
            raise ValueError(f"mu must be positive, got {mu}")
        if len(self) == 0:
            raise ValueError("the episode repository is empty: collect before sampling")
        # SamplerWithoutReplacement keeps one permutation across draws (epoch semantics);
        # the paper draws each repository sample afresh, so start a new permutation.
        self._sampler._empty()
        batch = self.buffer.sample(min(mu, len(self)))
        return trim_padding(batch) if self.trim else batch


def trim_padding(trajectories: TensorDictBase, mask_key: NestedKey = MASK_KEY) -> TensorDictBase:
    """``[mu, T]`` padded trajectories cut to ``[mu, T_max]``, ``T_max`` the index after
    the last valid step of any of them (``mask_key``); the same batch when nothing can be
    cut. The result is contiguous (a copy), so later passes run on dense tensors.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> mask = torch.tensor([[True, True, False, False], [True, False, False, False]])
    >>> td = TensorDict({("collector", "mask"): mask}, [2, 4])
    >>> trim_padding(td).shape
    torch.Size([2, 2])
    """
    if trajectories.batch_dims != 2:
        raise ValueError(
            f"trim_padding: expected a [mu, T] batch, got {tuple(trajectories.batch_size)}"
        )
    mask = trajectories.get(mask_key)
    if mask.dim() == 3:
        mask = mask.squeeze(-1)
    used = mask.any(0).nonzero()
    t_max = int(used.max()) + 1 if used.numel() else 1
    if t_max == mask.shape[-1]:
        return trajectories
    return trajectories[:, :t_max].contiguous()
