"""What the entry points on Brax's PPO trainer share (:mod:`train.ppo`, :mod:`train.a2c`,
:mod:`train.throw_catch`, :mod:`train.cem_swingup`'s catcher): the actor-critic's config
fields, its one network factory, its inference policy and its checkpointed parameters.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

import mjx_envs
from train import run_config


class PPOParams(NamedTuple):
  """What Brax's PPO returns and a run folder checkpoints, in Brax's order."""

  normalizer: Any
  policy: Any
  value: Any


@run_config.shared
@dataclasses.dataclass(frozen=True)
class ActorCriticConfig(run_config.TrainConfig):
  """Fields of an on-policy actor-critic trained by Brax's PPO trainer (PPO, A2C)."""

  unroll_length: int = dataclasses.field(default=20, metadata={"help": "control steps per env per rollout segment"})
  gae_lambda: float = dataclasses.field(default=0.95, metadata={"help": "GAE lambda [0, 1] (1: n-step returns)"})
  entropy_cost: float = dataclasses.field(default=1e-3, metadata={"help": "entropy bonus coefficient"})
  max_grad_norm: float | None = dataclasses.field(
    default=None, metadata={"help": "global gradient-norm clip (None: off)"}
  )
  policy_hidden: tuple[int, ...] = dataclasses.field(
    default=(64, 64), metadata={"help": "policy MLP hidden sizes, e.g. 64,64"}
  )
  value_hidden: tuple[int, ...] = dataclasses.field(default=(64, 64), metadata={"help": "value MLP hidden sizes"})

  def validate_actor_critic(self) -> None:
    self.validate_train()
    if not (isinstance(self.unroll_length, int) and self.unroll_length >= 1):
      raise ValueError(f"unroll_length={self.unroll_length!r}: expected an integer >= 1")
    if not 0 <= self.gae_lambda <= 1:
      raise ValueError(f"gae_lambda={self.gae_lambda}: expected in [0, 1]")
    if self.entropy_cost < 0:
      raise ValueError(f"entropy_cost={self.entropy_cost}: expected >= 0")
    if self.max_grad_norm is not None and not self.max_grad_norm > 0:
      raise ValueError(f"max_grad_norm={self.max_grad_norm}: expected > 0 or None")
    for k in ("policy_hidden", "value_hidden"):
      v = getattr(self, k)
      if not v or any((not isinstance(h, int)) or h < 1 for h in v):
        raise ValueError(f"{k}={v!r}: expected one or more positive layer sizes, e.g. 64,64")


@run_config.shared
@dataclasses.dataclass(frozen=True)
class PPOTrainConfig(ActorCriticConfig):
  """The actor-critic fields plus PPO's minibatched, clipped update (PPO, throw-catch)."""

  batch_size: int = dataclasses.field(default=256, metadata={"help": "segments per SGD minibatch"})
  num_minibatches: int = dataclasses.field(default=8, metadata={"help": "minibatches per rollout batch"})
  num_updates_per_batch: int = dataclasses.field(default=8, metadata={"help": "passes over each rollout batch"})
  clipping_epsilon: float = dataclasses.field(default=0.3, metadata={"help": "PPO ratio clip"})

  def validate_ppo(self) -> None:
    self.validate_actor_critic()
    c = self
    for k in ("batch_size", "num_minibatches", "num_updates_per_batch"):
      if not (isinstance(getattr(c, k), int) and getattr(c, k) >= 1):
        raise ValueError(f"{k}={getattr(c, k)!r}: expected an integer >= 1")
    if (c.batch_size * c.num_minibatches) % c.num_envs:
      raise ValueError(
        f"batch_size*num_minibatches = {c.batch_size * c.num_minibatches} must be a "
        f"multiple of num_envs = {c.num_envs} (Brax PPO's rollout layout)"
      )
    if not c.clipping_epsilon > 0:
      raise ValueError(f"clipping_epsilon={c.clipping_epsilon}: expected > 0")

  def train_kwargs(self) -> dict[str, Any]:
    """The keyword arguments of ``brax.training.agents.ppo.train.train`` this config sets."""
    return dict(
      num_envs=self.num_envs,
      unroll_length=self.unroll_length,
      batch_size=self.batch_size,
      num_minibatches=self.num_minibatches,
      num_updates_per_batch=self.num_updates_per_batch,
      discounting=self.discounting,
      gae_lambda=self.gae_lambda,
      learning_rate=self.learning_rate,
      entropy_cost=self.entropy_cost,
      clipping_epsilon=self.clipping_epsilon,
      reward_scaling=self.reward_scaling,
      max_grad_norm=self.max_grad_norm,
      normalize_observations=self.normalize_observations,
      # Brax stores the default (a Python float) weak-typed at step 0 and strong after the first
      # pmapped update, so its evaluation program compiled twice per run; a float32 scalar keeps one.
      normalize_observations_std_eps=np.float32(0.0),
      network_factory=network_factory(self.policy_hidden, self.value_hidden),
      num_eval_envs=self.num_eval_envs,
    )


