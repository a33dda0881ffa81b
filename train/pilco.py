"""Model-based double swing-up: ``python -m train.pilco --env double_cartpole_swingup``.

The report's §2.7.1 route (Fig. 9), made to work: a Flax MLP dynamics model
(:mod:`models.dynamics`, hidden 128 and 64, Adam 1e-3, 2000 iterations,
2×10⁵ random state-action samples labelled by one vmapped MJX step) and a
feedback controller optimised *through* it, PILCO-style (Deisenroth &
Rasmussen 2011): the cost of a batch of model rollouts from hanging starts
is differentiated with respect to the policy parameters (backpropagation
through time), with a known cost (PILCO's saturating cost on the tip's
distance from upright, or Table 2 row 6) instead of the report's learned
reward. The loop is PILCO's: collect a trial on the real system → refit the
model → improve the policy, counting the seconds of interaction data used
beyond the initial random set.

Default controller (``controller='trajopt'``, the one that works): an
open-loop swing-up from hanging rest optimised through the learned model
(:mod:`models.trajopt`: Adam on a squashed action sequence, vmapped restarts
from random sine warm starts, smooth cost on the height deficit, final cost
= the balancer's LQR cost-to-go), tracked by a time-varying LQR from the
model's Jacobians along it. The tracker is time-free — it uses the nominal
step whose state is nearest to the current one — so it is an observation
policy; an LQR balancer takes over near upright. Each loop iteration
re-optimises on the refit model, warm-started by the last nominal.

The other controller (``controller='policy'``; it held no hanging start, see
docs/pilco_model_based.md) is an observation policy that :mod:`train.evaluate` runs as
it is: a small MLP on the observation swings the poles up, and a linear
quadratic regulator (LQR), from the learned model linearised at upright,
takes over inside its basin (``e' P e < lqr_switch``, ``P`` the Riccati
solution). The hand-over is part of the optimised policy: model rollouts
run the same switched controller, so the swing-up learns to deliver the
poles into the LQR's basin.

State ``s = (x, θ1, θ2, ẋ, θ̇1, θ̇2)`` = ``concat(qpos, qvel)`` of the env
(angles raw, 0 = upright, θ2 relative to link 1); the env's observation
``[x, ẋ, θ1, θ̇1, θ2, θ̇2, sin θ1, cos θ1, sin θ2, cos θ2, y]`` is a function of it
(:func:`obs_from_state`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

import mjx_envs
import train  # noqa: F401  (GL backend before mujoco)
from mjx_envs import geometry
from models import dynamics as dyn
from models import trajopt as to
from toolkit import io as run_io
from train import rollout as rollout_lib
from train import run_config

N_STATE = 6
ANGLE_DIMS = (1, 2)


@dataclasses.dataclass(frozen=True)
class PILCOConfig(run_config.RunConfig):
  """Model-based swing-up run (collect → fit → improve). Every field is a CLI flag."""

  RETIRED: ClassVar[tuple[str, ...]] = ("resume", "episode_seconds")

  env: str = run_config.default("env", "double_cartpole_swingup", note="only the double cart-pole swing-up")
  eval_episodes: int = run_config.default("eval_episodes", 100, note="hanging starts")
  init: str | None = run_config.default(
    "init",
    "swingup_noise",
    note="saved with the run: train.evaluate's default starts; trials start hanging with start_noise_rad",
  )
  reward: str | None = run_config.default("reward", None, note="logged for the trials")

  # --- initial random data and the model
  random_samples: int = dataclasses.field(
    default=200_000,
    metadata={
      "help": "random (state, action) samples labelled by one MJX step (report: 2e5); not counted as interaction"
    },
  )
  random_x_m: float = dataclasses.field(default=0.9, metadata={"help": "random states: cart position U(-r, r), m"})
  random_xdot: float = dataclasses.field(default=3.0, metadata={"help": "random states: cart speed U(-r, r), m/s"})
  random_th1dot: float = dataclasses.field(
    default=10.0, metadata={"help": "random states: link-1 rate U(-r, r), rad/s"}
  )
  random_th2dot: float = dataclasses.field(
    default=15.0, metadata={"help": "random states: link-2 relative rate U(-r, r), rad/s"}
  )
  model_hidden: tuple[int, ...] = dataclasses.field(
    default=(128, 64), metadata={"help": "dynamics MLP hidden widths (report: 128,64)"}
  )
  model_lr: float = dataclasses.field(default=1e-3, metadata={"help": "dynamics Adam learning rate (report: 1e-3)"})
  model_iterations: int = dataclasses.field(
    default=2000, metadata={"help": "dynamics gradient steps of the first fit (report: 2000)"}
  )
  model_refit_iterations: int = dataclasses.field(
    default=3000,
    metadata={
      "help": "dynamics gradient steps of each refit after a trial (continues from the last fit; 500 measured too few"
      " for the trajopt loop)"
    },
  )
  model_batch: int = dataclasses.field(default=1024, metadata={"help": "transitions per dynamics gradient step"})
  ensemble_size: int = dataclasses.field(
    default=3,
    metadata={
      "help": "dynamics ensemble members (1 = the report's single MLP; the trajectory optimisation uses the members' "
      "mean)"
    },
  )
  trial_weight: float = dataclasses.field(
    default=0.5,
    metadata={"help": "share of each dynamics minibatch drawn from trial (on-policy) data, once there is some, [0, 1)"},
  )
  # --- the controller
  swing_max_action: float = dataclasses.field(
    default=0.3,
    metadata={"help": "largest |action| of the swing-up MLP (1 = the motor's 500 N); the LQR may use the full range"},
  )
  policy_hidden: tuple[int, ...] = dataclasses.field(
    default=(64, 64), metadata={"help": "swing-up policy MLP hidden widths"}
  )
  cost: str = dataclasses.field(
    default="saturating",
    metadata={
      "help": "'saturating' (PILCO: 1 - exp(-d²/2σ²), d the tip's distance from upright) or 'table2_row6' (θ1² + "
      "(θ1+θ2)²)"
    },
  )
  cost_width_m: float = dataclasses.field(default=1.0, metadata={"help": "σ of the saturating cost, m"})
  # The cart terms keep the trajopt loop's swing-ups off the rail: with weaker terms the
  # failures were at the rail (docs/pilco_model_based.md).
  cost_x: float = dataclasses.field(default=0.2, metadata={"help": "weight of x² (cart off centre) in the cost"})
  cost_action: float = dataclasses.field(default=0.01, metadata={"help": "weight of a² in the cost"})
  rail_soft_m: float = dataclasses.field(
    default=0.5,
    metadata={
      "help": "|x| beyond which the cost adds cost_rail·(1 - exp(-100·(|x| - r)²)) (keeps the cart off the rail stop "
      "at 1 m)"
    },
  )
  cost_rail: float = dataclasses.field(
    default=5.0, metadata={"help": "weight of the (saturating) rail term of the cost"}
  )
  horizon_s: float = dataclasses.field(default=3.0, metadata={"help": "model-rollout horizon of the policy search, s"})
  policy_batch: int = dataclasses.field(
    default=96, metadata={"help": "model rollouts per policy gradient step (split over ensemble members)"}
  )
  policy_steps: int = dataclasses.field(default=300, metadata={"help": "policy gradient steps per loop iteration"})
  policy_first_steps: int = dataclasses.field(
    default=1500, metadata={"help": "policy gradient steps of the first iteration"}
  )
  policy_lr: float = dataclasses.field(default=1e-3, metadata={"help": "policy Adam learning rate"})
  grad_clip: float = dataclasses.field(default=1.0, metadata={"help": "global gradient-norm clip of the policy search"})
  start_noise_rad: float = dataclasses.field(
    default=0.1, metadata={"help": "policy-search starts: hanging, θ1 and θ2 each U(-r, r) (the eval's swingup_noise)"}
  )
  lqr_model: str = dataclasses.field(
    default="mjx",
    metadata={"help": "linearisation the LQR uses: 'learned' (the dynamics model) or 'mjx' (the true MJX step)"},
  )
  lqr_q: tuple[float, ...] = dataclasses.field(
    default=(1.0, 10.0, 10.0, 0.1, 0.1, 0.1), metadata={"help": "LQR state weights on (x, θ1, θ2, ẋ, θ̇1, θ̇2)"}
  )
  lqr_r: float = dataclasses.field(default=1.0, metadata={"help": "LQR action weight (action in [-1, 1])"})
  lqr_switch: float = dataclasses.field(
    default=10.0, metadata={"help": "hand over to the LQR when e' P e < this (P: the LQR's Riccati matrix)"}
  )
  # --- the trajectory-optimisation controller (controller='trajopt')
  controller: str = dataclasses.field(
    default="trajopt",
    metadata={
      "help": "'trajopt' (open-loop swing-up optimised through the model + TVLQR tracking, nearest-state indexed, + "
      "LQR) or 'policy' (swing-up MLP by policy search)"
    },
  )
  traj_seconds: float = dataclasses.field(
    default=3.0, metadata={"help": "length of the optimised swing-up (nominal), s"}
  )
  traj_restarts: int = dataclasses.field(
    default=16,
    metadata={
      "help": "vmapped restarts of the trajectory optimisation (random sine warm starts; after the first trial half "
      "of them start from the last nominal)"
    },
  )
  traj_iterations: int = dataclasses.field(
    default=600, metadata={"help": "Adam steps of the first trajectory optimisation"}
  )
  traj_reopt_iterations: int = dataclasses.field(
    default=300, metadata={"help": "Adam steps of each re-optimisation after a refit"}
  )
  traj_lr: float = dataclasses.field(
    default=0.05,
    metadata={"help": "Adam learning rate of the trajectory optimisation (on atanh(u/u_max); cosine decay to 5 %)"},
  )
  traj_max_action: float = dataclasses.field(
    default=0.5, metadata={"help": "largest |action| of the nominal (1 = 500 N); TVLQR feedback may use the full range"}
  )
  traj_reopt_lr: float = dataclasses.field(
    default=0.02,
    metadata={"help": "Adam learning rate of each re-optimisation (warm-started from the last trial's actions)"},
  )
  traj_bias_correction: bool = dataclasses.field(
    default=False,
    metadata={
      "help": "re-optimise on the model corrected along the last real trial (time-indexed bias s_real' - f(s_real, "
      "a_real), Abbeel et al. 2006), from that trial's start and actions (measured worse: off by default)"
    },
  )
  traj_terminal_weight: float = dataclasses.field(
    default=1.0, metadata={"help": "weight of e'Pe (the LQR's cost-to-go) at the end of the nominal"}
  )
  track_scale: tuple[float, ...] = dataclasses.field(
    default=(0.2, 0.2, 0.2, 1.0, 2.0, 3.0),
    metadata={"help": "state scales of the nearest-nominal-step metric on (x, θ1, θ2, ẋ, θ̇1, θ̇2)"},
  )
  track_library: bool = dataclasses.field(
    default=False,
    metadata={
      "help": "also optimise nominals from the 8 hanging starts offset by ±start_noise_rad / 0 in (θ1, θ2) "
      "(warm-started by the main nominal) and track the nearest step of any of them"
    },
  )
  track_temperature: float = dataclasses.field(
    default=0.0,
    metadata={
      "help": "0: track the nearest nominal step; > 0: blend every step's TVLQR action, weights softmax(-(d - "
      "d_min)/T) of the weighted squared distance d"
    },
  )
  track_window: int = dataclasses.field(
    default=1,
    metadata={
      "help": "search the nominal step only within ±track_window control steps of the time since the start (the "
      "controller counts its steps; past the nominal's end, all steps); -1: the nearest step of the whole "
      "nominal (time-free)"
    },
  )
  track_tail_steps: int = dataclasses.field(
    default=20, metadata={"help": "upright-rest steps (u = 0, LQR gain) appended to the nominal"}
  )
  # --- the loop
  iterations: int = dataclasses.field(default=20, metadata={"help": "most collect → fit → improve iterations"})
  trial_seconds: float = dataclasses.field(
    default=5.0, metadata={"help": "seconds of real interaction per trial (PILCO's double pendulum: 5 s)"}
  )
  max_interaction_s: float = dataclasses.field(
    default=100.0, metadata={"help": "budget of real interaction beyond the random set, s"}
  )
  stop_after_successes: int = dataclasses.field(
    default=8,
    metadata={
      "help": "stop once this many consecutive trials end upright (tip > 0.95 max for their last second); with "
      "freeze_on_success and verify_starts='box': one random start, then 7 of the start square's corners and "
      "edges. If the budget ends first, the controller of the longest streak is returned"
    },
  )
  verify_starts: str = dataclasses.field(
    default="box",
    metadata={
      "help": "starts of the trials that re-test a controller (freeze_on_success): 'box' = the corners, then the edge"
      " midpoints, of the ±start_noise_rad square in (θ1, θ2); 'random' = uniform like the first trial"
    },
  )
  freeze_on_success: bool = dataclasses.field(
    default=True,
    metadata={
      "help": "after a trial that ends upright, keep the same controller for the next trial (the model is still "
      "refit); so the stop rule's streak is of one controller on that many starts (verify_starts). False: "
      "re-optimise after every trial"
    },
  )
  # --- final evaluation
  hold_seconds: float = dataclasses.field(
    default=20.0, metadata={"help": "the hold test: upright (tip > 0.95 max) for at least this long, s"}
  )
  upper_bound: bool = dataclasses.field(
    default=True,
    metadata={
      "help": "also optimise the same controller through the true MJX dynamics and evaluate it (the upper bound)"
    },
  )
  upper_bound_steps: int = dataclasses.field(
    default=1500, metadata={"help": "policy gradient steps of the upper-bound search through MJX"}
  )

  def validate(self) -> PILCOConfig:
    c = self
    if c.env != "double_cartpole_swingup":
      if c.env not in mjx_envs.names():
        raise ValueError(f"env={c.env!r}: unknown; valid names: {', '.join(mjx_envs.names())}")
      raise ValueError(f"env={c.env!r}: train.pilco supports only 'double_cartpole_swingup'")
    c.validate_run()
    ints = (
      "random_samples",
      "model_iterations",
      "model_batch",
      "ensemble_size",
      "policy_batch",
      "policy_first_steps",
      "iterations",
      "stop_after_successes",
      "eval_episodes",
      "upper_bound_steps",
      "traj_restarts",
      "traj_iterations",
    )
    for k in ints:
      v = getattr(c, k)
      if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
        raise ValueError(f"{k}={v!r}: expected an integer >= 1")
    for k in ("model_refit_iterations", "policy_steps", "traj_reopt_iterations", "track_tail_steps"):
      v = getattr(c, k)
      if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
        raise ValueError(f"{k}={v!r}: expected an integer >= 0")
    pos = (
      "random_x_m",
      "random_xdot",
      "random_th1dot",
      "random_th2dot",
      "model_lr",
      "cost_width_m",
      "horizon_s",
      "policy_lr",
      "grad_clip",
      "lqr_r",
      "lqr_switch",
      "trial_seconds",
      "max_interaction_s",
      "hold_seconds",
      "swing_max_action",
      "traj_seconds",
      "traj_lr",
      "traj_reopt_lr",
      "traj_max_action",
    )
    for k in pos:
      v = getattr(c, k)
      if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
        raise ValueError(f"{k}={v!r}: expected a number > 0")
    for k in ("cost_x", "cost_action", "cost_rail", "start_noise_rad", "traj_terminal_weight", "track_temperature"):
      v = getattr(c, k)
      if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise ValueError(f"{k}={v!r}: expected a number >= 0")
    if not 0 <= c.trial_weight < 1:
      raise ValueError(f"trial_weight={c.trial_weight}: expected in [0, 1)")
    if not 0 < c.rail_soft_m < 1:
      raise ValueError(f"rail_soft_m={c.rail_soft_m}: expected in (0, 1) m (the rail stop is at 1 m)")
    if not c.random_x_m < 1:
      raise ValueError(f"random_x_m={c.random_x_m}: expected < 1 m (the rail stop)")
    if c.cost not in COSTS:
      raise ValueError(f"cost={c.cost!r}: expected one of {sorted(COSTS)}")
    if not (isinstance(c.track_window, int) and not isinstance(c.track_window, bool) and c.track_window >= -1):
      raise ValueError(f"track_window={c.track_window!r}: expected an integer >= 0, or -1 (time-free)")
    if c.verify_starts not in ("box", "random"):
      raise ValueError(f"verify_starts={c.verify_starts!r}: expected 'box' or 'random'")
    if c.controller not in ("trajopt", "policy"):
      raise ValueError(f"controller={c.controller!r}: expected 'trajopt' or 'policy'")
    if not c.traj_max_action <= 1:
      raise ValueError(f"traj_max_action={c.traj_max_action}: expected in (0, 1]")
    if c.traj_seconds < 0.05:
      raise ValueError(f"traj_seconds={c.traj_seconds}: expected at least one 0.05 s control step")
    if len(c.track_scale) != N_STATE or any(not v > 0 for v in c.track_scale):
      raise ValueError(f"track_scale={c.track_scale!r}: expected {N_STATE} scales > 0")
    if c.lqr_model not in ("learned", "mjx"):
      raise ValueError(f"lqr_model={c.lqr_model!r}: expected 'learned' or 'mjx'")
    if len(c.lqr_q) != N_STATE or any(not q >= 0 for q in c.lqr_q):
      raise ValueError(f"lqr_q={c.lqr_q!r}: expected {N_STATE} weights >= 0")
    for k in ("model_hidden", "policy_hidden"):
      v = getattr(c, k)
      if not (v and all(isinstance(h, int) and h >= 1 for h in v)):
        raise ValueError(f"{k}={v!r}: expected comma-separated widths >= 1")
    if c.eval_seconds is not None and not c.eval_seconds >= 5.0:
      raise ValueError(f"eval_seconds={c.eval_seconds}: expected >= 5 s (the final-5 s success rule)")
    if c.horizon_s < 0.05:
      raise ValueError(f"horizon_s={c.horizon_s}: expected at least one 0.05 s control step")
    try:
      over = {k: v for k, v in (("init", c.init), ("reward", c.reward)) if v is not None}
      dataclasses.replace(mjx_envs.default_config(c.env), **over).validate()
      if c.eval_init is not None:
        dataclasses.replace(mjx_envs.default_config(c.env), init=c.eval_init).validate()
    except ValueError as e:
      raise ValueError(f"env overrides: {e}") from None
    return self

  def dynamics_config(self) -> dyn.DynamicsConfig:
    return dyn.DynamicsConfig(
      hidden=tuple(self.model_hidden),
      learning_rate=self.model_lr,
      iterations=self.model_iterations,
      batch_size=self.model_batch,
      ensemble_size=self.ensemble_size,
      angle_dims=ANGLE_DIMS,
    )


CONFIG_CLS = PILCOConfig


def defaults_for(env: str) -> PILCOConfig:
  return PILCOConfig(env=env)


# ---- state <-> observation ----------------------------------------------
def Geometry(env) -> geometry.PoleGeometry:
  """The env's link geometry (from its MJCF), for the tip and the cost."""
  return env.geometry


