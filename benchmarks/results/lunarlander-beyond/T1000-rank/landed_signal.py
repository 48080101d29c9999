"""Landed-state signal of LEM's per-step weights (eq. 26's R_hat) on a stalled checkpoint,
under return_transform shift and rank: the weight of "do nothing" minus that of a side-engine
push at landed states, against the spread of the weights at flying states."""
import sys, torch
from torchrl_em.training.checkpoint import load_checkpoint
from torchrl_em.experiments.evaluate import config_from_dict
from torchrl_em.training.algorithms import build_algorithm
from torchrl_em.envs.make import make_env
from torchrl_em.data.episodes import EpisodeRepository
from torchrl_em.objectives.lem import RETURN_TRANSFORMS, LEMLoss

ck = load_checkpoint(sys.argv[1])
config = config_from_dict(ck["config"])
env = make_env(config.env, num_envs=1, max_steps=config.max_steps)
alg = build_algorithm(config, env)
alg.policy.load_state_dict(ck["policy"]); alg.update.load_state_dict(ck["update"])
repo = EpisodeRepository(config.repository_capacity, config.max_steps); repo.load_state_dict(ck["repository"])
torch.manual_seed(0)
td = repo.sample(config.mu)
lem = alg.update
mask = td["collector", "mask"]
adv, _ = lem.critic.advantages(td, mask)
a = adv[mask]
obs = td["observation"][mask]
landed = (obs[:, 6] > 0.5) & (obs[:, 7] > 0.5)
action = td["action"][mask]
if action.dim() > 1: action = action.argmax(-1)
print(f"{int(mask.sum())} steps, {landed.float().mean():.2f} landed (both legs down)")
for name in ("shift", "rank"):
    r = RETURN_TRANSFORMS[name](a)
    lam = config.lem.lambda_init * float(r.max() - r.min())  # the search's first lambda
    for label, lmbda in (("lambda_init x spread", lam), ("floor (adapt_lambda)", lam * 1e-6)):
        w = LEMLoss.modified_rewards(r, lmbda)
        noop = w[landed & (action == 0)].mean(); side = w[landed & ((action == 1) | (action == 3))].mean()
        sd_fly = w[~landed].std()
        print(f"{name:5s} {label:22s} landed: w(noop) - w(side) = {float(noop - side):+.4f}; "
              f"sd of w when flying {float(sd_fly):.4f}; ratio {float((noop - side) / sd_fly):+.4f}")