class UnevaluatedEnv:
  """``eval_env`` for Brax's PPO trainer when its evaluator never runs (``run_evals=False``).

  Brax builds its evaluator whatever ``run_evals`` says, and that compiles the eval env's reset
  for ``num_eval_envs`` envs: an MJX program, seconds of XLA for nothing. This env's reset is a
  placeholder state without physics, so that compile is trivial; everything else is the wrapped
  env's. Stepping it is an error.
  """

  def __init__(self, env):
    self._env = env

  def reset(self, rng):
    zero = jnp.zeros((), jnp.float32)
    return mjx_envs.State(zero, jnp.zeros((self._env.observation_size,), jnp.float32), zero, zero)

  def step(self, state, action):
    raise RuntimeError("UnevaluatedEnv is never stepped: it stands in for Brax's evaluator with run_evals=False")

  def __getattr__(self, name):
    return getattr(self._env, name)


def preprocess_fn(normalize: bool):
  """Brax's observation preprocessing: the running-statistics normaliser, or the identity."""
  from brax.training.acme import running_statistics

  return running_statistics.normalize if normalize else (lambda x, y: x)


def networks(obs_size: int, act_size: int, policy_hidden, value_hidden, preprocess_observations_fn):
  """Brax's PPO networks (tanh-Gaussian policy, value) of the given hidden sizes."""
  from brax.training.agents.ppo import networks as ppo_nets

  return ppo_nets.make_ppo_networks(
    obs_size,
    act_size,
    preprocess_observations_fn=preprocess_observations_fn,
    policy_hidden_layer_sizes=tuple(policy_hidden),
    value_hidden_layer_sizes=tuple(value_hidden),
  )


def network_factory(policy_hidden, value_hidden):
  """The ``network_factory`` argument of Brax's PPO trainer."""

  def factory(observation_size, action_size, preprocess_observations_fn):
    return networks(observation_size, action_size, policy_hidden, value_hidden, preprocess_observations_fn)

  return factory


def inference(
  obs_size: int, act_size: int, policy_hidden, value_hidden, normalize: bool, normalizer, policy, deterministic=True
):
  """``policy(obs, key) -> (action, extras)`` of PPO networks with these parameters."""
  from brax.training.agents.ppo import networks as ppo_nets

  nets = networks(obs_size, act_size, policy_hidden, value_hidden, preprocess_fn(normalize))
  return ppo_nets.make_inference_fn(nets)((normalizer, policy), deterministic=deterministic)


def policy_of(cfg, obs_size: int, act_size: int, normalizer, policy, deterministic: bool = True):
  """:func:`inference` with the sizes of a config's ``policy_hidden``, ``value_hidden``,
  ``normalize_observations``."""
  return inference(
    obs_size,
    act_size,
    cfg.policy_hidden,
    cfg.value_hidden,
    cfg.normalize_observations,
    normalizer,
    policy,
    deterministic,
  )


def make_policy(cfg, obs_size: int, act_size: int, params, deterministic: bool = True):
  """The run's policy from its config and its :class:`PPOParams` (or the plain tuple a checkpoint
  restores to)."""
  p = PPOParams(*params)
  return policy_of(cfg, obs_size, act_size, p.normalizer, p.policy, deterministic)
