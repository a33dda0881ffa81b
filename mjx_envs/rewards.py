"""Reward functions of the report's Table 2 (plus DMC's smooth swing-up reward).

Every function is pure: it takes a :class:`PoleState` of wrapped angles and
returns a dict of named terms. The reward is the *sum* of the terms, except
for ``dmc_smooth`` whose terms are *factors* (see ``COMBINE``). Angles are
always wrapped to (-pi, pi] before they enter a penalty, so a full turn of a
pole never inflates ``theta**2`` (report §2.4.5).
"""

from __future__ import annotations

from typing import Callable, Dict, NamedTuple

import jax
import jax.numpy as jnp


class PoleState(NamedTuple):
  """What a reward may look at. Angles wrapped, 0 = upright. Units SI.

  ``theta2`` is the second link's angle *relative to the first* (zeros for a
  single pole) and ``tip_height_m`` the pole tip's height above the cart's
  hinge (``y`` of Table 2).
  """

  x: jax.Array
  x_dot: jax.Array
  theta1: jax.Array
  theta1_dot: jax.Array
  theta2: jax.Array
  theta2_dot: jax.Array
  tip_height_m: jax.Array
  ctrl: jax.Array  # normalised action in [-1, 1], shape (1,)


def wrap_angle(theta: jax.Array) -> jax.Array:
  """Wrap to (-pi, pi] through atan2(sin, cos) (report §2.4.5)."""
  return jnp.arctan2(jnp.sin(theta), jnp.cos(theta))


Terms = Dict[str, jax.Array]


def balance(s: PoleState) -> Terms:
  """Table 2 row 1: ``1 - 0.6x^2 - 0.01θ^2 - 0.01ẋ^2 - 0.01θ̇^2``."""
  return {
      "alive": jnp.ones_like(s.x),
      "x": -0.6 * s.x**2,
      "theta": -0.01 * s.theta1**2,
      "x_dot": -0.01 * s.x_dot**2,
      "theta_dot": -0.01 * s.theta1_dot**2,
  }


def swingup_1(s: PoleState) -> Terms:
  """Table 2 row 2: ``2·exp(cos θ) - θ^2``."""
  return {
      "exp_cos": 2.0 * jnp.exp(jnp.cos(s.theta1)),
      "theta": -s.theta1**2,
  }


def swingup_2(s: PoleState) -> Terms:
  """Table 2 row 3: ``-0.2x^2 - 1.8θ^2 - 0.002θ̇^2``, -20 if |x| > 0.95, +3.5 if |θ| < 0.2."""
  return {
      "x": -0.2 * s.x**2,
      "theta": -1.8 * s.theta1**2,
      "theta_dot": -0.002 * s.theta1_dot**2,
      "rail": jnp.where(jnp.abs(s.x) > 0.95, -20.0, 0.0),
      "upright": jnp.where(jnp.abs(s.theta1) < 0.2, 3.5, 0.0),
  }


def swingup_1_rail(s: PoleState) -> Terms:
  """Table 2 row 2 with row 3's rail restriction: ``2·exp(cos θ) - θ^2``, -20 if |x| > 0.95.

  Not a row of its own: row 2 alone says nothing about the cart, and PPO
  trained on it swings up every time but drives the cart into the rail in
  most episodes (measured: 71 % of 200 Table 1 starts); row 3's -20 penalty
  near the rail is the report's own remedy for that.
  """
  return {
      "exp_cos": 2.0 * jnp.exp(jnp.cos(s.theta1)),
      "theta": -s.theta1**2,
      "rail": jnp.where(jnp.abs(s.x) > 0.95, -20.0, 0.0),
  }


def swingup_1_alive(s: PoleState) -> Terms:
  """Table 2 row 2 plus 10 per step: ``10 + 2·exp(cos θ) - θ^2`` (always > 0.866).

  Not a row of its own. With every step's reward positive, an episode that
  ends at the rail always loses reward, so the rail can be an end rule
  (``end_at_rail``) instead of a joint limit the learner bounces off; row 2
  as printed is negative when hanging, which makes ending early attractive.
  """
  return {
      "alive": 10.0 * jnp.ones_like(s.x),
      "exp_cos": 2.0 * jnp.exp(jnp.cos(s.theta1)),
      "theta": -s.theta1**2,
  }


