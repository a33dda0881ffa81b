"""Reward functions of the report's Table 2 (plus DMC's smooth swing-up reward).

Every function is pure: it takes a :class:`PoleState` of wrapped angles and
returns a dict of named terms. The reward is the *sum* of the terms, except
for ``dmc_smooth`` whose terms are *factors* (see ``COMBINE``). Angles are
always wrapped to (-pi, pi] before they enter a penalty, so a full turn of a
pole never inflates ``theta**2`` (report §2.4.5).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_envs import assets
from mjx_envs import geometry as geo
from mjx_envs import initial_states as inits
from mjx_envs.geometry import wrap_angle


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


Terms = dict[str, jax.Array]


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
    "theta": -(s.theta1**2),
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
  most episodes; row 3's -20 penalty near the rail is the report's own remedy
  for that (the runs: docs/cartpole_swingup_and_balance.md).
  """
  return {
    "exp_cos": 2.0 * jnp.exp(jnp.cos(s.theta1)),
    "theta": -(s.theta1**2),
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
    "theta": -(s.theta1**2),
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
    "theta1": -(s.theta1**2),
    "theta12": -(wrap_angle(s.theta1 + s.theta2) ** 2),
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


def combine(name: str, terms: Terms) -> jax.Array:
  vals = list(terms.values())
  out = vals[0]
  for v in vals[1:]:
    out = out * v if name in PRODUCT else out + v
  return out


# ---- double swing-up: bounded, smooth shaped rewards ----
def double_swingup_smooth(s: PoleState) -> Terms:
  """Shaped double swing-up reward, bounded in [-2.1, 1.5] per step (sum of the terms).

  With ``u1 = (1 + cos θ1)/2`` and ``u2 = (1 + cos(θ1+θ2))/2`` (each link's
  uprightness in [0, 1]):

  * ``upright = 0.5 (u1 + u2)/2`` (the normalised tip height / 2: a dense
    gradient for the swing from hanging);
  * ``top = (u1 u2)^4 (0.5 + 0.5 exp(-0.1 (ẋ² + θ̇1² + θ̇2²)))``: peaked at
    upright (0.82 at the test's 0.95 tip-height line, ~0 below horizontal),
    half of it only when still, so the learner settles instead of spinning;
  * ``x = -0.1 min(x², 1)``, ``ctrl = -0.01 u²``;
  * ``rail = -2 clip((|x| - 0.7)/0.25, 0, 1)``: a ramp to -2 (more than the
    best step's reward) before the ±1 m joint limit.
  """
  u1 = (1.0 + jnp.cos(s.theta1)) / 2.0
  u2 = (1.0 + jnp.cos(s.theta1 + s.theta2)) / 2.0
  still = jnp.exp(-0.1 * (s.x_dot**2 + s.theta1_dot**2 + s.theta2_dot**2))
  return {
    "upright": 0.25 * (u1 + u2),
    "top": (u1 * u2) ** 4 * (0.5 + 0.5 * still),
    "x": -0.1 * jnp.minimum(s.x**2, 1.0),
    "ctrl": -0.01 * s.ctrl[0] ** 2,
    "rail": -2.0 * jnp.clip((jnp.abs(s.x) - 0.7) / 0.25, 0.0, 1.0),
  }


def double_swingup_still(s: PoleState) -> Terms:
  """``swingup_smooth`` plus a spin penalty, bounded in [-3.11, 1.5] per step.

  ``spin = -min(0.002 (θ̇1² + (θ̇1+θ̇2)²), 1)`` (both links' absolute angular
  speeds). Why: trained on ``swingup_smooth`` alone, PPO's learner spins both
  links (about 15 rad/s; docs/double_swingup.md), which earns the upright
  term's average and a share of ``top``; with this term spinning at 15 rad/s
  scores below hanging still, while a 1-2 s swing-up costs little.
  """
  t = double_swingup_smooth(s)
  t["spin"] = -jnp.minimum(0.002 * (s.theta1_dot**2 + (s.theta1_dot + s.theta2_dot) ** 2), 1.0)
  return t


def double_swingup_still_alive(s: PoleState) -> Terms:
  """``swingup_still`` + 3.2 per step (so every step's reward is > 0, in [0.09, 4.7]).

  For training with the rail as an end rule: ``swingup_still`` alone can be
  negative (spin, rail ramp), and PPO on it learned to end episodes at the
  rail within a few steps (docs/double_swingup.md); with
  every step positive, ending early always loses reward (as ``swingup_1_alive``).
  """
  t = double_swingup_still(s)
  t["alive"] = 3.2 * jnp.ones_like(s.x)
  return t


# The double cart-pole's links, read from its MJCF.
DOUBLE_GEOMETRY = assets.pole_geometry("double_cartpole")
DOUBLE_UPRIGHT_ENERGY_J = DOUBLE_GEOMETRY.upright_energy_j  # both links up, still


def double_pole_energy(s: PoleState) -> jax.Array:
  """Mechanical energy of the two links in the cart's frame, J (0 = hinge height).

  Angular speeds are clipped to ±50 rad/s first: a diverging physics step
  can hand over huge finite speeds, whose squares overflow float32 and make
  the cross term inf - inf = NaN (seen: PPO's losses went NaN within 2 M
  steps); 50 rad/s is far above any swing-up's speeds.
  """
  w1 = jnp.clip(s.theta1_dot, -50.0, 50.0)
  phi = jnp.clip(s.theta1_dot + s.theta2_dot, -50.0, 50.0)  # link 2's absolute angular speed
  return geo.link_energy(DOUBLE_GEOMETRY, s.theta1, s.theta2, w1, phi)


def double_swingup_energy_alive(s: PoleState) -> Terms:
  """``swingup_still`` + energy shaping + 4.2 per step; every step in [0.09, 5.7].

  ``energy = -0.5 min(|E - E_up| / E_up, 2)`` with E the links' energy in
  the cart frame and E_up = 49.4 J that of both links upright and still:
  -1 hanging still, 0 on the energy level of the upright rest, so pumping
  energy in is rewarded all the way up and arriving fast is not (the classic
  energy-based swing-up, as a reward: the learner sees only observations).
  """
  t = double_swingup_still(s)
  e = double_pole_energy(s)
  t["energy"] = -0.5 * jnp.minimum(jnp.abs(e - DOUBLE_UPRIGHT_ENERGY_J) / DOUBLE_UPRIGHT_ENERGY_J, 2.0)
  t["alive"] = 4.2 * jnp.ones_like(s.x)
  return t


def double_swingup_catch_alive(s: PoleState) -> Terms:
  """Energy shaping with a dominant catch term, no spin penalty; every step in [1.09, 7.7].

  ``swingup_smooth``'s terms with ``top`` weighted 3, plus ``energy`` (as in
  ``swingup_energy_alive``) and 4.2 per step. Why: with ``swingup_still_alive``
  and starts on the way up (``reversed_fall``), PPO learned to brake the links to
  hanging still (docs/double_swingup.md): braking removed the spin penalty and the catch paid too little to be worth
  learning. Here hanging still scores 4.2 - 1 (energy) and a swing on the
  upright energy level about 4.5, while upright and still scores 7.7, so
  catching is the one way up. Spinning faster than the upright energy allows is
  penalised by the energy term itself, so the spin term is dropped.
  """
  t = double_swingup_smooth(s)
  t["top"] = 3.0 * t["top"]
  e = double_pole_energy(s)
  t["energy"] = -0.5 * jnp.minimum(jnp.abs(e - DOUBLE_UPRIGHT_ENERGY_J) / DOUBLE_UPRIGHT_ENERGY_J, 2.0)
  t["alive"] = 4.2 * jnp.ones_like(s.x)
  return t


# ---- pay the thrower for arriving in a catchable shape ----
# Scales of the distance to the reversed-fall bank, per state entry
# (x, θ1, θ2, ẋ, θ̇1, θ̇2): the cart's position is left out (a catch can start
# anywhere on the rail), angles in 0.25 rad, speeds in 1 m/s and 1.5 rad/s.
MANIFOLD_SCALE = (0.0, 0.25, 0.25, 1.0, 1.5, 1.5)
MANIFOLD_BANK_SIZE = 2048
_MANIFOLD_BANK = {}


def manifold_bank(n: int = MANIFOLD_BANK_SIZE, seed: int = 0):
  """``n`` rows of the ``reversed_fall`` start bank (numpy, float32, drawn without
  replacement, seeded): the states from which the unforced poles coast up to near
  upright. Built once per process."""
  if (n, seed) not in _MANIFOLD_BANK:
    rows = inits.DOUBLE["reversed_fall"].bank()
    idx = np.random.default_rng(seed).choice(len(rows), size=min(n, len(rows)), replace=False)
    _MANIFOLD_BANK[(n, seed)] = rows[np.sort(idx)]
  return _MANIFOLD_BANK[(n, seed)]


def manifold_distance2(s: PoleState, bank) -> jax.Array:
  """Squared scaled distance from ``s`` to the nearest row of ``bank (N, 6)``;
  angle differences wrapped, entries scaled by ``MANIFOLD_SCALE`` (scale 0: left out)."""
  b = jnp.asarray(bank)
  own = (s.x, s.theta1, s.theta2, s.x_dot, s.theta1_dot, s.theta2_dot)
  d2 = jnp.zeros(b.shape[:1], jnp.float32)
  for i, (v, sc) in enumerate(zip(own, MANIFOLD_SCALE)):
    if sc == 0.0:
      continue
    diff = b[:, i] - v
    if i in (1, 2):  # both wrapped to (-π, π]: the difference is in (-2π, 2π)
      # (not wrap_angle: atan2/sin/cos over the whole bank make the env step 9.6x slower,
      # rounding 1.19x; bench/reward_cost.py, BENCHMARKS.md)
      diff = diff - (2 * jnp.pi) * jnp.round(diff / (2 * jnp.pi))
    d2 = d2 + (diff / sc) ** 2
  return jnp.min(d2)


def double_swingup_manifold_alive(s: PoleState) -> Terms:
  """``swingup_catch_alive`` + a reward for being on a reversed passive fall; every step in [1.09, 9.7].

  ``manifold = 2 exp(-d²/2) (1 + y/1.2)/2`` with ``d`` the scaled distance
  (:func:`manifold_distance2`) to the nearest of 2048 ``reversed_fall`` states
  and ``y`` the tip height: the states from which the unforced poles coast up
  to the top, worth more the higher they are. Why (docs/double_swingup.md):
  with the energy and ``top`` terms alone, PPO's swing-up brings the links over
  the top nearly aligned and fast (|θ̇1| 3.6 rad/s at the 1.08 m pass) and a
  catcher holds none of those passes, while it holds 98 % of the
  reversed-fall states above 1.08 m (``arrival``). The energy term cannot tell
  the two apart (the fast passes are ~18 % above the upright energy, a 0.09
  penalty); this term pays for the shape of a catchable arrival all the way up.
  """
  t = double_swingup_catch_alive(s)
  d2 = manifold_distance2(s, manifold_bank())
  t["manifold"] = 2.0 * jnp.exp(-0.5 * d2) * (1.0 + s.tip_height_m / DOUBLE_GEOMETRY.max_tip_m) / 2.0
  return t


def double_swingup_top_alive(s: PoleState) -> Terms:
  """Only the catch pays: ``2.2 + 3 top`` with ``swingup_smooth``'s cart terms; every step in [0.09, 5.2].

  No energy or height shaping. For a reverse curriculum (starts on the way up,
  ``reversed_fall``, ``reversed_swingdown``), where the starts, not the reward,
  bring the learner near success. Why (docs/double_swingup.md): with
  ``swingup_catch_alive``'s dense terms a thrower from ``reversed_fall`` starts
  kept swinging through the top (composite held 26 % of them, 100 % of the
  ``arrival`` starts just above): the shaping paid for the swing, not the catch.
  """
  t = double_swingup_smooth(s)
  del t["upright"]
  t["top"] = 3.0 * t["top"]
  t["alive"] = 2.2 * jnp.ones_like(s.x)
  return t


RewardFn = Callable[[PoleState], Terms]

# ---- the registry: name -> reward function, one literal table per pendulum family ----
SINGLE: dict[str, RewardFn] = {
  "balance": balance,
  "swingup_1": swingup_1,
  "swingup_2": swingup_2,
  "swingup_1_rail": swingup_1_rail,
  "swingup_1_alive": swingup_1_alive,
}
DOUBLE: dict[str, RewardFn] = {
  "balance": double_balance,
  "swingup_1": double_swingup_1,
  "swingup_2": double_swingup_2,
  "swingup_smooth": double_swingup_smooth,
  "swingup_still": double_swingup_still,
  "swingup_still_alive": double_swingup_still_alive,
  "swingup_energy_alive": double_swingup_energy_alive,
  "swingup_catch_alive": double_swingup_catch_alive,
  "swingup_manifold_alive": double_swingup_manifold_alive,
  "swingup_top_alive": double_swingup_top_alive,
}
DMC: dict[str, RewardFn] = {"dmc_smooth": dmc_smooth}

# pendulum family (``CartPoleConfig.family()``) -> its rewards
BY_FAMILY: dict[str, dict[str, RewardFn]] = {"single": SINGLE, "double": DOUBLE, "dmc": DMC}

# Rewards whose terms multiply instead of add (see ``combine``).
PRODUCT = frozenset({"dmc_smooth"})

# Rewards that come with an end rule of their own: tip height (m) above which
# the episode ends (Table 2 row 5, "Stop if y > 1.1").
GOAL_TIP_HEIGHT_M = {("double", "swingup_1"): 1.1}