wrap = geometry.wrap_angle


def obs_from_state(geom: Geometry, s: jax.Array) -> jax.Array:
  """The env's observation (CartPole._obs, double) of state ``s`` (6,) -> (11,)."""
  x, t1, t2, xd, t1d, t2d = (s[i] for i in range(6))
  w1, w2 = wrap(t1), wrap(t2)
  y = geometry.tip_height(s[:3], geom)
  return jnp.stack([x, xd, w1, t1d, w2, t2d, jnp.sin(w1), jnp.cos(w1), jnp.sin(w2), jnp.cos(w2), y])


def state_from_obs(obs: jax.Array) -> jax.Array:
  """(x, θ1, θ2, ẋ, θ̇1, θ̇2) with wrapped angles from an observation (11,)."""
  return jnp.stack([obs[0], obs[2], obs[4], obs[1], obs[3], obs[5]])


# ---- the controller ------------------------------------------------------
class PolicyMLP(nn.Module):
  hidden: tuple[int, ...]

  @nn.compact
  def __call__(self, f):
    for h in self.hidden:
      f = nn.tanh(nn.Dense(h)(f))
    return nn.Dense(1, kernel_init=nn.initializers.normal(1e-2))(f)


# fixed input scaling of the policy features (obs units -> O(1))
_OBS_SCALE = np.array([1.0, 3.0, 1.0, 10.0, 1.0, 15.0, 1.0, 1.0, 1.0, 1.0, 1.2], np.float32)


