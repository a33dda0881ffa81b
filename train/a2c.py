"""Train a policy with synchronous A2C: ``python -m train.a2c --env cartpole_balance``.

Advantage actor-critic (Mnih et al. 2016), one of the report's algorithms
(§2.3.1; it stabilised both pendulums with it). **A3C is replaced by this
vmapped synchronous A2C**: the report used A3C's asynchronous workers for
parallel exploration; here ``num_envs`` envs are stepped in one vmapped
batch and every update sees all of them at once, which is what A3C's
workers approximate (OpenAI's A2C finding: synchronous is as good and
simpler; on one device there is nothing to be asynchronous about).

One update per batch of ``num_envs × unroll_length`` on-policy steps, on
``-log π(a|s) Â - entropy_cost · H(π) + vf_loss_coefficient · (V(s) - V̂)^2``,
with ``V̂_t`` the GAE(λ) return (``gae_lambda = 1``: the classic n-step
return over the unroll) and ``Â_t = r_t + γ V̂_{t+1} - V(s_t)`` (Brax's
advantage estimator). Gaussian (tanh-squashed) policy.

Implementation: Brax's PPO trainer with one minibatch and one pass per
batch. This *is* A2C: with a single gradient step taken at the parameters
that collected the data, PPO's importance ratio is exactly 1 and the
clipped surrogate's gradient is the policy gradient ``Â ∇ log π``
(``tests/test_classic_algos.py`` checks the two losses' gradients agree).
So the rollout, GAE, normaliser, checkpoints and resume are Brax's, shared
with :mod:`train.ppo`; only the update schedule differs.
"""

from __future__ import annotations

import dataclasses
import sys

from train import brax_ppo, common, run_config
from train import defaults as per_env


@dataclasses.dataclass(frozen=True)
class A2CConfig(brax_ppo.ActorCriticConfig):
  """Synchronous A2C run. Every field is a CLI flag (``--num-timesteps`` ...)."""

  env: str = run_config.default("env", "cartpole_balance")
  num_timesteps: int = run_config.default("num_timesteps", 2_000_000)
  num_envs: int = run_config.default("num_envs", 128, note="A3C's workers, stepped synchronously in one vmapped batch")
  num_evals: int = run_config.default("num_evals", 17)
  reward_scaling: float = run_config.default("reward_scaling", 0.1)
  unroll_length: int = run_config.default("unroll_length", 8, note="the n of the n-step returns")
  max_grad_norm: float | None = run_config.default("max_grad_norm", 0.5)
  vf_loss_coefficient: float = dataclasses.field(default=0.5, metadata={"help": "weight of the value loss"})
  normalize_advantage: bool = dataclasses.field(
    default=False, metadata={"help": "standardise advantages per batch (not in textbook A2C)"}
  )

  def validate(self) -> A2CConfig:
    self.validate_actor_critic()
    if not self.vf_loss_coefficient > 0:
      raise ValueError(f"vf_loss_coefficient={self.vf_loss_coefficient}: expected > 0")
    return self


CONFIG_CLS = A2CConfig


def defaults_for(env: str) -> A2CConfig:
  return dataclasses.replace(A2CConfig(env=env), **getattr(per_env, "A2C", {}).get(env, {}))


make_policy = brax_ppo.make_policy


def train_a2c(cfg: A2CConfig, quiet: bool = False):
  """Run A2C per ``cfg``; returns a TrainResult (run_dir, eval, params)."""
  from brax.training.agents.ppo import train as ppo

  run = common.Run.start("a2c", cfg, quiet=quiet)
  cfg = run.cfg  # a resumed run's saved config
  env = run.env

  steps_left, num_evals = run.remaining()
  _, params, _ = ppo.train(
    environment=env,
    num_timesteps=steps_left,
    num_evals=num_evals,
    episode_length=env.episode_length,
    num_envs=cfg.num_envs,
    unroll_length=cfg.unroll_length,
    # one minibatch of every env's unroll, one pass: a single on-policy step
    batch_size=cfg.num_envs,
    num_minibatches=1,
    num_updates_per_batch=1,
    discounting=cfg.discounting,
    gae_lambda=cfg.gae_lambda,
    learning_rate=cfg.learning_rate,
    entropy_cost=cfg.entropy_cost,
    vf_loss_coefficient=cfg.vf_loss_coefficient,
    normalize_advantage=cfg.normalize_advantage,
    clipping_epsilon=1e9,  # never binds (ratio = 1 at the one step); A2C has no clip
    reward_scaling=cfg.reward_scaling,
    max_grad_norm=cfg.max_grad_norm,
    normalize_observations=cfg.normalize_observations,
    network_factory=brax_ppo.network_factory(cfg.policy_hidden, cfg.value_hidden),
    num_eval_envs=cfg.num_eval_envs,
    seed=run.train_seed(),
    restore_params=run.restore,
    progress_fn=run.progress,
    policy_params_fn=run.checkpoint,
  )
  return run.finish(params)


def main(argv=None) -> int:
  cfg = common.parse_cli(
    A2CConfig, defaults_for, argv, prog="python -m train.a2c", description=__doc__.split("\n\n")[0]
  )
  train_a2c(cfg)
  return 0


if __name__ == "__main__":
  sys.exit(main())
