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

from train import brax_ppo, common, run_config
from train import defaults as per_env


@dataclasses.dataclass(frozen=True)
class PPOConfig(brax_ppo.PPOTrainConfig):
  """Brax PPO run. Every field is a CLI flag (``--num-timesteps`` ...)."""

  num_timesteps: int = run_config.default("num_timesteps", 8_000_000)
  num_evals: int = run_config.default("num_evals", 17)
  reward_scaling: float = run_config.default("reward_scaling", 0.1)

  def validate(self) -> PPOConfig:
    self.validate_ppo()
    return self


CONFIG_CLS = PPOConfig


def defaults_for(env: str) -> PPOConfig:
  return dataclasses.replace(PPOConfig(env=env), **per_env.PPO.get(env, {}))


def train_ppo(cfg: PPOConfig, quiet: bool = False):
  """Run PPO per ``cfg``; returns a TrainResult (run_dir, eval, params)."""
  from brax.training.agents.ppo import train as ppo

  run = common.Run.start("ppo", cfg, quiet=quiet)
  env = run.env

  steps_left, num_evals = run.remaining()
  _, params, _ = ppo.train(
    environment=env,
    num_timesteps=steps_left,
    num_evals=num_evals,
    episode_length=env.episode_length,
    seed=run.train_seed(),
    restore_params=run.restore,
    progress_fn=run.progress,
    policy_params_fn=run.checkpoint,
    **cfg.train_kwargs(),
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