def swing_action(cfg: PILCOConfig, p_swing, obs: jax.Array) -> jax.Array:
  f = obs / _OBS_SCALE
  return cfg.swing_max_action * jnp.tanh(PolicyMLP(tuple(cfg.policy_hidden)).apply(p_swing, f))


TRACK_KEYS = ("S", "U", "Kt", "K", "P")
POLICY_KEYS = ("swing", "K", "P")


def controller_params(params: dict) -> dict:
  """The controller's own arrays of a params/checkpoint dict (trajopt or policy).

  ``phase`` (each nominal row's step; checkpoints before the windowed lookup
  lack it and track time-free)."""
  keys = TRACK_KEYS + (("phase",) if "phase" in params else ()) if "U" in params else POLICY_KEYS
  return {k: params[k] for k in keys}


def uses_time(cfg: PILCOConfig, params: dict) -> bool:
  """The controller needs the control steps since the start (windowed tracking lookup)."""
  return "U" in params and "phase" in params and cfg.track_window >= 0


def act(cfg: PILCOConfig, params: dict, obs: jax.Array, t: jax.Array | None = None) -> jax.Array:
  """Action in [-1, 1], shape (1,): LQR inside its basin; outside it the
  swing-up MLP (``params`` with "swing") or TVLQR tracking of the nearest
  nominal step (``params`` with "S", "U", "Kt": :func:`models.trajopt.tracking_action`),
  searched within ±``track_window`` steps of ``t`` (control steps since the
  start) when given, else over the whole nominal."""
  e = state_from_obs(obs)
  u_lqr = jnp.clip(-params["K"] @ e, -1.0, 1.0)
  near = e @ params["P"] @ e < cfg.lqr_switch
  if "U" in params:
    w = 1.0 / jnp.asarray(cfg.track_scale, jnp.float32) ** 2
    timed = t is not None and uses_time(cfg, params)
    u_far = jnp.clip(
      to.tracking_action(
        params["S"],
        params["U"],
        params["Kt"],
        e,
        w,
        ANGLE_DIMS,
        cfg.track_temperature,
        phase=params.get("phase"),
        t=t if timed else None,
        window=cfg.track_window if timed else -1,
      ),
      -1.0,
      1.0,
    )
  else:
    u_far = swing_action(cfg, params["swing"], obs)
  return jnp.where(near, u_lqr, u_far)


def make_policy(cfg, obs_size: int, act_size: int, params, deterministic: bool = True):
  """``policy(obs, key) -> (action, {})`` for :mod:`train.evaluate`.

  The windowed tracking controller counts its control steps: the policy then
  also has ``init_carry`` (step 0) and ``step(obs, key, carry) -> (action,
  {}, carry)``, which train.evaluate's rollouts use (a policy with state, as
  in :func:`train.evaluate.policy_step`); called as ``policy(obs, key)``
  alone it tracks time-free.
  """
  del deterministic  # the controller is deterministic
  if obs_size != 11 or act_size != 1:
    raise ValueError(f"obs_size={obs_size}, act_size={act_size}: expected the double cart-pole's 11 and 1")
  pol = controller_params(restore_params(params))

  def policy(obs, key):
    del key
    return act(cfg, pol, obs), {}

  if uses_time(cfg, pol):

    def step(obs, key, t):
      del key
      return act(cfg, pol, obs, t), {}, t + 1

    policy.init_carry = jnp.int32(0)
    policy.step = step
  return policy


def restore_params(raw: Any) -> dict:
  """Checkpoint pytree -> params with jnp arrays (orbax gives NumPy arrays)."""
  return jax.tree.map(jnp.asarray, dict(raw))


def init_swing(cfg: PILCOConfig, key: jax.Array):
  return PolicyMLP(tuple(cfg.policy_hidden)).init(key, jnp.zeros((11,), jnp.float32))


# ---- LQR -----------------------------------------------------------------
def lqr(A: np.ndarray, B: np.ndarray, q, r: float) -> tuple[np.ndarray, np.ndarray]:
  """Discrete-time LQR: (K (1, n), P (n, n)) with u = -K e."""
  import scipy.linalg

  Q = np.diag(np.asarray(q, np.float64))
  R = np.array([[float(r)]])
  A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
  P = scipy.linalg.solve_discrete_are(A, B, Q, R)
  K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
  return K.astype(np.float32), P.astype(np.float32)


def linearise(step_fn: Callable, n_state: int = N_STATE) -> tuple[np.ndarray, np.ndarray]:
  """(A, B) = Jacobians of ``step_fn(s, a)`` at upright rest, s = 0, a = 0."""
  s0, a0 = jnp.zeros((n_state,), jnp.float32), jnp.zeros((1,), jnp.float32)
  A, B = jax.jacobian(step_fn, argnums=(0, 1))(s0, a0)
  return np.asarray(A), np.asarray(B)


# ---- true dynamics (MJX) -------------------------------------------------
def mjx_step_fn(env) -> Callable:
  """s (6,), a (1,) -> s' (6,): one env control step of the real (MJX) system."""

  def f(s, a):
    st = env.step(env.reset_to(s[:3], s[3:]), a)
    return jnp.concatenate([st.data.qpos, st.data.qvel])

  return f


