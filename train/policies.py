"""Rebuild a trained policy from a run folder's config and checkpoint."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from brax.training import types as brax_types
from brax.training.acme import running_statistics

from train import brax_ppo


def as_normalizer(d: Any):
  """Orbax restores the running-statistics state as a dict; make it a state again."""
  if isinstance(d, running_statistics.RunningStatisticsState):
    return d
  d = dict(d)
  c = d["count"]
  if isinstance(c, dict) and "hi" in c:
    d["count"] = brax_types.UInt64(hi=np.asarray(c["hi"]), lo=np.asarray(c["lo"]))
  return running_statistics.RunningStatisticsState(**d)


def restore_params(raw: Any) -> tuple:
  """(normalizer, policy[, value/q]) from what :func:`toolkit.io.load_checkpoint` gives."""
  raw = list(raw) if isinstance(raw, (list, tuple)) else [raw[k] for k in sorted(raw, key=int)]
  raw[0] = as_normalizer(raw[0])
  return tuple(raw)


def ppo_networks(cfg, obs_size: int, act_size: int):
  """Brax PPO networks of a PPO / A2C / throw-catch run's config."""
  return brax_ppo.networks(
    obs_size, act_size, cfg.policy_hidden, cfg.value_hidden, brax_ppo.preprocess_fn(cfg.normalize_observations)
  )


def sac_networks(cfg, obs_size: int, act_size: int):
  from brax.training.agents.sac import networks as sac_nets

  return sac_nets.make_sac_networks(
    obs_size,
    act_size,
    preprocess_observations_fn=brax_ppo.preprocess_fn(cfg.normalize_observations),
    hidden_layer_sizes=tuple(cfg.hidden),
  )


def algo_module(algo: Any, where: str = "config.json"):
  """The training module ``train.<algo>`` of a run folder's ``algo``.

  Every algorithm module exposes ``CONFIG_CLS`` (its frozen config dataclass); modules
  other than PPO/SAC also expose ``make_policy(cfg, obs_size, act_size, params,
  deterministic)`` and may expose ``restore_params(raw)``. This is how
  ``train.evaluate`` works on any run folder without knowing every algorithm.
  """
  import importlib

  if not isinstance(algo, str) or not algo.isidentifier():
    raise ValueError(f"{where}: algo={algo!r}, expected the name of a train.<algo> module")
  try:
    mod = importlib.import_module(f"train.{algo}")
  except ModuleNotFoundError as e:
    raise ValueError(f"{where}: algo={algo!r}: no module train.{algo}") from e
  if not hasattr(mod, "CONFIG_CLS"):
    raise ValueError(f"{where}: algo={algo!r}: train.{algo} is not a training entry point")
  return mod


def restore_for(algo: str, raw: Any) -> tuple:
  """Params of a run of ``algo`` from a restored checkpoint (module hook or the Brax layout)."""
  if algo in ("ppo", "sac"):
    return restore_params(raw)
  return getattr(algo_module(algo), "restore_params", restore_params)(raw)


def with_action_repeat(policy: Callable, repeat: int, act_size: int) -> Callable:
  """``policy`` choosing a new action every ``repeat`` control steps and holding it between.

  This is the agent a run trained with Brax's ``action_repeat`` is: its training
  and periodic-evaluation wrappers apply each action for ``repeat`` env steps
  and show the policy only the observation after them. The result is a policy
  with state (``step`` / ``init_carry``, see :func:`train.evaluate.policy_step`):
  carry = (steps since the last decision modulo ``repeat``, the held action).
  Called plainly (``policy(obs, key)``, no carry) it decides at every step.
  """
  if repeat == 1:
    return policy
  import jax.numpy as jnp

  def call(obs, key):
    return policy(obs, key)

  def step(obs, key, carry):
    n, held = carry
    a_new, extras = policy(obs, key)
    a = jnp.where(n == 0, a_new, held)
    return a, extras, ((n + 1) % repeat, a)

  call.step = step
  call.init_carry = (jnp.int32(0), jnp.zeros((act_size,), jnp.float32))
  return call


def make_policy(algo: str, cfg, obs_size: int, act_size: int, params: tuple, deterministic: bool = True) -> Callable:
  """``policy(obs, key) -> (action, extras)`` for a run of ``algo``.

  A config with ``action_repeat`` > 1 gives the policy with state that holds
  each action that many control steps (:func:`with_action_repeat`).
  """
  repeat = int(getattr(cfg, "action_repeat", 1))
  if algo == "ppo":
    return with_action_repeat(brax_ppo.make_policy(cfg, obs_size, act_size, params, deterministic), repeat, act_size)
  if algo == "sac":
    from brax.training.agents.sac import networks as sac_nets

    nets = sac_networks(cfg, obs_size, act_size)
    pol = sac_nets.make_inference_fn(nets)(tuple(params[:2]), deterministic=deterministic)
    return with_action_repeat(pol, repeat, act_size)
  mod = algo_module(algo)
  return mod.make_policy(cfg, obs_size, act_size, params, deterministic=deterministic)
