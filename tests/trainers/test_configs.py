"""Hydra configs of the trainers: each instantiates (through examples/hydra's YAML, composed
with TorchRL's collector and logger configs) to a trainer that trains, and bad fields fail
with a clear error."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

pytest.importorskip(
    "hydra", reason='the Hydra configs need the extra: pip install "torchrl-em[hydra]"'
)

from hydra import compose, initialize_config_dir  # noqa: E402
from hydra.errors import ConfigCompositionException  # noqa: E402
from hydra.utils import instantiate  # noqa: E402

from torchrl_em.trainers import CBEMTrainer, LEMTrainer, TRPOTrainer  # noqa: E402
from torchrl_em.trainers.configs import (  # noqa: E402
    CBEMTrainerConfig,
    EMEnvConfig,
    LEMTrainerConfig,
    TRPOTrainerConfig,
)

CONFIG_DIR = Path(__file__).resolve().parents[2] / "examples" / "hydra" / "config"


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def config(*overrides: str, log_dir: Path):
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(
            config_name="config",
            overrides=[
                "logger.exp_name=test",  # the YAML names runs by ${hydra:...} choices
                f"logger.log_dir={log_dir}",
                "trainer.progress_bar=false",
                *overrides,
            ],
        )


@pytest.mark.parametrize(
    "name, cls",
    [("lem", LEMTrainer), ("cbem", CBEMTrainer), ("trpo", TRPOTrainer)],
)
def test_each_config_instantiates_to_a_trainer_that_trains(name, cls, tmp_path):
    cfg = config(f"trainer={name}", "trainer.total_frames=2400", log_dir=tmp_path)
    trainer = instantiate(cfg.trainer)
    assert type(trainer) is cls
    assert trainer.collector.policy is trainer.policy  # the collector runs what is trained
    before = [p.detach().clone() for p in trainer.policy.parameters()]
    trainer.train()
    assert trainer.collected_frames == 2400 and len(trainer.returns) == 3
    assert trainer._optim_count == 3
    moved = any(
        not torch.equal(a, p) for a, p in zip(before, trainer.policy.parameters(), strict=True)
    )
    assert moved  # the updates changed the very policy the collector runs
    logged = {p.stem for p in (tmp_path / "test" / "scalars").glob("*.csv")}
    assert {"mean_return", "kl"} <= logged  # through TorchRL's CSVLogger config


def test_trpo_rank_transform_through_the_config(tmp_path):
    cfg = config("trainer=trpo", "trainer.return_transform=rank", log_dir=tmp_path)
    assert instantiate(cfg.trainer).update.return_transform == "rank"


def test_lunarlander_env_and_the_collector_run_the_trainers_policy(tmp_path):
    cfg = config(
        "trainer=cbem", "env=lunarlander-t200", "trainer.total_frames=800", log_dir=tmp_path
    )
    assert cfg.env.name == "lunarlander-t200" and cfg.trainer.max_steps is None
    trainer = instantiate(cfg.trainer)
    assert trainer.policy.module[0].module[0].in_features == 8  # LunarLander's 8 observations
    trainer.train()
    assert trainer.collected_frames == 800


def test_cbem_segments_valued_by_gae_through_the_config(tmp_path):
    """Beyond the paper: ``trainer.credit=gae`` gives CBEM a critic fitted as it trains."""
    cfg = config(
        "trainer=cbem",
        "trainer.credit=gae",
        "trainer.segment_length=20",
        "trainer.return_transform=rank",
        "trainer.value_hidden=[16]",
        "trainer.gram_precision=float32",
        "trainer.total_frames=1600",
        log_dir=tmp_path,
    )
    trainer = instantiate(cfg.trainer)
    update = trainer.update
    assert update.credit == "gae" and update.segment_length == 20
    assert update.return_transform == "rank" and update.critic.hidden == (16,)
    assert update.gram_precision == "float32"
    trainer.train()
    default = instantiate(
        config(
            "trainer=cbem", "trainer.credit=gae", "trainer.total_frames=800", log_dir=tmp_path
        ).trainer
    )
    default.collector.shutdown()
    assert default.update.critic.hidden == tuple(cfg.trainer.hidden)  # None: the policy's
    assert update.critic.value_network is not None  # built and fitted on the first batch
    assert set(update.state_dict()) == {"value_network", "value_optimizer"}


def test_lem_return_transform_is_the_schemas_unless_set(tmp_path):
    """The Hydra field has the schema's default (none, Table I's CartPole); LunarLander's
    negative returns need ``shift`` (eq. 23's target is undefined below -lambda/e^2)."""
    from torchrl_em.objectives.lem import RETURN_TRANSFORMS

    cartpole = instantiate(config("trainer.total_frames=800", log_dir=tmp_path).trainer)
    lunar = instantiate(
        config(
            "env=lunarlander-t200",
            "trainer.return_transform=shift",
            "trainer.total_frames=800",
            log_dir=tmp_path,
        ).trainer
    )
    for trainer in (lunar, cartpole):
        trainer.collector.shutdown()
    assert lunar.update.loss_module.return_transform is RETURN_TRANSFORMS["shift"]
    assert cartpole.update.loss_module.return_transform is None


def test_an_unknown_field_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigCompositionException, match="lr_typo"):
        config("trainer.lr_typo=1", log_dir=tmp_path)


