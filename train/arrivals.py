"""What a double swing-up thrower delivers at the top: ``python -m train.arrivals RUN_DIR --out FILE.npy``
(also typed ``python -m train.throw_catch arrivals ...``).

Records the states in which a run's policy brings the tip up through ``--min-tip-m`` (each pass
of each episode, task as registered) into a ``.npy`` bank, a data-driven start distribution:
train a catcher on it with ``python -m train.ppo --env double_cartpole_balance --init file:FILE.npy``.
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

import mjx_envs
from mjx_envs import geometry
from toolkit import io as run_io
from train import evaluate as ev
from train import policies
from train import rollout as rollout_lib


def rollout_states(env, policy, x0, n_steps: int, key):
  """Closed-loop episodes from starts ``x0 (B, 2n)``: ``(qpos, qvel, alive)``, each ``(B, T, ...)``
  (after each control step; frozen after an episode ends)."""
  n, x0 = env.n_joints, jnp.asarray(x0)
  out = rollout_lib.episodes_fn(env, policy, n_steps)(x0[:, :n], x0[:, n:], jax.random.split(key, x0.shape[0]))
  return tuple(np.asarray(out[k]) for k in ("qpos", "qvel", "alive"))


def arrival_states(qpos, qvel, alive, geom: geometry.PoleGeometry, min_tip_m: float, max_abs_x_m: float):
  """States ``(K, 6)`` (x, θ1, θ2 wrapped, ẋ, θ̇1, θ̇2) at each step where the tip rises
  through ``min_tip_m`` (below at t-1, at or above at t), the cart within ``max_abs_x_m``."""
  tip = geometry.tip_height(qpos, geom)
  up = (tip[:, 1:] >= min_tip_m) & (tip[:, :-1] < min_tip_m) & (alive[:, 1:] > 0)
  up &= np.abs(qpos[:, 1:, 0]) <= max_abs_x_m
  e, t = np.nonzero(up)
  q, v = qpos[e, t + 1], qvel[e, t + 1]
  th = geometry.wrap_angle(q[:, 1:3])
  return np.concatenate([q[:, :1], th, v], axis=1).astype(np.float32)


def main(argv=None, prog: str = "python -m train.arrivals") -> int:
  """Write the arrival bank of a run folder; 1 when no pass reached the height."""
  p = argparse.ArgumentParser(
    prog=prog,
    description="Record the states in which a double swing-up run's policy brings the tip up "
    "through --min-tip-m (each pass of each episode, task as registered) into a .npy "
    "bank; train a catcher on them with `python -m train.ppo --env "
    "double_cartpole_balance --init file:FILE.npy`.",
  )
  p.add_argument("run_dir")
  p.add_argument("--out", required=True, help=".npy file to write (atomically)")
  p.add_argument("--episodes", type=int, default=512)
  p.add_argument("--seconds", type=float, default=15.0)
  p.add_argument("--init", default="swingup_noise")
  p.add_argument("--min-tip-m", type=float, default=1.08, help="tip height a pass must rise through, m (max 1.2)")
  p.add_argument("--max-abs-x-m", type=float, default=0.8, help="keep passes with the cart at most this far out, m")
  p.add_argument("--seed", type=int, default=50_000)
  p.add_argument("--checkpoint", default="best")
  a = p.parse_args(argv)
  if a.episodes < 1:
    p.error(f"--episodes {a.episodes}: expected >= 1")
  if not 0 < a.min_tip_m < 1.2:
    p.error(f"--min-tip-m {a.min_tip_m}: expected in (0, 1.2)")
  if not a.out.endswith(".npy"):
    p.error(f"--out {a.out!r}: expected a .npy path")
  algo, cfg, env_name, _, params, step = ev.load_run(a.run_dir, a.checkpoint)
  if not env_name.startswith("double"):
    p.error(f"{a.run_dir}: a {env_name} run; expected a double cart-pole run")
  try:
    env = mjx_envs.make(env_name, init=a.init)
  except ValueError as e:
    p.error(f"--init: {e}")
  policy = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
  k0, k1 = jax.random.split(jax.random.PRNGKey(a.seed))
  x0 = jax.vmap(env.sample_start)(jax.random.split(k0, a.episodes))
  q, v, alive = rollout_states(env, policy, x0, int(round(a.seconds / env.dt)), k1)
  s = arrival_states(q, v, alive, env.geometry, a.min_tip_m, a.max_abs_x_m)
  if not len(s):
    print(f"no pass through {a.min_tip_m} m in {a.episodes} episodes: nothing written", file=sys.stderr)
    return 1
  run_io.write_npy(a.out, s)
  print(
    f"{len(s)} arrivals (tip up through {a.min_tip_m} m, |x| <= {a.max_abs_x_m} m) from "
    f"{a.episodes} {a.init} episodes of {a.seconds:.0f} s, checkpoint {step:,}: {a.out}"
  )
  return 0


if __name__ == "__main__":
  sys.exit(main())
