"""The PILCO-style loop's config: every field a ``python -m train.pilco`` flag."""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import mjx_envs
from models import dynamics as dyn
from train import run_config

N_STATE = 6
ANGLE_DIMS = (1, 2)
COST_NAMES = ("saturating", "table2_row6")
"""The costs :data:`train.pilco.controller.COSTS` defines."""


@dataclasses.dataclass(frozen=True)
class PILCOConfig(run_config.RunConfig):
  """Model-based swing-up run (collect → fit → improve). Every field is a CLI flag."""

  # Dropped when an older run folder's config.json is read: ``resume`` and ``episode_seconds`` did
  # nothing; ``controller`` and the rest set the MLP policy search (``controller='policy'``), which
  # held no hanging start and was removed (docs/pilco_model_based.md). A trajopt run folder that
  # saved them still evaluates; a policy run's checkpoint is refused by name.
  RETIRED: ClassVar[tuple[str, ...]] = (
    "resume",
    "episode_seconds",
    "controller",
    "swing_max_action",
    "policy_hidden",
    "horizon_s",
    "policy_batch",
    "policy_steps",
    "policy_first_steps",
    "policy_lr",
    "grad_clip",
    "upper_bound_steps",
  )
  # Fields no jitted program reads (the env's name and overrides, which the env's own key covers;
  # the data set's size and the fits; the loop's bookkeeping; the evaluation; the run folder), so
  # runs that differ only there share their compiled programs (:meth:`program_config`).
  LOOP_ONLY: ClassVar[tuple[str, ...]] = (
    "env",
    "seed",
    "out",
    "init",
    "reward",
    "eval_episodes",
    "eval_init",
    "eval_seconds",
    "video",
    "random_samples",
    "random_x_m",
    "model_lr",
    "model_iterations",
    "model_refit_iterations",
    "model_batch",
    "trial_weight",
    "start_noise_rad",
    "lqr_model",
    "traj_restarts",
    "traj_iterations",
    "traj_lr",
    "traj_bias_correction",
    "track_library",
    "track_tail_steps",
    "iterations",
    "trial_seconds",
    "max_interaction_s",
    "stop_after_successes",
    "verify_starts",
    "freeze_on_success",
    "hold_seconds",
    "upper_bound",
  )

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
  cost: str = dataclasses.field(
    default="saturating",
    metadata={
      "help": "cost of the logged trial_cost: 'saturating' (PILCO: 1 - exp(-d²/2σ²), d the tip's distance from "
      "upright) or 'table2_row6' (θ1² + (θ1+θ2)²)"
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
      "help": "|x| beyond which the costs add a rail term (the nominal's 100·(|x| - r)², trial_cost's "
      "cost_rail·(1 - exp(-100·(|x| - r)²))): keeps the cart off the rail stop at 1 m"
    },
  )
  cost_rail: float = dataclasses.field(
    default=5.0, metadata={"help": "weight of the (saturating) rail term of trial_cost"}
  )
  start_noise_rad: float = dataclasses.field(
    default=0.1,
    metadata={
      "help": "trial starts: hanging, θ1 and θ2 each U(-r, r) (the eval's swingup_noise); the box re-tests' half-width"
    },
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
  # --- the swing-up: a nominal optimised through the model, tracked by TVLQR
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
      "iterations",
      "stop_after_successes",
      "eval_episodes",
      "traj_restarts",
      "traj_iterations",
    )
    for k in ints:
      v = getattr(c, k)
      if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
        raise ValueError(f"{k}={v!r}: expected an integer >= 1")
    for k in ("model_refit_iterations", "traj_reopt_iterations", "track_tail_steps"):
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
      "lqr_r",
      "lqr_switch",
      "trial_seconds",
      "max_interaction_s",
      "hold_seconds",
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
    if c.cost not in COST_NAMES:
      raise ValueError(f"cost={c.cost!r}: expected one of {sorted(COST_NAMES)}")
    if not (isinstance(c.track_window, int) and not isinstance(c.track_window, bool) and c.track_window >= -1):
      raise ValueError(f"track_window={c.track_window!r}: expected an integer >= 0, or -1 (time-free)")
    if c.verify_starts not in ("box", "random"):
      raise ValueError(f"verify_starts={c.verify_starts!r}: expected 'box' or 'random'")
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
    v = c.model_hidden
    if not (v and all(isinstance(h, int) and h >= 1 for h in v)):
      raise ValueError(f"model_hidden={v!r}: expected comma-separated widths >= 1")
    if c.eval_seconds is not None and not c.eval_seconds >= 5.0:
      raise ValueError(f"eval_seconds={c.eval_seconds}: expected >= 5 s (the final-5 s success rule)")
    try:
      over = {k: v for k, v in (("init", c.init), ("reward", c.reward)) if v is not None}
      dataclasses.replace(mjx_envs.default_config(c.env), **over).validate()
      if c.eval_init is not None:
        dataclasses.replace(mjx_envs.default_config(c.env), init=c.eval_init).validate()
    except ValueError as e:
      raise ValueError(f"env overrides: {e}") from None
    return self

  def program_config(self) -> PILCOConfig:
    """This config with the :attr:`LOOP_ONLY` fields set to None: both the key and the config of
    the loop's compiled programs (:func:`train.pilco.controller.cached_program`), so a program
    is never reused for settings it did not see; one that read a blanked field would get None."""
    return dataclasses.replace(self, **dict.fromkeys(self.LOOP_ONLY))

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