def double_balance(s: PoleState) -> Terms:
  """Table 2 row 4: ``10 - 0.08x^2 - 10(y-2)^2 - 0.008θ̇1^2 - 0.04θ̇2^2``.

  Taken as printed. ``y`` can reach only 1.2 m here (Gymnasium's own reward
  has the same ``(y - 2)^2``), so the ``y`` term never reaches zero; it still
  grows monotonically with the tip height, which is what it is for.
  """
  return {
      "alive": 10.0 * jnp.ones_like(s.x),
      "x": -0.08 * s.x**2,
      "tip_height": -10.0 * (s.tip_height_m - 2.0) ** 2,
      "theta1_dot": -0.008 * s.theta1_dot**2,
      "theta2_dot": -0.04 * s.theta2_dot**2,
  }


def double_swingup_1(s: PoleState) -> Terms:
  """Table 2 row 5: -1 per step; the episode ends once y > 1.1 (see ``GOAL``)."""
  return {"time": -jnp.ones_like(s.x)}


def double_swingup_2(s: PoleState) -> Terms:
  """Table 2 row 6: ``-θ1^2 - (θ1+θ2)^2``, with θ1+θ2 wrapped as one angle."""
  return {
      "theta1": -s.theta1**2,
      "theta12": -wrap_angle(s.theta1 + s.theta2) ** 2,
  }


def _tolerance_gaussian(x: jax.Array, margin: float, value_at_margin: float = 0.1):
  """dm_control ``rewards.tolerance(x, bounds=(0, 0), margin, sigmoid='gaussian')``."""
  scale = jnp.sqrt(-2.0 * jnp.log(value_at_margin))
  d = x / margin
  return jnp.where(x == 0.0, 1.0, jnp.exp(-0.5 * (d * scale) ** 2))


def _tolerance_quadratic(x: jax.Array, margin: float):
  """dm_control ``tolerance(..., value_at_margin=0, sigmoid='quadratic')``."""
  d = x / margin
  return jnp.where(jnp.abs(d) < 1.0, 1.0 - d**2, 0.0)


def dmc_smooth(s: PoleState) -> Terms:
  """DMC cartpole's smooth reward: upright × centred × small control × small velocity.

  Each factor is in [0, 1] (so at most 1 per step, 1000 per 10 s episode):
  upright = (cos θ + 1)/2; centred = (1 + tol(x, margin 2))/2;
  small_control = (4 + tol_quad(u, margin 1))/5;
  small_velocity = (1 + tol(θ̇, margin 5))/2.
  """
  return {
      "upright": (jnp.cos(s.theta1) + 1.0) / 2.0,
      "centered": (1.0 + _tolerance_gaussian(s.x, 2.0)) / 2.0,
      "small_control": (4.0 + _tolerance_quadratic(s.ctrl[0], 1.0)) / 5.0,
      "small_velocity": (1.0 + _tolerance_gaussian(s.theta1_dot, 5.0)) / 2.0,
  }


RewardFn = Callable[[PoleState], Terms]

# name -> function, per pendulum family.
SINGLE: Dict[str, RewardFn] = {
    "balance": balance,
    "swingup_1": swingup_1,
    "swingup_2": swingup_2,
    "swingup_1_rail": swingup_1_rail,
    "swingup_1_alive": swingup_1_alive,
}
DOUBLE: Dict[str, RewardFn] = {
    "balance": double_balance,
    "swingup_1": double_swingup_1,
    "swingup_2": double_swingup_2,
}
DMC: Dict[str, RewardFn] = {"dmc_smooth": dmc_smooth}

# Rewards whose terms multiply instead of add.
PRODUCT = frozenset({"dmc_smooth"})

# Rewards that come with an end rule of their own: tip height (m) above which
# the episode ends (Table 2 row 5, "Stop if y > 1.1").
GOAL_TIP_HEIGHT_M = {("double", "swingup_1"): 1.1}


def combine(name: str, terms: Terms) -> jax.Array:
  vals = list(terms.values())
  out = vals[0]
  for v in vals[1:]:
    out = out * v if name in PRODUCT else out + v
  return out