def random_states(cfg: PILCOConfig, key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
  """n random states (uniform box, angles over a full turn) and actions U(-1, 1)."""
  hi = jnp.array([cfg.random_x_m, math.pi, math.pi, cfg.random_xdot, cfg.random_th1dot, cfg.random_th2dot], jnp.float32)
  k1, k2 = jax.random.split(key)
  s = jax.random.uniform(k1, (n, N_STATE), jnp.float32, -1.0, 1.0) * hi
  a = jax.random.uniform(k2, (n, 1), jnp.float32, -1.0, 1.0)
  return s, a


def random_transitions(cfg: PILCOConfig, env, key: jax.Array, n: int):
  """(s, a, s') for n random (state, action) pairs, labelled by one vmapped MJX step."""
  s, a = random_states(cfg, key, n)
  s2 = jax.jit(jax.vmap(mjx_step_fn(env)))(s, a)
  return s, a, s2


def rollout_real(env, cfg: PILCOConfig, params: dict, s0: jax.Array, n_steps: int):
  """Run the controller on the real env from states ``s0`` (B, 6) for n_steps.

  Returns states (B, n_steps + 1, 6) and actions (B, n_steps, 1).
  """
  geom = Geometry(env)

  def one(pol, s):
    st = env.reset_to(s[:3], s[3:])

    def body(st, t):
      a = act(cfg, pol, obs_from_state(geom, jnp.concatenate([st.data.qpos, st.data.qvel])), t)
      st = env.step(st, a)
      return st, (jnp.concatenate([st.data.qpos, st.data.qvel]), a)

    _, (S, A) = jax.lax.scan(body, st, jnp.arange(n_steps, dtype=jnp.int32))
    return jnp.concatenate([s[None], S]), A

  fn = _jit_cache(("real", id(env), cfg, n_steps), lambda: jax.jit(jax.vmap(one, in_axes=(None, 0))))
  return fn(controller_params(params), s0)


_JITS: dict[Any, Any] = {}


def _jit_cache(key, build):
  if key not in _JITS:
    _JITS[key] = build()
  return _JITS[key]


def hanging_starts(key: jax.Array, n: int, noise_rad: float) -> jax.Array:
  """n hanging, still starts, θ1 = -π + U(-r, r), θ2 = U(-r, r) (as swingup_noise)."""
  u = jax.random.uniform(key, (n, 2), jnp.float32, -1.0, 1.0) * noise_rad
  z = jnp.zeros((n,), jnp.float32)
  return jnp.stack([z, -math.pi + u[:, 0], u[:, 1], z, z, z], axis=1)


# ---- cost ----------------------------------------------------------------
def cost_saturating(cfg: PILCOConfig, geom: Geometry, s, a):
  """PILCO's saturating cost 1 - exp(-d²/2σ²), d = tip distance from upright (cart frame)."""
  t1, t12 = s[1], s[1] + s[2]
  dx = geom.l1_m * jnp.sin(t1) + geom.l2_m * jnp.sin(t12)
  dy = geom.max_tip_m - geometry.tip_height(s[:3], geom)
  return 1.0 - jnp.exp(-(dx**2 + dy**2) / (2.0 * cfg.cost_width_m**2))


def cost_table2_row6(cfg: PILCOConfig, geom: Geometry, s, a):
  """Table 2 row 6 as a cost: θ1² + (θ1+θ2)², angles wrapped (the env's swingup_2 reward, negated)."""
  del cfg, geom, a
  return wrap(s[1]) ** 2 + wrap(s[1] + s[2]) ** 2


COSTS = {"saturating": cost_saturating, "table2_row6": cost_table2_row6}


def step_cost(cfg: PILCOConfig, geom: Geometry, s, a):
  c = COSTS[cfg.cost](cfg, geom, s, a)
  over = jnp.maximum(jnp.abs(s[0]) - cfg.rail_soft_m, 0.0)
  rail = cfg.cost_rail * (1.0 - jnp.exp(-100.0 * over**2))
  # speeds beyond the random data's range: the model is extrapolating there
  v_max = jnp.array([cfg.random_xdot, cfg.random_th1dot, cfg.random_th2dot])
  fast = jnp.sum(jnp.maximum(jnp.abs(s[3:]) / v_max - 1.0, 0.0) ** 2)
  return c + cfg.cost_x * s[0] ** 2 + cfg.cost_action * jnp.sum(a**2) + rail + fast


# ---- policy search through a model ---------------------------------------
def rollout_cost(
  cfg: PILCOConfig, geom: Geometry, step_fn: Callable, pol: dict, s0: jax.Array, n_steps: int
) -> jax.Array:
  """Mean cost per step of the controller on ``step_fn(s, a) -> s'`` from one start (6,)."""

  def body(s, _):
    a = act(cfg, pol, obs_from_state(geom, s))
    s2 = step_fn(s, a)
    return s2, step_cost(cfg, geom, s2, a)

  _, c = jax.lax.scan(body, s0, None, length=n_steps)
  return c.mean()


def state_limits(cfg: PILCOConfig) -> jax.Array:
  """Box the model's rollouts stay in: x within the rail stop (1 m, as the
  real joint limit), velocities within 1.5 × the random data's range (the
  model knows nothing beyond; without the box the policy search learns to
  exploit the model's extrapolation)."""
  return jnp.array(
    [1.0, jnp.inf, jnp.inf, 1.5 * cfg.random_xdot, 1.5 * cfg.random_th1dot, 1.5 * cfg.random_th2dot], jnp.float32
  )


def clip_state(s: jax.Array, lim: jax.Array) -> jax.Array:
  return jnp.clip(s, -lim, lim)


def model_cost(cfg: PILCOConfig, geom: Geometry, model: dict, pol: dict, s0: jax.Array, n_steps: int) -> jax.Array:
  """Mean cost over starts ``s0`` (B, 6), start b rolled out on member b mod E (PETS TS-∞)."""
  dcfg = cfg.dynamics_config()
  E = cfg.ensemble_size
  B = s0.shape[0]
  s0 = s0.reshape(E, B // E, N_STATE)

  lim = state_limits(cfg)

  def per_member(i, s0_i):
    m = dyn.member(model, i)
    f = lambda s, a: clip_state(dyn.predict_member(dcfg, m, s, a), lim)
    return jax.vmap(lambda s: rollout_cost(cfg, geom, f, pol, s, n_steps))(s0_i)

  return jax.vmap(per_member)(jnp.arange(E), s0).mean()


def make_policy_search(cfg: PILCOConfig, geom: Geometry, cost_fn: Callable, n_grad_steps: int):
  """Jitted ``(swing, lqr, model, key) -> (swing, losses)``: Adam over ``cost_fn``.

  ``cost_fn(model, pol, s0) -> scalar`` with ``pol = {"swing", "K", "P"}``.
  """
  tx = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.policy_lr))
  B = cfg.policy_batch

  def search(swing, K, P, model, key):
    def loss(sw, s0):
      return cost_fn(model, {"swing": sw, "K": K, "P": P}, s0)

    def body(carry, k):
      sw, opt = carry
      s0 = hanging_starts(k, B, cfg.start_noise_rad)
      l, g = jax.value_and_grad(loss)(sw, s0)
      g = jax.tree.map(lambda x: jnp.nan_to_num(x), g)
      upd, opt = tx.update(g, opt, sw)
      return (optax.apply_updates(sw, upd), opt), l

    (swing, _), losses = jax.lax.scan(body, (swing, tx.init(swing)), jax.random.split(key, n_grad_steps))
    return swing, losses

  return jax.jit(search)


# ---- trajectory optimisation through a model (controller='trajopt') ------
def traj_costs(cfg: PILCOConfig, T: int, P: jax.Array) -> tuple[Callable, Callable]:
  """(stage(t, s, a), final(s)) of the swing-up trajectory optimisation.

  Stage: ``((t+1)/T)² [(1 - cos θ1) + (1 - cos(θ1+θ2))]`` (the tip's height
  deficit, smooth, rising weight: the poles may hang early, must be up late)
  + ``cost_x`` x² + a stiff quadratic wall beyond ``rail_soft_m`` +
  ``cost_action`` a² + a penalty on speeds outside the random set's range
  (the model is extrapolating there). Final: ``traj_terminal_weight · e'Pe``
  (P the LQR's Riccati matrix: the nominal must end inside the balancer's
  basin) + 20 × the height deficit.
  """
  v_max = jnp.array([cfg.random_xdot, cfg.random_th1dot, cfg.random_th2dot], jnp.float32)

  def up(s):
    return (1.0 - jnp.cos(s[1])) + (1.0 - jnp.cos(s[1] + s[2]))

  def stage(t, s, a):
    w = ((t + 1.0) / T) ** 2
    over = jnp.maximum(jnp.abs(s[0]) - cfg.rail_soft_m, 0.0)
    fast = jnp.sum(jnp.maximum(jnp.abs(s[3:]) / v_max - 1.0, 0.0) ** 2)
    return w * up(s) + cfg.cost_x * s[0] ** 2 + 100.0 * over**2 + cfg.cost_action * jnp.sum(a**2) + 10.0 * fast

  def final(s):
    e = to.state_error(s, jnp.zeros_like(s), ANGLE_DIMS)
    return cfg.traj_terminal_weight * (e @ P @ e) + 20.0 * up(s)

  return stage, final


def sine_warm_starts(key: jax.Array, n: int, T: int, u_max: float, dt: float) -> jax.Array:
  """n energy-pumping warm starts (n, T, 1): a sin(ωt + φ), ω ∈ [3, 7] rad/s, a ∈ [0.1, 0.5] u_max."""
  k1, k2, k3 = jax.random.split(key, 3)
  t = jnp.arange(T) * dt
  om = jax.random.uniform(k1, (n, 1), minval=3.0, maxval=7.0)
  ph = jax.random.uniform(k2, (n, 1), minval=0.0, maxval=2 * math.pi)
  amp = jax.random.uniform(k3, (n, 1), minval=0.1, maxval=0.5) * u_max
  return (amp * jnp.sin(om * t + ph))[..., None]


