"""Brax's training wrappers, with the env's own time limit filled in."""

from __future__ import annotations

from brax.envs.wrappers import training as brax_training


def wrap_for_training(env, episode_length=None, action_repeat: int = 1):
  """``brax.envs.training.wrap`` (vmap, time limit, auto-reset) for our envs.

  ``episode_length`` defaults to ``env.episode_length`` (the config's
  ``episode_seconds`` in control steps). Time-outs come out as
  ``info['truncation'] = 1``, terminations as ``done`` alone.
  """
  if episode_length is None:
    episode_length = env.episode_length
  return brax_training.wrap(env, episode_length=episode_length, action_repeat=action_repeat)
