"""The perturbation table: a fixed suite of plants a policy is scored on (``train.evaluate --perturb``).

Every row is one :class:`mjx_envs.cartpole.Perturbation` per episode, the same arrays for the MJX
and the native-MuJoCo backend (what each field changes has one home, ``mjx_envs.cartpole``):

============================  =====================================================================
row                           the plant, relative to the MJCF
============================  =====================================================================
``nominal``                   the MJCF's
``pole_mass_x0.8`` / ``x1.2`` every link's mass and inertia ×0.8 / ×1.2 (a density change)
``cart_mass_x0.8`` / ``x1.2`` the cart's mass and inertia ×0.8 / ×1.2
``damping_x0.5`` / ``x2``     every joint's damping (slider and hinges) ×0.5 / ×2
``gain_x0.85`` / ``x1.15``    the motor's force per unit action ×0.85 / ×1.15 (actions stay in ±1)
``latency_1`` / ``latency_2`` the motor applies the action decided 1 / 2 control steps earlier
                              (0 N before the first ones)
``obs_noise``                 Gaussian noise on the state the observation is made of, drawn every
                              control step, σ per channel :data:`NOISE_STD`
``push``                      one horizontal push on link 1's centre of mass for
                              :data:`PUSH_SECONDS`, starting at :data:`PUSH_AT_FRACTION` of the
                              episode, its impulse ``m_link1 ×`` :data:`PUSH_DELTA_V_MPS`
                              (single pole 25.1 N, double 21.0 N), its sign drawn per episode
``all``                       all at once, drawn per episode: each body's mass ×U(0.8, 1.2), each
                              joint's damping ×logU(0.5, 2), gain ×U(0.85, 1.15), latency
                              U{0, 1, 2}, the noise and the push
============================  =====================================================================

The policy sees the observation it was trained on: the table's env is the run's env with a queue of
:data:`MAX_LATENCY_STEPS` actions (observed only as far as the run's env observes them), the
suite's noise and no domain randomisation (:func:`table_overrides`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mjx_envs.cartpole import Perturbation
from toolkit import io

MAX_LATENCY_STEPS = 2
# σ per state channel (x m, θ rad, ẋ m/s, θ̇ rad/s): a 2048-count encoder is 3 mrad, and a
# velocity differenced over a 40 ms control step from such readings is good to ~0.1 rad/s.
NOISE_STD = {
  "single": (0.005, 0.005, 0.05, 0.1),
  "dmc": (0.005, 0.005, 0.05, 0.1),
  "double": (0.005, 0.005, 0.005, 0.05, 0.1, 0.1),
}
PUSH_SECONDS = 0.1
PUSH_DELTA_V_MPS = 0.5
PUSH_AT_FRACTION = 0.4
ALL_MASS = (0.8, 1.2)
ALL_DAMPING = (0.5, 2.0)
ALL_GAIN = (0.85, 1.15)

ROWS = (
  "nominal",
  "pole_mass_x0.8",
  "pole_mass_x1.2",
  "cart_mass_x0.8",
  "cart_mass_x1.2",
  "damping_x0.5",
  "damping_x2",
  "gain_x0.85",
  "gain_x1.15",
  "latency_1",
  "latency_2",
  "obs_noise",
  "push",
  "all",
)


def check_rows(names) -> tuple[str, ...]:
  """``names`` (None: every row) as a tuple; ValueError listing the valid rows for an unknown one."""
  if names is None:
    return ROWS
  names = tuple(names)
  bad = [n for n in names if n not in ROWS]
  if bad:
    raise ValueError(f"perturbation {', '.join(map(repr, bad))}: unknown; valid: {', '.join(ROWS)}")
  return names


def table_overrides(config) -> dict[str, Any]:
  """Env overrides of the table's env for a run's env config (its observation layout kept)."""
  fam = config.family()
  return dict(
    perturbed=True,
    max_latency_steps=max(config.max_latency_steps, MAX_LATENCY_STEPS),
    obs_noise_std=NOISE_STD[fam],
    dr_mass_scale=None,
    dr_damping_scale=None,
    dr_gain_scale=None,
    dr_latency=False,
    dr_push_force_n=None,
  )


def push_force_n(env) -> float:
  """The push's force on ``env``'s link 1, N (impulse ``m_link1 × PUSH_DELTA_V_MPS`` over ``PUSH_SECONDS``)."""
  return float(env.mj_model.body_mass[env.push_body]) * PUSH_DELTA_V_MPS / PUSH_SECONDS


def _links(env) -> np.ndarray:
  """Body ids of the links (every body below the cart)."""
  cart = int(env.mj_model.jnt_bodyid[0])
  return np.array([b for b in range(env.mj_model.nbody) if b not in (0, cart)])


def rows(env, episodes: int, seconds: float, seed: int, names=None) -> dict[str, Perturbation]:
  """Per row, one plant per episode (NumPy ``Perturbation``, leading axis ``episodes``), seeded.

  ``env``: the table's env (built with :func:`table_overrides`); ``seconds``: the episode length
  (the push starts at ``PUSH_AT_FRACTION`` of it).
  """
  names = check_rows(names)
  m = env.mj_model
  nb, nv = m.nbody, m.nv
  cart = int(m.jnt_bodyid[0])
  links = _links(env)
  n = int(episodes)
  ones = lambda *shape: np.ones((n, *shape), np.float32)
  rng = np.random.default_rng(seed)
  sign = np.where(rng.random(n) < 0.5, -1.0, 1.0).astype(np.float32)
  push_t = np.float32(round(PUSH_AT_FRACTION * seconds / env.config.physics_dt_s) * env.config.physics_dt_s)

  def plant(**kw) -> Perturbation:
    base = dict(
      mass_scale=ones(nb),
      damping_scale=ones(nv),
      gain_scale=ones(),
      latency_steps=np.zeros(n, np.int32),
      obs_noise_scale=np.zeros(n, np.float32),
      push_force_n=np.zeros(n, np.float32),
      push_start_s=np.full(n, push_t, np.float32),
      push_seconds=np.full(n, PUSH_SECONDS, np.float32),
    )
    base.update(kw)
    return Perturbation(**{k: np.asarray(v, np.int32 if k == "latency_steps" else np.float32) for k, v in base.items()})

  def scaled(bodies, f):
    s = ones(nb)
    s[:, bodies] = f
    return s

  push = sign * push_force_n(env)
  out = {}
  for name in names:
    if name == "nominal":
      out[name] = plant()
    elif name.startswith(("pole_mass_x", "cart_mass_x")):
      f = float(name.split("_x")[1])
      out[name] = plant(mass_scale=scaled(links if name.startswith("pole") else [cart], f))
    elif name.startswith("damping_x"):
      out[name] = plant(damping_scale=ones(nv) * float(name.split("_x")[1]))
    elif name.startswith("gain_x"):
      out[name] = plant(gain_scale=ones() * float(name.split("_x")[1]))
    elif name.startswith("latency_"):
      out[name] = plant(latency_steps=np.full(n, int(name.split("_")[1])))
    elif name == "obs_noise":
      out[name] = plant(obs_noise_scale=ones())
    elif name == "push":
      out[name] = plant(push_force_n=push)
    else:  # "all"
      mass = ones(nb)
      mass[:, 1:] = rng.uniform(*ALL_MASS, size=(n, nb - 1))
      lo, hi = (math.log(v) for v in ALL_DAMPING)
      out[name] = plant(
        mass_scale=mass,
        damping_scale=np.exp(rng.uniform(lo, hi, size=(n, nv))),
        gain_scale=rng.uniform(*ALL_GAIN, size=n),
        latency_steps=rng.integers(0, MAX_LATENCY_STEPS + 1, size=n),
        obs_noise_scale=ones(),
        push_force_n=push,
      )
  return out


def bar_plot(table: dict[str, dict[str, Any]], path: str, title: str) -> str:
  """Success rate per row as a horizontal bar chart (PNG, written atomically)."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  names = list(table)
  vals = [100.0 * (table[k]["success_rate"] or 0.0) for k in names]
  fig, ax = plt.subplots(figsize=(7, 0.32 * len(names) + 1.2))
  y = np.arange(len(names))[::-1]
  ax.barh(y, vals, color=["tab:green" if v >= 99.0 else "tab:orange" for v in vals])
  for yi, v in zip(y, vals):
    ax.text(min(v, 100.0) + 0.5, yi, f"{v:.1f}", va="center", fontsize=8)
  ax.set_yticks(y, names)
  ax.set_xlim(0, 110)
  ax.axvline(99.0, color="k", lw=0.6, ls="--")
  ax.set_xlabel("success rate [%]")
  ax.set_title(title, fontsize=9)
  fig.tight_layout()
  io.write_atomic(path, ".png", lambda fh: fig.savefig(fh, dpi=110, format="png"))
  plt.close(fig)
  return path
