"""The hand-over composition shared by the two-controller swing-ups (:mod:`train.throw_catch`,
:mod:`train.cem_swingup`): a catcher acts inside a region of observations near upright, a
thrower outside it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def check_min_tip(env: str, min_tip_m) -> None:
  """``handover_min_tip_m`` of a config: None, or a height the double pole's tip can reach; raises ValueError."""
  if min_tip_m is None:
    return
  if not env.startswith("double"):
    raise ValueError(f"handover_min_tip_m={min_tip_m}: only the double cart-pole observes a tip height")
  if not (isinstance(min_tip_m, (int, float)) and 0 < min_tip_m < 1.2):
    raise ValueError(f"handover_min_tip_m={min_tip_m!r}: expected a height in (0, 1.2) m")


def in_catch_region(obs, theta_rad, omega_rad_s, min_tip_m: float | None = None):
  """Hand-over rule on observations ``(..., O)`` -> bool ``(...)``.

  Observation layout (``mjx_envs.cartpole``): ``[x, ẋ, θ1, θ̇1, (θ2, θ̇2,) ...]``
  with θ2 relative to link 1; single poles have 6 entries, doubles 11, the
  last the tip height (``min_tip_m``: also require it at least this high).
  ``theta_rad``/``omega_rad_s``: one limit for every link, or a pair (link 1, link 2).
  """
  n_links = 2 if obs.shape[-1] == 11 else 1
  per = lambda v: tuple(v) if isinstance(v, (tuple, list)) else (v,) * n_links
  th, om = per(theta_rad), per(omega_rad_s)
  if len(th) != n_links or len(om) != n_links:
    raise ValueError(f"theta_rad/omega_rad_s: expected one value or {n_links} (one per link)")
  ok = jnp.ones(obs.shape[:-1], bool)
  for i in range(n_links):
    ok = ok & (jnp.abs(obs[..., 2 + 2 * i]) < th[i]) & (jnp.abs(obs[..., 3 + 2 * i]) < om[i])
  if min_tip_m is not None:
    if n_links != 2:
      raise ValueError("min_tip_m: only the double cart-pole observes a tip height")
    ok = ok & (obs[..., 10] >= min_tip_m)
  return ok


def handover_limits(cfg):
  """(θ limits, θ̇ limits) of the region: a float for every link, or (link 1, link 2)."""
  t2, w2 = getattr(cfg, "handover_theta2_rad", None), getattr(cfg, "handover_omega2_rad_s", None)
  if t2 is None and w2 is None:
    return cfg.handover_theta_rad, cfg.handover_omega_rad_s
  return (
    (cfg.handover_theta_rad, cfg.handover_theta_rad if t2 is None else t2),
    (cfg.handover_omega_rad_s, cfg.handover_omega_rad_s if w2 is None else w2),
  )


def region(cfg):
  """``in_region(obs) -> bool`` of a config's hand-over fields (``handover_theta_rad`` ...)."""
  lims = handover_limits(cfg)
  return lambda obs: in_catch_region(obs, *lims, cfg.handover_min_tip_m)


def with_catcher(env, catcher_policy, cfg):
  """``env`` with the frozen ``catcher_policy`` acting inside the config's region."""
  from brax.envs import base as brax_base

  class HandOver(brax_base.Wrapper):
    """The swing-up env with the frozen catcher acting inside its region."""

    def step(self, state, action):
      a_c, _ = catcher_policy(state.obs, jax.random.PRNGKey(0))
      use = in_catch_region(state.obs, *handover_limits(cfg), cfg.handover_min_tip_m)
      return self.env.step(state, jnp.where(use[..., None], a_c, action))

  return HandOver(env)
