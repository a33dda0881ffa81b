"""Registry of tasks: ``make(name, **overrides)`` and ``names()``.

Each task has exactly one default config, here. Why each default:

* ``cartpole_balance`` — Table 2 balance reward (positive per step, so ending
  early is always worse than surviving), Table 3 level (3) starts (the hardest
  level, where the balance is evaluated), angle rule 0.6 rad: it must
  contain every level-(3) start (|θ| ≤ 0.3 rad, moving at up to 1.8 rad/s, which
  carries the pole to ≈ 0.35 rad before the cart can stop it); Table 2's own
  0.15 rad only contains level (1). 15 s episodes (§2.5.1).
* ``cartpole_swingup`` — ``swingup_1_alive``: Table 2 swing-up (1),
  ``2·exp(cos θ) - θ^2``, plus 10 per step, with the rail as an end rule.
  Trained with PPO (same settings; the runs: docs/cartpole_swingup_and_balance.md),
  row (1) as printed swings up but, with the rail as a joint limit, the learner
  bounces the cart off the stop to pump energy; row (2) learns slower and
  bounces too; row (1) + 10 with the rail ending the episode succeeds without
  touching the rail. The +10 keeps every step's reward positive, so ending at the
  rail is always a loss (row (1) is negative when hanging, which would make
  ending early attractive). Starts from Table 1's noise (any angle, moving)
  so that every part of the state space is seen from the first update. 10 s.
* ``double_cartpole_balance`` — Table 2 double balance with its own end rule
  (y < 1.02 m), Table 3 double-balance starts, rail ends the episode. 15 s.
* ``double_cartpole_swingup`` — Table 2 double swing-up (2), a dense penalty
  on both absolute link angles (row 5's -1 per step is a sparse
  reach-the-top reward, kept selectable for a thrower), hanging starts with
  §2.4.3 thrower noise, rail as a joint limit. 15 s.
* ``cartpole_swingup_robust`` — ``cartpole_swingup`` trained for a real cart: per episode,
  the masses (×0.8–1.2 each body), joint damping (×0.4–2.5, wider than the perturbation
  table's ×0.5 / ×2 so that its rows are not at the edge), motor gain (×0.85–1.15) and the
  action latency (0, 1 or 2 control steps) are drawn, sensor noise is on (σ as the table's,
  ``train/perturb.py``) and one push (up to ±25 N for 0.1 s on the pole) comes at a random
  time; the two actions still queued are observed, and the last three readings of the sensed
  state (``observed_states``: how the velocities change under the actions taken shows the plant;
  26 inputs); an action-rate penalty of 0.05 per unit². Trained with γ 0.99 and an entropy cost
  of 0.01 (``train/defaults.py``; γ 0.99 with 0.001 stayed at 0 %).
  Variants tried and their tables: docs/robust_policies.md.
* ``cartpole_swingup_dmc`` — DeepMind Control Suite's cartpole swing-up as
  it is there: ±1.8 m rail as a joint limit, smooth reward, 10 ms control
  step, 1000-step episodes, and DMC's observation: sin/cos of the angle, not
  the wrapped angle itself (the hanging start sits on the wrap at ±π, so that
  input flipped sign from one episode to the next and on every turn).
"""

from __future__ import annotations

import dataclasses

from mjx_envs.cartpole import CartPole, CartPoleConfig

# the single pole's swing-up (Table 1), also the base of its robust variant
_SWINGUP = CartPoleConfig(
  model="cartpole",
  reward="swingup_1_alive",
  init="swingup_noise",
  physics_dt_s=0.01,
  n_substeps=4,
  episode_seconds=10.0,
  angle_limit_rad=None,
  end_at_rail=True,
)

_DEFAULTS: dict[str, CartPoleConfig] = {
  "cartpole_balance": CartPoleConfig(
    model="cartpole",
    reward="balance",
    init="balance_3",
    physics_dt_s=0.01,
    n_substeps=4,
    episode_seconds=15.0,
    angle_limit_rad=0.6,
    end_at_rail=True,
  ),
  "cartpole_swingup": _SWINGUP,
  "double_cartpole_balance": CartPoleConfig(
    model="double_cartpole",
    reward="balance",
    init="balance",
    physics_dt_s=0.01,
    n_substeps=5,
    episode_seconds=15.0,
    min_tip_height_m=1.02,
    end_at_rail=True,
  ),
  "double_cartpole_swingup": CartPoleConfig(
    model="double_cartpole",
    reward="swingup_2",
    init="thrower",
    physics_dt_s=0.01,
    n_substeps=5,
    episode_seconds=15.0,
    end_at_rail=False,
  ),
  # the swing-up with domain randomisation, latency and an action-rate penalty (docs/robust_policies.md)
  "cartpole_swingup_robust": dataclasses.replace(
    _SWINGUP,
    max_latency_steps=2,
    observed_actions=2,
    observed_states=3,
    obs_noise_std=(0.005, 0.005, 0.05, 0.1),
    dr_mass_scale=(0.8, 1.2),
    dr_damping_scale=(0.4, 2.5),
    dr_gain_scale=(0.85, 1.15),
    dr_latency=True,
    dr_push_force_n=25.0,
    action_rate_cost=0.05,
  ),
  "cartpole_swingup_dmc": CartPoleConfig(
    model="cartpole_dmc",
    reward="dmc_smooth",
    init="dmc",
    physics_dt_s=0.01,
    n_substeps=1,
    episode_seconds=10.0,
    end_at_rail=False,
    rail_limit_m=1.8,
    observe_angles=False,
  ),
}


def names() -> list[str]:
  """Registered task names, sorted."""
  return sorted(_DEFAULTS)


def default_config(name: str) -> CartPoleConfig:
  """A fresh copy of the task's default config (frozen, never shared state)."""
  if name not in _DEFAULTS:
    raise ValueError(f"unknown env {name!r}; valid names: {', '.join(names())}")
  return dataclasses.replace(_DEFAULTS[name])


def make(name: str, **overrides) -> CartPole:
  """Build task ``name`` with its default config, fields replaced by ``overrides``.

  Raises:
    ValueError: unknown name (lists the valid names), unknown override key
      (lists the valid keys), or a value out of range (names the field).
  """
  cfg = default_config(name)
  valid = [f.name for f in dataclasses.fields(cfg)]
  unknown = sorted(set(overrides) - set(valid))
  if unknown:
    raise ValueError(f"unknown override(s) {unknown} for env {name!r}; valid keys: {', '.join(valid)}")
  return CartPole(dataclasses.replace(cfg, **overrides))