def model_step(cfg: PILCOConfig, model: dict, clip: bool = True) -> Callable:
  """s, a -> s' of the learned model (ensemble mean), boxed to :func:`state_limits`."""
  dcfg = cfg.dynamics_config()
  lim = state_limits(cfg)
  if clip:
    return lambda s, a: clip_state(dyn.predict(dcfg, model, s, a), lim)
  return lambda s, a: dyn.predict(dcfg, model, s, a)


def make_traj_search(cfg: PILCOConfig, step_of: Callable, T: int, iterations: int, lr: float):
  """Jitted ``(model, s0, U0 (R, T, 1), P, bias (T, 6)) -> (U, S (R, T+1, 6), cost (R,))``: vmapped restarts."""

  def search(model, s0, U0, P, bias):
    f = step_of(model)
    stage, final = traj_costs(cfg, T, P)
    U, _ = jax.vmap(
      lambda u: to.optimise_actions(
        f, stage, final, s0, u, iterations, lr, cfg.traj_max_action, lr_final_fraction=0.05, bias=bias
      )
    )(U0)
    c = jax.vmap(lambda u: to.trajectory_cost(f, stage, final, s0, u, bias))(U)
    S = jax.vmap(lambda u: to.rollout(f, s0, u, bias))(U)
    return U, S, c

  return jax.jit(search)


def tracking_params(
  cfg: PILCOConfig, step_fn: Callable, S: jax.Array, U: jax.Array, K: jax.Array, P: jax.Array
) -> dict:
  """The tracking controller's params: TVLQR along the nominal (``step_fn``'s
  Jacobians, terminal cost P) plus ``track_tail_steps`` of upright rest with the LQR gain."""
  A, B = jax.jit(lambda S, U: to.linearise_along(step_fn, S, U))(S, U)
  Kt, _ = to.tvlqr(A, B, jnp.diag(jnp.asarray(cfg.lqr_q, jnp.float32)), cfg.lqr_r * jnp.eye(1, dtype=jnp.float32), P)
  return with_upright_tail(S, U, Kt, K, P, cfg.track_tail_steps)


def with_upright_tail(S, U, Kt, K, P, n: int) -> dict:
  """Tracking params: the nominal plus ``n`` upright-rest rows (u = 0, LQR gain K), and each
  row's step (``phase``) for the windowed lookup."""
  return {
    "S": jnp.concatenate([S, jnp.zeros((n, N_STATE), S.dtype)]),
    "U": jnp.concatenate([U, jnp.zeros((n, 1), U.dtype)]),
    "Kt": jnp.concatenate([Kt, jnp.broadcast_to(K, (n,) + K.shape)]),
    "K": K,
    "P": P,
    "phase": jnp.arange(U.shape[0] + n, dtype=jnp.int32),
  }


def library_starts(noise_rad: float) -> jax.Array:
  """The 8 hanging starts around hanging rest: θ1, θ2 offsets in {-r, 0, r}², centre excluded."""
  off = [(a, b) for a in (-1.0, 0.0, 1.0) for b in (-1.0, 0.0, 1.0) if (a, b) != (0.0, 0.0)]
  o = jnp.asarray(off, jnp.float32) * noise_rad
  z = jnp.zeros((len(off),), jnp.float32)
  return jnp.stack([z, -math.pi + o[:, 0], o[:, 1], z, z, z], axis=1)


def library_params(main: dict, others: Sequence[tuple[jax.Array, jax.Array, jax.Array]], tail: int) -> dict:
  """Tracking params over several nominals: the main one (``main`` from
  :func:`tracking_params`, with its tail) and ``others`` [(S (T+1, 6), U (T, 1), Kt (T, 1, 6))].

  Rows of every nominal's steps are concatenated (the nearest-state index
  searches them all); the main nominal's final state and the upright tail stay last.
  """
  del tail
  S = [o[0][: o[1].shape[0]] for o in others] + [main["S"]]
  U = [o[1] for o in others] + [main["U"]]
  K = [o[2] for o in others] + [main["Kt"]]
  ph = [jnp.arange(o[1].shape[0], dtype=jnp.int32) for o in others] + [main["phase"]]
  return {
    **main,
    "S": jnp.concatenate(S),
    "U": jnp.concatenate(U),
    "Kt": jnp.concatenate(K),
    "phase": jnp.concatenate(ph),
  }


def verification_starts(noise_rad: float) -> jax.Array:
  """The 8 starts a controller is re-tested from (``verify_starts='box'``): the
  corners of the ±r square in (θ1 offset, θ2 offset), then its edge midpoints.

  Measured: the starts a 60-93 % controller fails cluster in one part of the
  square, toward its edge, so four random starts often miss them (a 93 %
  controller passes 8 random ones 56 % of the time); the corners and edges
  are the hanging starts furthest from the nominal's.
  """
  off = [(1, 1), (-1, -1), (1, -1), (-1, 1), (1, 0), (-1, 0), (0, 1), (0, -1)]
  o = jnp.asarray(off, jnp.float32) * noise_rad
  z = jnp.zeros((len(off),), jnp.float32)
  return jnp.stack([z, -math.pi + o[:, 0], o[:, 1], z, z, z], axis=1)


def hanging_rest() -> jax.Array:
  """The nominal's start: hanging still, θ1 = -π."""
  return jnp.array([0.0, -math.pi, 0.0, 0.0, 0.0, 0.0], jnp.float32)


# ---- the loop ------------------------------------------------------------
def upright_at_end(geom: Geometry, S: np.ndarray, dt: float, seconds: float = 1.0) -> np.ndarray:
  """(B,) trial ended upright: tip > 0.95 max for its last ``seconds`` and never at the rail."""
  tip = geometry.tip_height(S[..., :3], geom)
  n = max(1, int(round(seconds / dt)))
  up = (tip[:, -n:] > 0.95 * geom.max_tip_m).all(axis=1)
  return up & (np.abs(S[..., 0]) < 0.99).all(axis=1)


