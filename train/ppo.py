"""Train a policy with Brax PPO: ``python -m train.ppo --env cartpole_swingup``.

The impure shell lives here (config, run folder, progress bar, checkpoints,
plots, final evaluation); the jitted training epoch is Brax's
``brax.training.agents.ppo.train``. Brax pmaps over every local device, so
the same command uses several GPUs (or ``--xla_force_host_platform_device_count``
CPU devices) unchanged.

Resume (``--resume RUN_DIR``): the run's ``config.json`` is reloaded and
training restarts from the last complete checkpoint (observation normaliser,
policy and value parameters) with the env-step counter where it was. Brax's
PPO does not expose its optimiser state, so Adam's moment estimates restart
from zero; the learning-rate schedule is constant, so nothing else changes.
"""

from __future__ import annotations

import dataclasses
import sys

import train  # noqa: F401  (GL backend before mujoco)
from train import common
from train import defaults as per_env


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  """Brax PPO run. Every field is a CLI flag (``--num-timesteps`` ...)."""

  env: str = dataclasses.field(default="cartpole_swingup", metadata={"help": "registered env name (mjx_envs.names())"})
  num_timesteps: int = dataclasses.field(default=8_000_000, metadata={"help": "total env (control) steps to train for"})
  seed: int = dataclasses.field(default=0, metadata={"help": "PRNG seed (same seed, same run on CPU)"})
  num_envs: int = dataclasses.field(default=256, metadata={"help": "parallel envs in the training batch"})
  num_evals: int = dataclasses.field(
    default=17, metadata={"help": "evaluations (and checkpoints) over the run, including the one at step 0"}
  )
  out: str = dataclasses.field(
    default="runs", metadata={"help": "folder under which runs/<env>-ppo-<timestamp>/ is created"}
  )
  resume: str | None = dataclasses.field(
    default=None, metadata={"help": "run folder to continue from its last checkpoint (its config.json is used)"}
  )
  init: str | None = dataclasses.field(
    default=None, metadata={"help": "env initial-state name for training (None: the env's default)"}
  )
  reward: str | None = dataclasses.field(default=None, metadata={"help": "env reward name (None: the env's default)"})
  episode_seconds: float | None = dataclasses.field(
    default=None, metadata={"help": "training episode length, seconds (None: the env's default)"}
  )
  unroll_length: int = dataclasses.field(default=20, metadata={"help": "control steps per env per rollout segment"})
  batch_size: int = dataclasses.field(default=256, metadata={"help": "segments per SGD minibatch"})
  num_minibatches: int = dataclasses.field(default=8, metadata={"help": "minibatches per rollout batch"})
  num_updates_per_batch: int = dataclasses.field(default=8, metadata={"help": "passes over each rollout batch"})
  discounting: float = dataclasses.field(
    default=0.97, metadata={"help": "discount factor gamma per control step (0, 1]"}
  )
  gae_lambda: float = dataclasses.field(default=0.95, metadata={"help": "GAE lambda [0, 1]"})
  learning_rate: float = dataclasses.field(default=1e-3, metadata={"help": "Adam learning rate"})
  entropy_cost: float = dataclasses.field(default=1e-3, metadata={"help": "entropy bonus coefficient"})
  clipping_epsilon: float = dataclasses.field(default=0.3, metadata={"help": "PPO ratio clip"})
  reward_scaling: float = dataclasses.field(default=0.1, metadata={"help": "multiplier on rewards before learning"})
  max_grad_norm: float | None = dataclasses.field(
    default=None, metadata={"help": "global gradient-norm clip (None: off)"}
  )
  normalize_observations: bool = dataclasses.field(
    default=True, metadata={"help": "running mean/std observation normaliser"}
  )
  policy_hidden: tuple[int, ...] = dataclasses.field(
    default=(64, 64), metadata={"help": "policy MLP hidden sizes, e.g. 64,64"}
  )
  value_hidden: tuple[int, ...] = dataclasses.field(default=(64, 64), metadata={"help": "value MLP hidden sizes"})
  num_eval_envs: int = dataclasses.field(default=128, metadata={"help": "episodes per periodic evaluation"})
  eval_episodes: int = dataclasses.field(
    default=200, metadata={"help": "episodes of the final evaluation (train.evaluate protocol)"}
  )
  eval_init: str | None = dataclasses.field(
    default=None, metadata={"help": "initial state of the final evaluation (None: per-task, see train.common)"}
  )
  eval_seconds: float | None = dataclasses.field(
    default=None, metadata={"help": "episode length of the final evaluation, s (None: per-task)"}
  )
  video: bool = dataclasses.field(default=True, metadata={"help": "render rollout.mp4 and the eval videos"})
  final_checkpoint: str = dataclasses.field(
    default="best",
    metadata={"help": "checkpoint the final evaluation scores: 'best' (highest periodic eval reward) or 'last'"},
  )

  def validate(self) -> PPOConfig:
    common.validate_common(self)
    c = self
    if c.unroll_length < 1 or c.batch_size < 1 or c.num_minibatches < 1 or c.num_updates_per_batch < 1:
      raise ValueError("unroll_length, batch_size, num_minibatches, num_updates_per_batch: expected >= 1")
    if (c.batch_size * c.num_minibatches) % c.num_envs:
      raise ValueError(
        f"batch_size*num_minibatches = {c.batch_size * c.num_minibatches} must be a "
        f"multiple of num_envs = {c.num_envs} (Brax PPO's rollout layout)"
      )
    if not 0 <= c.gae_lambda <= 1:
      raise ValueError(f"gae_lambda={c.gae_lambda}: expected in [0, 1]")
    if not c.clipping_epsilon > 0:
      raise ValueError(f"clipping_epsilon={c.clipping_epsilon}: expected > 0")
    if c.entropy_cost < 0:
      raise ValueError(f"entropy_cost={c.entropy_cost}: expected >= 0")
    return self


