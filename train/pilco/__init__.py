"""Model-based double swing-up: ``python -m train.pilco --env double_cartpole_swingup``.

The report's §2.7.1 route (Fig. 9), made to work: a Flax MLP dynamics model
(:mod:`models.dynamics`, hidden 128 and 64, Adam 1e-3, 2000 iterations,
2×10⁵ random state-action samples labelled by one vmapped MJX step) and a
feedback controller optimised *through* it. The loop is PILCO's (Deisenroth &
Rasmussen 2011): collect a trial on the real system → refit the model →
improve the controller, counting the seconds of interaction data used beyond
the initial random set; the cost is known (no learned reward).

The controller: an open-loop swing-up from hanging rest optimised through the
learned model (:mod:`models.trajopt`: Adam on a squashed action sequence,
vmapped restarts from random sine warm starts, smooth cost on the height
deficit, final cost = the balancer's LQR cost-to-go), tracked by a
time-varying LQR from the model's Jacobians along it. The tracker uses the
nominal step nearest to the current state (within a window of the steps it
has counted), so it is an observation policy with a step count; a linear
quadratic regulator (LQR) on MJX's linearisation at upright takes over inside
its basin (``e' P e < lqr_switch``, ``P`` the Riccati solution). Each loop
iteration re-optimises on the refit model, warm-started by the last nominal.
A PILCO-style MLP policy search through the model held no hanging start and
was removed (docs/pilco_model_based.md).

State ``s = (x, θ1, θ2, ẋ, θ̇1, θ̇2)`` = ``concat(qpos, qvel)`` of the env
(angles raw, 0 = upright, θ2 relative to link 1); the env's observation
``[x, ẋ, θ1, θ̇1, θ2, θ̇2, sin θ1, cos θ1, sin θ2, cos θ2, y]`` is a function of it
(:func:`obs_from_state`).
"""

from __future__ import annotations

from train.pilco.cli import main
from train.pilco.config import ANGLE_DIMS, CONFIG_CLS, COST_NAMES, N_STATE, PILCOConfig, defaults_for
from train.pilco.controller import (
  COSTS,
  TRACK_KEYS,
  Geometry,
  act,
  clip_state,
  controller_params,
  cost_saturating,
  cost_table2_row6,
  hanging_rest,
  hanging_starts,
  library_params,
  library_starts,
  linearise,
  lqr,
  make_policy,
  make_traj_search,
  mjx_linearisation,
  mjx_step_batch,
  mjx_step_fn,
  model_step,
  obs_from_state,
  random_states,
  random_transitions,
  restore_params,
  rollout_real,
  sine_warm_starts,
  state_from_obs,
  state_limits,
  step_cost,
  tracking_params,
  traj_costs,
  uses_time,
  verification_starts,
  with_upright_tail,
  wrap,
)
from train.pilco.loop import Loop, run_loop, upright_at_end
from train.pilco.report import (
  evaluate_controller,
  hold_result,
  model_quality,
  train_pilco,
)

__all__ = [
  "ANGLE_DIMS",
  "CONFIG_CLS",
  "COSTS",
  "COST_NAMES",
  "N_STATE",
  "TRACK_KEYS",
  "Geometry",
  "Loop",
  "PILCOConfig",
  "act",
  "clip_state",
  "controller_params",
  "cost_saturating",
  "cost_table2_row6",
  "defaults_for",
  "evaluate_controller",
  "hanging_rest",
  "hanging_starts",
  "hold_result",
  "library_params",
  "library_starts",
  "linearise",
  "lqr",
  "main",
  "make_policy",
  "make_traj_search",
  "mjx_linearisation",
  "mjx_step_batch",
  "mjx_step_fn",
  "model_quality",
  "model_step",
  "obs_from_state",
  "random_states",
  "random_transitions",
  "restore_params",
  "rollout_real",
  "run_loop",
  "sine_warm_starts",
  "state_from_obs",
  "state_limits",
  "step_cost",
  "tracking_params",
  "train_pilco",
  "traj_costs",
  "upright_at_end",
  "uses_time",
  "verification_starts",
  "with_upright_tail",
  "wrap",
]