class Loop:
  """PILCO's collect → fit → improve loop; pure pieces above, bookkeeping here."""

  def __init__(self, cfg: PILCOConfig, env, log: Callable[[str], None] = lambda s: None):
    self.cfg, self.env, self.log = cfg, env, log
    self.geom = Geometry(env)
    self.dcfg = cfg.dynamics_config()
    self.H = max(1, int(round(cfg.horizon_s / env.dt)))
    self.trial_steps = max(1, int(round(cfg.trial_seconds / env.dt)))
    self.true_step = mjx_step_fn(env)
    geom, H = self.geom, self.H
    self.model_cost = lambda m, pol, s0: model_cost(cfg, geom, m, pol, s0, H)
    B = cfg.policy_batch - cfg.policy_batch % cfg.ensemble_size or cfg.ensemble_size
    self._cfg_b = dataclasses.replace(cfg, policy_batch=B)
    self._search = {}
    self.lqr_K = self.lqr_P = None

  def search(self, swing, model, key, n_steps: int, true_dynamics: bool = False):
    """``n_steps`` policy gradient steps through the model (or the true MJX step)."""
    if (n_steps, true_dynamics) not in self._search:
      if true_dynamics:
        lim = state_limits(self.cfg)
        f = lambda s, a: clip_state(self.true_step(s, a), lim)
        cost = lambda m, pol, s0: jax.vmap(lambda s: rollout_cost(self.cfg, self.geom, f, pol, s, self.H))(s0).mean()
      else:
        cost = self.model_cost
      self._search[(n_steps, true_dynamics)] = make_policy_search(self._cfg_b, self.geom, cost, n_steps)
    return self._search[(n_steps, true_dynamics)](swing, self.lqr_K, self.lqr_P, model, key)

  def set_lqr(self, model: dict | None, source: str) -> None:
    if source == "mjx":
      fn = self.true_step
    else:
      fn = lambda s, a: dyn.predict(self.dcfg, model, s, a)
    A, B = linearise(fn)
    K, P = lqr(A, B, self.cfg.lqr_q, self.cfg.lqr_r)
    self.lqr_K, self.lqr_P = jnp.asarray(K), jnp.asarray(P)

  def params(self, swing) -> dict:
    return {"swing": swing, "K": self.lqr_K, "P": self.lqr_P}

  @property
  def traj_steps(self) -> int:
    return max(1, int(round(self.cfg.traj_seconds / self.env.dt)))

  def traj_search(
    self,
    model,
    key,
    n_iter: int,
    U_prev=None,
    true_dynamics: bool = False,
    s0=None,
    bias=None,
    warm=None,
    lr: float | None = None,
  ):
    """Trajectory optimisation through the model (or MJX), vmapped restarts.

    From ``s0`` (default hanging rest), on the model plus ``bias`` (T, 6)
    (default none). Restarts: random sine sequences; with ``U_prev`` half
    of them start near it; with ``warm`` (T, 1) all start near it (the
    first exactly at it): the bias-corrected re-optimisation, whose bias is
    only meaningful near the trajectory it was measured on.
    Returns (best U (T, 1), its S (T+1, 6), its cost, all costs (R,)).
    """
    cfg = self.cfg
    T = self.traj_steps
    lr = cfg.traj_lr if lr is None else lr
    ck = ("traj", n_iter, true_dynamics, lr)
    if ck not in self._search:
      if true_dynamics:
        lim = state_limits(cfg)
        step_of = lambda m: lambda s, a: clip_state(self.true_step(s, a), lim)
      else:
        step_of = lambda m: model_step(cfg, m)
      self._search[ck] = make_traj_search(cfg, step_of, T, n_iter, lr)
    k1, k2 = jax.random.split(key)
    R = cfg.traj_restarts
    U0 = sine_warm_starts(k1, R, T, cfg.traj_max_action, self.env.dt)
    if warm is not None:
      sig = jnp.linspace(0.0, 0.1 * cfg.traj_max_action, R)[:, None, None]
      U0 = jnp.asarray(warm)[None] + sig * jax.random.normal(k2, (R, T, 1))
    elif U_prev is not None:
      h = max(1, R // 2)
      U0 = U0.at[:h].set(U_prev[None] + 0.02 * jax.random.normal(k2, (h, T, 1)))
      U0 = U0.at[0].set(U_prev)
    s0 = hanging_rest() if s0 is None else jnp.asarray(s0, jnp.float32)
    bias = jnp.zeros((T, N_STATE), jnp.float32) if bias is None else jnp.asarray(bias, jnp.float32)
    U, S, c = self._search[ck](model, s0, U0, self.lqr_P, bias)
    c = jnp.where(jnp.isfinite(c), c, jnp.inf)
    b = int(jnp.argmin(c))
    return U[b], S[b], float(c[b]), np.asarray(c)

  def traj_cost(self, model, U, s0=None, bias=None) -> float:
    """Cost of the action sequence U on the model (+ bias) from ``s0`` (default hanging rest)."""
    T = U.shape[0]
    ck = ("traj_cost", T)
    if ck not in self._search:
      cfg = self.cfg

      def f(m, U, P, s0, bias):
        stage, final = traj_costs(cfg, T, P)
        return to.trajectory_cost(model_step(cfg, m), stage, final, s0, U, bias)

      self._search[ck] = jax.jit(f)
    s0 = hanging_rest() if s0 is None else jnp.asarray(s0, jnp.float32)
    bias = jnp.zeros((T, N_STATE), jnp.float32) if bias is None else jnp.asarray(bias, jnp.float32)
    return float(self._search[ck](model, jnp.asarray(U, jnp.float32), self.lqr_P, s0, bias))

  def trial_bias(self, model, S: np.ndarray, A: np.ndarray, U_prev) -> tuple[jax.Array, jax.Array]:
    """(bias (T, 6), actions (T, 1)) of a real trial for the bias-corrected re-optimisation.

    A trial shorter than the nominal is padded: zero bias, the last nominal's actions.
    """
    T = self.traj_steps
    n = min(T, A.shape[0])
    acts = jnp.asarray(U_prev, jnp.float32).at[:n].set(jnp.asarray(A[:n], jnp.float32))
    acts = jnp.clip(acts, -0.999 * self.cfg.traj_max_action, 0.999 * self.cfg.traj_max_action)
    b = to.bias_along(model_step(self.cfg, model, clip=False), jnp.asarray(S[: n + 1]), acts[:n])
    return jnp.zeros((T, N_STATE), jnp.float32).at[:n].set(b), acts

  def tracking(self, model, S, U, key=None, true_dynamics: bool = False) -> dict:
    """TVLQR tracking params along (S, U), linearised on the model (``true_dynamics``: on MJX).

    With ``track_library`` (and a ``key``), nominals from :func:`library_starts`
    are optimised too (warm start U, ``traj_reopt_iterations``) and added.
    """
    cfg = self.cfg
    true_dynamics = true_dynamics or model is None
    T = self.traj_steps
    ck = ("tracking", true_dynamics)
    if ck not in self._search:
      lim = state_limits(cfg)
      Q = jnp.diag(jnp.asarray(cfg.lqr_q, jnp.float32))
      Rm = cfg.lqr_r * jnp.eye(1, dtype=jnp.float32)
      if true_dynamics:
        lin_of = lambda m: self.true_step
        step_of = lambda m: lambda s, a: clip_state(self.true_step(s, a), lim)
      else:
        lin_of = lambda m: model_step(cfg, m, clip=False)
        step_of = lambda m: model_step(cfg, m)
      n_it, lr = cfg.traj_reopt_iterations, cfg.traj_reopt_lr

      def gains(model, S, U, P):
        A, B = to.linearise_along(lin_of(model), S, U)
        return to.tvlqr(A, B, Q, Rm, P)[0]

      # Through MJX the 8 library searches run one after another (lax.map): vmapped, their
      # backward passes held > 4 GB at once (measured peak RSS 4.02 GB); through the model,
      # vmapped (small).
      over = jax.lax.map if true_dynamics else (lambda f, xs: jax.vmap(f)(xs))

      def lib(model, starts, U, P):
        f = step_of(model)
        stage, final = traj_costs(cfg, T, P)
        Us = over(
          lambda s0: to.optimise_actions(f, stage, final, s0, U, n_it, lr, cfg.traj_max_action, lr_final_fraction=0.05)[
            0
          ],
          starts,
        )
        Ss = jax.vmap(lambda s0, u: to.rollout(f, s0, u))(starts, Us)
        Ks = jax.vmap(lambda S, U: gains(model, S, U, P))(Ss, Us)
        return Us, Ss, Ks

      self._search[ck] = (jax.jit(gains), jax.jit(lib))
    gains_fn, lib_fn = self._search[ck]
    Kt = gains_fn(model, S, U, self.lqr_P)
    n = cfg.track_tail_steps
    main = with_upright_tail(S, U, Kt, self.lqr_K, self.lqr_P, n)
    if not (cfg.track_library and key is not None and cfg.traj_reopt_iterations > 0):
      return main
    Us, Ss, Ks = lib_fn(model, library_starts(cfg.start_noise_rad), U, self.lqr_P)
    return library_params(main, [(Ss[i], Us[i], Ks[i]) for i in range(Us.shape[0])], n)

  def trial_of(self, params: dict, key, start: jax.Array | None = None):
    """One real trial of any controller from a hanging start (random, or ``start`` (6,)):
    (S (T+1, 6), A (T, 1))."""
    s0 = hanging_starts(key, 1, self.cfg.start_noise_rad) if start is None else start[None]
    S, A = rollout_real(self.env, self.cfg, params, s0, self.trial_steps)
    return np.asarray(S[0]), np.asarray(A[0])

  def eval_model_cost(self, swing, model, key, n: int = 96) -> float:
    n -= n % self.cfg.ensemble_size
    s0 = hanging_starts(key, n, self.cfg.start_noise_rad)
    return float(jax.jit(self.model_cost)(model, self.params(swing), s0))

  def trial(self, swing, key):
    """One real trial from a hanging start: (S (T+1, 6), A (T, 1))."""
    s0 = hanging_starts(key, 1, self.cfg.start_noise_rad)
    S, A = rollout_real(self.env, self.cfg, self.params(swing), s0, self.trial_steps)
    return np.asarray(S[0]), np.asarray(A[0])

  def real_cost(self, S: np.ndarray, A: np.ndarray) -> float:
    c = jax.vmap(lambda s, a: step_cost(self.cfg, self.geom, s, a))(jnp.asarray(S[1:]), jnp.asarray(A))
    return float(c.mean())


def _dataset(rand, trials, trial_weight: float):
  """Concatenate the random set and the trials; weights give the trials ``trial_weight`` of each batch."""
  S, A, S2 = rand
  n0 = S.shape[0]
  if not trials:
    return S, A, S2, None
  tS = np.concatenate([t[0][:-1] for t in trials])
  tA = np.concatenate([t[1] for t in trials])
  tS2 = np.concatenate([t[0][1:] for t in trials])
  n1 = tS.shape[0]
  w = np.concatenate([np.full(n0, (1 - trial_weight) / n0), np.full(n1, trial_weight / n1)])
  return (
    jnp.concatenate([S, jnp.asarray(tS)]),
    jnp.concatenate([A, jnp.asarray(tA)]),
    jnp.concatenate([S2, jnp.asarray(tS2)]),
    jnp.asarray(w, jnp.float32),
  )


def run_loop(
  cfg: PILCOConfig,
  env,
  key: jax.Array,
  log: Callable[[str], None] = lambda s: None,
  on_iteration: Callable[[dict], None] | None = None,
) -> dict[str, Any]:
  """The whole model-based loop. Returns a dict with the final model, controller and history.

  History rows: iteration, interaction_s (real seconds beyond the random set,
  cumulative), model cost before/after the policy search, the trial's real
  cost, return (env reward) and whether it ended upright.
  """
  cfg = cfg.validate()
  t0 = time.perf_counter()
  lp = Loop(cfg, env, log)
  k_data, k_fit, k_pol, k_loop = jax.random.split(key, 4)
  rand = random_transitions(cfg, env, k_data, cfg.random_samples)
  # 5 % of the random set is held out to measure the model (never trained on)
  n_hold = max(1, cfg.random_samples // 20)
  held = tuple(v[:n_hold] for v in rand)
  train_set = tuple(v[n_hold:] for v in rand) if cfg.random_samples > n_hold else rand
  gen_s = time.perf_counter() - t0
  log(f"random set: {cfg.random_samples:,} MJX-labelled transitions in {gen_s:.1f} s")
  model, fit_losses = dyn.fit(lp.dcfg, k_fit, *train_set)
  fit_s = time.perf_counter() - t0 - gen_s
  log(f"model fit: {cfg.model_iterations} iterations in {fit_s:.1f} s, loss {float(fit_losses[-1]):.4f}")
  lp.set_lqr(model, cfg.lqr_model)
  swing = init_swing(cfg, k_pol)
  trials, history = [], []
  interaction_s, streak = 0.0, 0
  U_nom, ctrl = None, None
  best = (0, None)  # (longest upright streak, its controller): returned if the budget runs out
  for it in range(cfg.iterations):
    k_loop, k_s, k_t, k_f, k_e = jax.random.split(k_loop, 5)
    t_it = time.perf_counter()
    frozen = cfg.freeze_on_success and streak > 0
    if frozen:
      # the last trial ended upright: test the same controller from a new start
      before = after = float("nan")
    elif cfg.controller == "trajopt":
      # optimise the swing-up through the model (warm start: the last nominal)
      if U_nom is None:
        before = float("nan")
        U_nom, S_nom, after, _ = lp.traj_search(model, k_s, cfg.traj_iterations)
      elif cfg.traj_bias_correction:
        # the refit model, corrected to reproduce the last real trial exactly
        S_tr, A_tr = trials[-1]
        bias, warm = lp.trial_bias(model, S_tr, A_tr, U_nom)
        before = lp.traj_cost(model, warm, S_tr[0], bias)
        U_nom, S_nom, after, _ = lp.traj_search(
          model, k_s, cfg.traj_reopt_iterations, s0=S_tr[0], bias=bias, warm=warm, lr=cfg.traj_reopt_lr
        )
      else:
        before = lp.traj_cost(model, U_nom)
        U_nom, S_nom, after, _ = lp.traj_search(
          model, k_s, cfg.traj_reopt_iterations, U_prev=U_nom, lr=cfg.traj_reopt_lr
        )
      ctrl = lp.tracking(model, S_nom, U_nom, key=k_e)
    else:
      before = lp.eval_model_cost(swing, model, k_e)
      n = cfg.policy_first_steps if it == 0 else cfg.policy_steps
      if n:
        swing, _losses = lp.search(swing, model, k_s, n)
      after = lp.eval_model_cost(swing, model, k_e)
      ctrl = lp.params(swing)
    search_s = time.perf_counter() - t_it
    if interaction_s + cfg.trial_seconds > cfg.max_interaction_s + 1e-9:
      log(f"iteration {it}: interaction budget {cfg.max_interaction_s} s reached")
      break
    start = None
    if frozen and cfg.verify_starts == "box":  # re-test: the streak's next corner / edge
      start = verification_starts(cfg.start_noise_rad)[(streak - 1) % 8]
    S, A = lp.trial_of(ctrl, k_t, start)
    trials.append((S, A))
    interaction_s += lp.trial_steps * env.dt
    up = bool(upright_at_end(lp.geom, S[None], env.dt)[0])
    streak = streak + 1 if up else 0
    if streak and streak >= best[0]:
      best = (streak, ctrl)
    ret = float(jax.vmap(lambda s: _env_reward(env, s))(jnp.asarray(S[1:])).sum())
    row = dict(
      iteration=it,
      interaction_s=interaction_s,
      model_cost_before=before,
      model_cost_after=after,
      trial_cost=lp.real_cost(S, A),
      trial_return=ret,
      trial_upright_at_end=up,
      wall_s=time.perf_counter() - t0,
      search_s=search_s,
      max_tip_m=float(np.max(geometry.tip_height(S[:, :3], lp.geom))),
    )
    history.append(row)
    what = "same controller" if frozen else f"model cost {before:.3f} -> {after:.3f}"
    log(
      f"iteration {it}: {what}, trial cost {row['trial_cost']:.3f}, "
      f"max tip {row['max_tip_m']:.2f} m, upright at end: {up}, interaction {interaction_s:.1f} s, "
      f"wall {row['wall_s']:.0f} s"
    )
    if on_iteration is not None:
      on_iteration(row)
    if streak >= cfg.stop_after_successes:
      log(
        f"stopping: {streak} consecutive trials ended upright" + (" (one controller)" if cfg.freeze_on_success else "")
      )
      break
    if it < cfg.iterations - 1 and cfg.model_refit_iterations:
      S_all, A_all, S2_all, w = _dataset(train_set, trials, cfg.trial_weight)
      model, _ = dyn.fit(
        lp.dcfg, k_f, S_all, A_all, S2_all, params=model, weights=w, iterations=cfg.model_refit_iterations
      )
      if cfg.lqr_model == "learned":
        lp.set_lqr(model, "learned")
  if streak < cfg.stop_after_successes and best[1] is not None and best[1] is not ctrl:
    # no streak completed: hand over the controller with the longest streak of
    # upright trials, not the last one (it may just have failed, or be untried)
    log(
      f"no {cfg.stop_after_successes} upright trials in a row; returning the controller "
      f"of the longest streak ({best[0]})"
    )
    ctrl = best[1]
  if ctrl is None:
    ctrl = lp.params(swing)
  return dict(
    model=model,
    params=ctrl,
    history=history,
    interaction_s=interaction_s,
    trials=trials,
    held_out=held,
    loop=lp,
    fit_losses=np.asarray(fit_losses),
    random_gen_s=gen_s,
    first_fit_s=fit_s,
    wall_s=time.perf_counter() - t0,
  )


def _env_reward(env, s):
  """The env's own reward (Table 2 row 6 by default) at state s."""
  return env.reward_of(env.pole_state(s[:3], s[3:], jnp.zeros((1,))))


# ---- evaluation and the run folder ----------------------------------------
hold_result = rollout_lib.hold_result


def evaluate_controller(cfg: PILCOConfig, env, policy, seed: int) -> dict[str, Any]:
  """train.evaluate's protocol plus the hold test (:func:`train.evaluate.evaluate_with_hold`)."""
  del env
  from train import evaluate as ev

  return ev.evaluate_with_hold(cfg, policy, seed)


def model_quality(
  cfg: PILCOConfig, loop: Loop, model: dict, held_out, params: dict, key: jax.Array, n: int = 64
) -> dict[str, Any]:
  """One-step RMSE per state dim on held-out random data; open-loop error growth.

  Open loop: the model is given only the start and the action sequence of a
  real 100-step (5 s) episode and predicts the states; RMSE over ``n``
  episodes at 10 / 50 / 100 steps, for (a) the final controller's actions
  from hanging starts and (b) random actions U(-0.3, 0.3) from hanging starts.
  """
  dcfg = loop.dcfg
  names = ["x", "theta1", "theta2", "x_dot", "theta1_dot", "theta2_dot"]
  rmse = dyn.one_step_rmse(dcfg, model, *held_out)
  delta_std = np.asarray(held_out[2] - held_out[0]).std(0)
  out = {
    "state_names": names,
    "one_step_rmse": dict(zip(names, rmse.tolist())),
    "one_step_rmse_over_delta_std": dict(zip(names, (rmse / delta_std).tolist())),
    "held_out_samples": int(held_out[0].shape[0]),
    "open_loop": {},
  }
  k1, k2, _k3 = jax.random.split(key, 3)
  s0 = hanging_starts(k1, n, cfg.start_noise_rad)
  S, A = rollout_real(loop.env, cfg, params, s0, 100)
  step = jax.jit(jax.vmap(loop.true_step))
  A_rand = jax.random.uniform(k2, (n, 100, 1), jnp.float32, -0.3, 0.3)

  def real_open_loop(s0, acts):
    def body(s, a):
      s2 = step(s, a)
      return s2, s2

    return jnp.swapaxes(jax.lax.scan(body, s0, jnp.swapaxes(acts, 0, 1))[1], 0, 1)

  S_rand = real_open_loop(s0, A_rand)
  curves = {}
  for tag, (acts, truth) in {"controller": (A, S[:, 1:]), "random_actions": (A_rand, S_rand)}.items():
    err = dyn.open_loop_errors(dcfg, model, s0, acts, truth)  # (100, 6)
    curves[tag] = err
    out["open_loop"][tag] = {f"{h}_steps": dict(zip(names, err[h - 1].tolist())) for h in (10, 50, 100)}
  return out, curves


def _plot_learning(history, path: str, title: str) -> None:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  x = [r["interaction_s"] for r in history]
  fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
  ax[0].plot(x, [r["trial_cost"] for r in history], "o-", label="real trial")
  ax[0].plot(x, [r["model_cost_after"] for r in history], "s--", label="model (after search)")
  ax[0].set_xlabel("interaction beyond the random set [s]")
  ax[0].set_ylabel("mean cost per step")
  ax[0].legend()
  ax[1].plot(x, [r["max_tip_m"] for r in history], "o-")
  ax[1].axhline(0.95 * 1.2, color="k", lw=0.8, ls=":")
  ax[1].set_xlabel("interaction beyond the random set [s]")
  ax[1].set_ylabel("trial's highest tip [m]")
  for a in ax:
    a.grid(alpha=0.3)
  fig.suptitle(title)
  fig.tight_layout()
  tmp = path + ".tmp.png"
  fig.savefig(tmp, dpi=110)
  plt.close(fig)
  os.replace(tmp, path)


def _plot_model(curves, dt: float, path: str) -> None:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  names = ["x [m]", "θ1 [rad]", "θ2 [rad]", "ẋ [m/s]", "θ̇1 [rad/s]", "θ̇2 [rad/s]"]
  fig, ax = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.6), squeeze=False)
  for a, (tag, err) in zip(ax[0], curves.items()):
    t = (np.arange(err.shape[0]) + 1) * dt
    for i, nm in enumerate(names):
      a.semilogy(t, err[:, i], label=nm)
    a.set_title(f"open-loop model error ({tag.replace('_', ' ')})")
    a.set_xlabel("prediction horizon [s]")
    a.set_ylabel("RMSE")
    a.grid(alpha=0.3)
    a.legend(fontsize=7)
  fig.tight_layout()
  tmp = path + ".tmp.png"
  fig.savefig(tmp, dpi=110)
  plt.close(fig)
  os.replace(tmp, path)