CONFIG_CLS = PPOConfig


def defaults_for(env: str) -> PPOConfig:
  return dataclasses.replace(PPOConfig(env=env), **per_env.PPO.get(env, {}))


def train_ppo(cfg: PPOConfig, quiet: bool = False):
  """Run PPO per ``cfg``; returns a TrainResult (run_dir, eval, params)."""
  from brax.training.agents.ppo import train as ppo

  run = common.Run.start("ppo", cfg, quiet=quiet)
  env = run.env

  def network_factory(observation_size, action_size, preprocess_observations_fn):
    from brax.training.agents.ppo import networks as ppo_nets

    return ppo_nets.make_ppo_networks(
      observation_size,
      action_size,
      preprocess_observations_fn=preprocess_observations_fn,
      policy_hidden_layer_sizes=tuple(cfg.policy_hidden),
      value_hidden_layer_sizes=tuple(cfg.value_hidden),
    )

  steps_left, num_evals = run.remaining()
  _, params, _ = ppo.train(
    environment=env,
    num_timesteps=steps_left,
    num_evals=num_evals,
    episode_length=env.episode_length,
    num_envs=cfg.num_envs,
    unroll_length=cfg.unroll_length,
    batch_size=cfg.batch_size,
    num_minibatches=cfg.num_minibatches,
    num_updates_per_batch=cfg.num_updates_per_batch,
    discounting=cfg.discounting,
    gae_lambda=cfg.gae_lambda,
    learning_rate=cfg.learning_rate,
    entropy_cost=cfg.entropy_cost,
    clipping_epsilon=cfg.clipping_epsilon,
    reward_scaling=cfg.reward_scaling,
    max_grad_norm=cfg.max_grad_norm,
    normalize_observations=cfg.normalize_observations,
    network_factory=network_factory,
    num_eval_envs=cfg.num_eval_envs,
    seed=run.train_seed(),
    restore_params=run.restore,
    progress_fn=run.progress,
    policy_params_fn=run.checkpoint,
  )
  return run.finish(params)


def main(argv=None) -> int:
  cfg = common.parse_cli(
    PPOConfig, defaults_for, argv, prog="python -m train.ppo", description=__doc__.split("\n\n")[0]
  )
  train_ppo(cfg)
  return 0


if __name__ == "__main__":
  sys.exit(main())