def test_a_wrong_type_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigCompositionException, match="mu"):
        config("trainer.mu=many", log_dir=tmp_path)


def test_a_bad_value_is_a_clear_error(tmp_path):
    cfg = config("trainer.mu=1", log_dir=tmp_path)
    with pytest.raises(Exception, match="mu must be >= 2"):
        instantiate(cfg.trainer)


def test_an_unknown_env_name_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown env 'pong'"):
        EMEnvConfig(name="pong")


def test_a_collector_that_is_not_partial_is_refused(tmp_path):
    cfg = config("collector._partial_=false", log_dir=tmp_path)
    with pytest.raises(Exception, match="collector config must be partial"):
        instantiate(cfg.trainer)


def test_configs_are_registered_beside_torchrls():
    from hydra.core.config_store import ConfigStore

    repo = ConfigStore.instance().repo
    assert {"lem.yaml", "cbem.yaml", "trpo.yaml", "ppo.yaml"} <= set(repo["trainer"])
    assert {"cartpole.yaml", "lunarlander.yaml", "gym.yaml"} <= set(repo["env"])
    for cls in (LEMTrainerConfig, CBEMTrainerConfig, TRPOTrainerConfig):
        assert cls._target_.startswith("torchrl_em.trainers.configs._make_")


def test_continuous_env_gets_a_gaussian_policy_and_lem_per_step_credit(tmp_path):
    """Beyond the paper through Hydra: Pendulum's torque gets a Gaussian actor, and LEM's
    ``credit: gae`` builds its critic; the trainer runs."""
    cfg = config(
        "env=pendulum",
        "trainer.credit=gae",
        "trainer.return_transform=shift",
        "trainer.minibatches=4",
        "trainer.adapt_lr=1.5",
        "trainer.adapt_lambda=3.0",
        "trainer.entropy_coeff=0.01",
        "trainer.total_frames=1600",
        "trainer.mu=4",
        "env.num_envs=4",
        log_dir=tmp_path,
    )
    trainer = instantiate(cfg.trainer)
    update = trainer.update
    assert update.critic is not None and update.loss_module.credit == "advantage"
    assert update.minibatches == 4 and update.adapt_lr == 1.5 and update.adapt_lambda == 3.0
    assert update.loss_module.entropy_coeff == 0.01  # beyond the paper, on a Gaussian too
    from tensordict import TensorDict

    dist = trainer.policy.get_dist(TensorDict({"observation": torch.zeros(3)}, []))
    assert "Normal" in type(dist).__name__
    trainer.train()
    assert trainer.collected_frames == 1600


def test_torchrls_gym_env_with_its_time_limit_and_one_hot_actions():
    """TorchRL's own GymEnv works as it does for TorchRL's trainers: T is read from its
    500-step TimeLimit (no max_steps to set), and its default one-hot action spec gets a
    one-hot actor (no categorical_action_encoding needed)."""
    from omegaconf import OmegaConf

    env = {"_target_": "torchrl.envs.GymEnv", "env_name": "CartPole-v1"}
    collector = {
        "_target_": "torchrl.collectors.Collector",
        "_partial_": True,
        "create_env_fn": env,
        "frames_per_batch": 400,
        "total_frames": -1,
        "auto_register_policy_transforms": False,
    }
    cfg = OmegaConf.merge(
        OmegaConf.structured(LEMTrainerConfig),
        {"env": env, "collector": collector, "total_frames": 800, "progress_bar": False},
    )
    trainer = instantiate(cfg)
    assert trainer.repository_hook.repository.max_steps == 500
    trainer.train()
    assert trainer.collected_frames == 800


def test_an_env_node_that_is_not_an_env_says_what_to_use(tmp_path):
    cfg = config("trainer.env=3", log_dir=tmp_path)
    with pytest.raises(Exception, match="trainer.env must be an env config"):
        instantiate(cfg.trainer)


def test_optimizer_may_be_the_schemas_name_or_a_partial_config(tmp_path):
    sgd = instantiate(config("trainer.optimizer=sgd", log_dir=tmp_path).trainer)
    own = instantiate(
        config(
            "+trainer.optimizer._target_=torch.optim.RMSprop",
            "+trainer.optimizer._partial_=true",
            "+trainer.optimizer.lr=0.01",
            log_dir=tmp_path,
        ).trainer
    )
    for trainer in (sgd, own):
        trainer.collector.shutdown()
    assert isinstance(sgd.update.optimizer, torch.optim.SGD)
    assert isinstance(own.update.optimizer, torch.optim.RMSprop)


def test_a_users_own_actor_network(tmp_path):
    """``trainer.actor_network``: a policy of the user's own, as TorchRL's PPOTrainerConfig."""
    from torchrl_em.envs import make_env
    from torchrl_em.models import make_actor

    actor = make_actor(make_env("cartpole", num_envs=1), (8,))
    cfg = config("trainer=cbem", "trainer.total_frames=800", log_dir=tmp_path)
    trainer = instantiate(cfg.trainer, actor_network=actor)
    assert trainer.policy is actor
    trainer.train()


def test_lem_on_a_task_with_negative_returns_needs_a_transform_at_build_time(tmp_path):
    cfg = config("env=lunarlander-t200", "trainer.total_frames=800", log_dir=tmp_path)
    with pytest.raises(Exception, match="set trainer.return_transform"):
        instantiate(cfg.trainer)
