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

import train  # noqa: F401  (GL backend before mujoco)
from train import common
from train import defaults as per_env


@dataclasses.dataclass(frozen=True)
class A2CConfig:
  """Synchronous A2C run. Every field is a CLI flag (``--num-timesteps`` ...)."""

  env: str = dataclasses.field(default="cartpole_balance", metadata={"help": "registered env name (mjx_envs.names())"})
  num_timesteps: int = dataclasses.field(default=2_000_000, metadata={"help": "total env (control) steps to train for"})
  seed: int = dataclasses.field(default=0, metadata={"help": "PRNG seed (same seed, same run on CPU)"})
  num_envs: int = dataclasses.field(
    default=128, metadata={"help": "parallel envs: A3C's workers, stepped synchronously in one vmapped batch"}
  )
  num_evals: int = dataclasses.field(
    default=17, metadata={"help": "evaluations (and checkpoints) over the run, including the one at step 0"}
  )
  out: str = dataclasses.field(
    default="runs", metadata={"help": "folder under which runs/<env>-a2c-<timestamp>/ is created"}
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
  unroll_length: int = dataclasses.field(
    default=8, metadata={"help": "control steps per env per update (the n of n-step returns)"}
  )
  discounting: float = dataclasses.field(
    default=0.97, metadata={"help": "discount factor gamma per control step (0, 1]"}
  )
  gae_lambda: float = dataclasses.field(default=0.95, metadata={"help": "GAE lambda [0, 1] (1: n-step returns)"})
  learning_rate: float = dataclasses.field(default=1e-3, metadata={"help": "Adam learning rate"})
  entropy_cost: float = dataclasses.field(default=1e-3, metadata={"help": "entropy bonus coefficient"})
  vf_loss_coefficient: float = dataclasses.field(default=0.5, metadata={"help": "weight of the value loss"})
  normalize_advantage: bool = dataclasses.field(
    default=False, metadata={"help": "standardise advantages per batch (not in textbook A2C)"}
  )
  reward_scaling: float = dataclasses.field(default=0.1, metadata={"help": "multiplier on rewards before learning"})
  max_grad_norm: float | None = dataclasses.field(
    default=0.5, metadata={"help": "global gradient-norm clip (None: off)"}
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

  def validate(self) -> A2CConfig:
    common.validate_common(self)
    c = self
    if not (isinstance(c.unroll_length, int) and c.unroll_length >= 1):
      raise ValueError(f"unroll_length={c.unroll_length!r}: expected an integer >= 1")
    if not 0 <= c.gae_lambda <= 1:
      raise ValueError(f"gae_lambda={c.gae_lambda}: expected in [0, 1]")
    if c.entropy_cost < 0:
      raise ValueError(f"entropy_cost={c.entropy_cost}: expected >= 0")
    if not c.vf_loss_coefficient > 0:
      raise ValueError(f"vf_loss_coefficient={c.vf_loss_coefficient}: expected > 0")
    if c.max_grad_norm is not None and not c.max_grad_norm > 0:
      raise ValueError(f"max_grad_norm={c.max_grad_norm}: expected > 0 or None")
    if not c.reward_scaling > 0:
      raise ValueError(f"reward_scaling={c.reward_scaling}: expected > 0")
    return self


CONFIG_CLS = A2CConfig


def defaults_for(env: str) -> A2CConfig:
  return dataclasses.replace(A2CConfig(env=env), **getattr(per_env, "A2C", {}).get(env, {}))


def networks(cfg, obs_size: int, act_size: int):
  from brax.training.agents.ppo import networks as ppo_nets

  from train import policies

  return ppo_nets.make_ppo_networks(
    obs_size,
    act_size,
    preprocess_observations_fn=policies._preprocess(cfg.normalize_observations),
    policy_hidden_layer_sizes=tuple(cfg.policy_hidden),
    value_hidden_layer_sizes=tuple(cfg.value_hidden),
  )


def make_policy(cfg, obs_size: int, act_size: int, params, deterministic: bool = True):
  """``policy(obs, key) -> (action, extras)``: the tanh-Gaussian's mode when deterministic."""
  from brax.training.agents.ppo import networks as ppo_nets

  nets = networks(cfg, obs_size, act_size)
  return ppo_nets.make_inference_fn(nets)(tuple(params[:2]), deterministic=deterministic)


def train_a2c(cfg: A2CConfig, quiet: bool = False):
  """Run A2C per ``cfg``; returns a TrainResult (run_dir, eval, params)."""
  from brax.training.agents.ppo import train as ppo

  run = common.Run.start("a2c", cfg, quiet=quiet)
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
    A2CConfig, defaults_for, argv, prog="python -m train.a2c", description=__doc__.split("\n\n")[0]
  )
  train_a2c(cfg)
  return 0


if __name__ == "__main__":
  sys.exit(main())
