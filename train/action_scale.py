"""Actions scaled past the tanh-squashed policy's range, clipped by the env: full force within reach.

Brax's PPO policy acts through ``tanh``: its action reaches ±1 only in the limit, and the gradient
that would push it there vanishes as it approaches. A trained ``cartpole_balance`` policy uses
more than 97 % of the force in under 1 % of its first 0.6 s of actions, where the saturated LQR
and the feasibility oracle brake at full force (docs/balance_ceiling.md). With a scale ``k > 1``
the env is given ``k a`` (its step clips to [-1, 1]), so the force bound is reached at
``|a| = 1 / k``; nothing beyond the env's force range becomes possible.

The same scale must act in training (:func:`wrap_env_fn`, Brax's ``wrap_env_fn`` argument) and in
every evaluation of the run (:func:`scaled`, on the run's inference policy).
"""

from __future__ import annotations

from brax.envs import base as brax_base
from brax.envs.wrappers import training as brax_training

FIELD_HELP = (
  "the env is given action_scale * a for the policy's a in (-1, 1) and clips it to its range, in training "
  "and in every evaluation; in [1, 10] (1: off). Why: the tanh-squashed policy never reaches full force "
  "otherwise (train/action_scale.py)"
)


def validate(scale) -> None:
  """Raises ValueError naming ``action_scale`` unless it is a number in [1, 10]."""
  if isinstance(scale, bool) or not (isinstance(scale, (int, float)) and 1.0 <= scale <= 10.0):
    raise ValueError(f"action_scale={scale!r}: expected a number in [1, 10] (1: off)")


class ScaledActions(brax_base.Wrapper):
  """``env`` stepped with ``scale * action`` (the env clips it to its range)."""

  def __init__(self, env, scale: float):
    super().__init__(env)
    self.scale = float(scale)

  def step(self, state, action):
    return self.env.step(state, self.scale * action)


def wrap_env_fn(scale: float):
  """Brax's ``wrap_env_fn``: its training wrappers around :class:`ScaledActions` (none for scale 1)."""

  def wrap(env, **kw):
    return brax_training.wrap(ScaledActions(env, scale) if scale != 1.0 else env, **kw)

  return wrap


def scaled(policy, scale: float):
  """``policy(obs, key)`` with its actions ``clip(scale * a, -1, 1)``: what the env was given in training."""
  import jax.numpy as jnp

  if scale == 1.0:
    return policy

  def act(obs, key):
    a, extras = policy(obs, key)
    return jnp.clip(scale * a, -1.0, 1.0), extras

  return act
