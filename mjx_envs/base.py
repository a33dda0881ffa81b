"""Environment state and the small base class every MJX env here derives from.

The API follows MuJoCo Playground's ``MjxEnv``: pure, jittable
``reset(key) -> State`` and ``step(state, action) -> State`` over a
``flax.struct`` dataclass ``State(data, obs, reward, done, metrics, info)``.
Unlike Playground, the env *is* a ``brax.envs.Env``: ``State`` answers to
Brax's ``pipeline_state`` name as well, so Brax's own training wrappers
(``brax.envs.training.wrap``) and ``brax.training.agents.ppo.train`` take an
env from :func:`mjx_envs.make` directly, with no adapter.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
from brax.envs import base as brax_base
from flax import struct

from mjx_envs._mjx import mjx


@struct.dataclass
class State:
  """One env state (unbatched, or batched along a leading axis).

  Attributes:
    data: the MJX physics state after the last physics substep.
    obs: observation vector, shape ``(observation_size,)``.
    reward: scalar reward of the transition that led here.
    done: 1.0 if the episode terminated at this step (not time-outs, which
      the time-limit wrapper adds; see :attr:`MjxEnv.episode_length`).
    metrics: per-step diagnostics; every reward term is ``reward/<term>``
      and every end rule ``end/<rule>`` (1.0 where it fired).
    info: auxiliary values carried between steps (wrappers add theirs).
  """

  data: mjx.Data
  obs: jax.Array
  reward: jax.Array
  done: jax.Array
  metrics: dict[str, jax.Array] = struct.field(default_factory=dict)
  info: dict[str, Any] = struct.field(default_factory=dict)

  @property
  def pipeline_state(self) -> mjx.Data:
    """Brax's name for :attr:`data` (read by Brax's AutoResetWrapper)."""
    return self.data


def _replace(self: State, **updates) -> State:
  """``dataclasses.replace`` that also accepts Brax's ``pipeline_state``."""
  if "pipeline_state" in updates:
    updates["data"] = updates.pop("pipeline_state")
  return dataclasses.replace(self, **updates)


# flax.struct.dataclass installs its own ``replace``; ours must win.
State.replace = _replace


class MjxEnv(brax_base.Env):
  """Base class: sizes derived from ``reset``, Brax-facing properties."""

  @functools.cached_property
  def observation_size(self) -> int:
    """Length of ``State.obs``, derived from ``reset`` (never typed by hand).

    Cached: deriving it traces ``reset`` (1-2 s for these models), and an env's
    config is frozen at construction.
    """
    shape = jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs.shape
    return int(shape[-1])

  @property
  def backend(self) -> str:
    return "mjx"

  @property
  def unwrapped(self) -> MjxEnv:
    return self
