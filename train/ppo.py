"""Train a policy with Brax PPO: ``python -m train.ppo --env cartpole_swingup``.

The impure shell lives here (config, run folder, progress bar, checkpoints,
plots, final evaluation); the jitted training epoch is Brax's
``brax.training.agents.ppo.train``. Brax pmaps over every local device, so
the same command uses several GPUs (or ``--xla_force_host_platform_device_count``
CPU devices) unchanged.

Periodic evaluations are the final evaluation's protocol (``train.evaluate``: the task's starts
and length, the deterministic policy) on ``--num-eval-envs`` starts of their own, run by the run
shell in the one rollout program the final evaluation and the report's tests reuse; each row of
``metrics.jsonl`` holds its success rate. ``--stop-success-rate R`` ends training at the first
evaluation whose success reaches R (recorded as ``early_stop`` in ``eval.json`` and the row).

Resume (``--resume RUN_DIR``): the run's ``config.json`` is reloaded and
training restarts from the last complete checkpoint (observation normaliser,
policy and value parameters) with the env-step counter where it was. Brax's
PPO does not expose its optimiser state, so Adam's moment estimates restart
from zero; the learning-rate schedule is constant, so nothing else changes.
"""

from __future__ import annotations

import dataclasses
import sys

import mjx_envs
from toolkit import distributed as dist
from train import brax_ppo, common, run_config
from train import defaults as per_env
from train import evaluate as ev


@dataclasses.dataclass(frozen=True)
class PPOConfig(brax_ppo.PPOTrainConfig, dist.LaunchConfig):
  """Brax PPO run. Every field is a CLI flag (``--num-timesteps`` ...); the launch fields
  (``--coordinator-address``, ``--num-processes``, ``--process-id``) run it on several processes."""

  num_timesteps: int = run_config.default("num_timesteps", 8_000_000)
  num_evals: int = run_config.default("num_evals", 17)
  reward_scaling: float = run_config.default("reward_scaling", 0.1)
  stop_success_rate: float | None = dataclasses.field(
    default=None,
    metadata={
      "help": "stop training at the first periodic evaluation whose success rate on the num_eval_envs "
      "evaluation starts reaches this, in (0, 1] (None: train num_timesteps)"
    },
  )

  def validate(self) -> PPOConfig:
    self.validate_ppo()
    r = self.stop_success_rate
    if r is not None:
      if not (isinstance(r, (int, float)) and 0 < r <= 1):
        raise ValueError(f"stop_success_rate={r!r}: expected in (0, 1] or None")
      if not ev.has_success_rule(mjx_envs.make(self.env, **run_config.env_overrides(self))):
        raise ValueError(f"stop_success_rate={r}: {self.env} has no success rule (its measure is the return)")
    return self


CONFIG_CLS = PPOConfig


def defaults_for(env: str) -> PPOConfig:
  return dataclasses.replace(PPOConfig(env=env), **per_env.PPO.get(env, {}))


def train_ppo(cfg: PPOConfig, quiet: bool = False):
  """Run PPO per ``cfg``; returns a TrainResult (run_dir, eval, params)."""
  run = common.Run.start("ppo", cfg, quiet=quiet)
  return common.train_brax_ppo(run, run.cfg.train_kwargs())  # a resumed run trains on its saved config


def main(argv=None) -> int:
  cfg = common.parse_cli(
    PPOConfig, defaults_for, argv, prog="python -m train.ppo", description=__doc__.split("\n\n")[0]
  )
  train_ppo(cfg)
  return 0


if __name__ == "__main__":
  sys.exit(main())
