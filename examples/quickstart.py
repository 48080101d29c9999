import torch
from torchrl.collectors import Collector

from torchrl_em.data import EpisodeRepository
from torchrl_em.envs import make_env
from torchrl_em.models import make_categorical_actor
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import LEM

torch.set_num_threads(1)  # small networks: one thread is fastest
torch.manual_seed(0)
env = make_env("cartpole", num_envs=8, seed=0)  # CartPole-v0, episodes capped at T = 200
actor = make_categorical_actor(env, hidden=(32, 32))  # softmax(MLP(s)), a ProbabilisticActor
collector = Collector(env, actor, frames_per_batch=800, total_frames=24_000,
                      auto_register_policy_transforms=False)
repository = EpisodeRepository(capacity=20, max_steps=200)  # whole episodes only, FIFO
loss = LEMLoss(actor, gamma=0.99)  # eq. 24-25: a TorchRL LossModule
lem = LEM(loss, torch.optim.Adam(loss.parameters(), lr=1e-2), delta=1e-2)  # Algorithm 2
for i, batch in enumerate(collector):
    episodes = repository.extend(batch)  # the whole episodes this batch completed
    lem.step(repository.sample(20))  # lambda search: mean state KL <= delta
    if episodes is not None:  # CartPole pays 1 per step: a return is an episode's length
        returns = episodes["collector", "mask"].sum(-1).float()
        print(f"batch {i:2d}  mean return {returns.mean():.1f}")