def _ckpt_tree(params: dict, model: dict) -> dict:
  return {**controller_params(params), "model": {"net": model["net"], "norm": dict(model["norm"]._asdict())}}


def train_pilco(cfg: PILCOConfig, quiet: bool = False):
  """Run the loop per ``cfg`` and write the run folder; returns common.TrainResult."""
  from toolkit import video
  from train import common
  from train import evaluate as ev

  run = common.Run.start("pilco", cfg, quiet=quiet)
  env = mjx_envs.make(
    cfg.env, **{k: v for k, v in (("init", cfg.init or "swingup_noise"), ("reward", cfg.reward)) if v is not None}
  )
  log = (lambda s: None) if quiet else (lambda s: print(s, flush=True))
  t0 = time.perf_counter()
  steps_per_s = 1.0 / env.dt

  def on_iteration(row):
    run_io.append_jsonl(
      run.metrics_path,
      {
        **row,
        "step": int(round(row["interaction_s"] * steps_per_s)),
        "eval_reward": row["trial_return"],
        "eval_reward_std": 0.0,
      },
    )

  out = run_loop(cfg, env, jax.random.PRNGKey(cfg.seed), log=log, on_iteration=on_iteration)
  loop_wall = time.perf_counter() - t0
  params, model, history = out["params"], out["model"], out["history"]
  step = int(round(out["interaction_s"] * steps_per_s))
  run_io.save_checkpoint(run.run_dir, step, _ckpt_tree(params, model))
  if history:
    _plot_learning(history, os.path.join(run.run_dir, "learning_curve.png"), f"{cfg.env} — PILCO-style, MLP model")
  quality, curves = model_quality(
    cfg, out["loop"], model, out["held_out"], params, jax.random.PRNGKey(cfg.seed + 30_000)
  )
  _plot_model(curves, env.dt, os.path.join(run.run_dir, "model_quality.png"))

  policy = make_policy(cfg, 11, 1, params)
  t_eval = time.perf_counter()
  e = evaluate_controller(cfg, env, policy, seed=cfg.seed + 10_000)
  eval_s = time.perf_counter() - t_eval
  result = ev._public(e["res"])
  result.update(
    env=cfg.env,
    algo="pilco",
    checkpoint_step=step,
    checkpoint="last",
    last_step=step,
    train_wall_s=loop_wall,
    compile_s=None,
    eval_wall_total_s=eval_s,
    hold_test=e["hold"],
    interaction_s=out["interaction_s"],
    interaction_trials=len(out["trials"]),
    random_samples=cfg.random_samples,
    random_set_s=cfg.random_samples * env.dt,
    random_gen_s=out["random_gen_s"],
    first_model_fit_s=out["first_fit_s"],
    model_quality=quality,
    lqr={"source": cfg.lqr_model, "K": np.asarray(params["K"]).tolist(), "switch": cfg.lqr_switch},
    history=history,
    cpu_count=os.cpu_count(),
  )
  if cfg.upper_bound:
    # The same controller (same policy class, cost, LQR hand-over, search
    # settings) optimised through the true MJX step: what a perfect model gives.
    t_ub = time.perf_counter()
    lp = out["loop"]
    lp.set_lqr(None, "mjx")
    if cfg.controller == "trajopt":
      U_ub, S_ub, c_ub, _ = lp.traj_search(
        None, jax.random.PRNGKey(cfg.seed + 40_000), cfg.traj_iterations, true_dynamics=True
      )
      ub_params = lp.tracking(None, S_ub, U_ub, key=jax.random.PRNGKey(cfg.seed + 50_000), true_dynamics=True)
    else:
      sw0 = init_swing(cfg, jax.random.split(jax.random.PRNGKey(cfg.seed), 4)[2])
      sw_ub, _ = lp.search(sw0, None, jax.random.PRNGKey(cfg.seed + 40_000), cfg.upper_bound_steps, true_dynamics=True)
      ub_params = lp.params(sw_ub)
    ub_search_s = time.perf_counter() - t_ub
    eu = evaluate_controller(cfg, env, make_policy(cfg, 11, 1, ub_params), seed=cfg.seed + 10_000)
    result["upper_bound_true_dynamics"] = {
      **{
        k: v
        for k, v in ev._public(eu["res"]).items()
        if k
        in (
          "success_rate",
          "episodes",
          "seconds",
          "mean_return",
          "median_time_to_upright_s",
          "rail_rate",
        )
      },
      "hold_test": eu["hold"],
      "search_wall_s": ub_search_s,
      **(
        {"traj_iterations": cfg.traj_iterations, "traj_restarts": cfg.traj_restarts, "nominal_cost": c_ub}
        if cfg.controller == "trajopt"
        else {"policy_steps": cfg.upper_bound_steps}
      ),
    }
    run_io.save_checkpoint(
      os.path.join(run.run_dir, "upper_bound"),
      cfg.traj_iterations if cfg.controller == "trajopt" else cfg.upper_bound_steps,
      _ckpt_tree(ub_params, model),
    )
  if cfg.video:
    result["videos"] = ev.write_videos(e["res"], run.run_dir)
    if video.render_available() is None:
      tr = e["res"]["_traj"]
      q = np.concatenate([tr["qpos0"][0][None], tr["qpos"][0]], axis=0)
      result["videos"]["rollout"] = os.path.basename(
        video.render_qpos(env.mj_model, q, env.dt, os.path.join(run.run_dir, "rollout.mp4"))
      )
  result["wall_s_total"] = time.perf_counter() - t0
  run_io.write_json(os.path.join(run.run_dir, "eval.json"), result)
  if not quiet:
    print(ev.format_result(result))
    h = result["hold_test"]
    print(
      f"hold test: {100 * h['success_rate']:.1f} % of {h['episodes']} held >= {h['hold_seconds']:.0f} s; "
      f"interaction {out['interaction_s']:.1f} s beyond the random set; loop wall {loop_wall:.0f} s"
    )
    if "upper_bound_true_dynamics" in result:
      u = result["upper_bound_true_dynamics"]
      print(
        f"upper bound (true MJX dynamics): success {100 * u['success_rate']:.1f} %, "
        f"hold test {100 * u['hold_test']['success_rate']:.1f} %"
      )
    print(f"run folder: {run.run_dir}")
  return common.TrainResult(run.run_dir, result, params)


def main(argv=None) -> int:
  from train import common

  cfg = common.parse_cli(
    PILCOConfig, defaults_for, argv, prog="python -m train.pilco", description=__doc__.split("\n\n")[0]
  )
  train_pilco(cfg)
  return 0


if __name__ == "__main__":
  sys.exit(main())
