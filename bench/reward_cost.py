"""Cost of a reward in the env step: ``double_cartpole_swingup`` with REWARD vs a baseline reward.

For each reward, in the same process and taking turns (so both see the same load): jit of
``jax.vmap(env.step)`` over ``--batch`` envs (training env: the rail as an end rule at
0.95 m, as the throw-catch runs use it), warmed up once, then the best of ``--repeats``
timings of ``--steps`` steps. Prints ms per batched step and the ratio to the baseline.

    python bench/reward_cost.py                                  # swingup_manifold_alive vs swingup_catch_alive
    python bench/reward_cost.py --reward swingup_manifold_alive --wrap atan2   # the first version's wrap

``--wrap atan2`` measures ``swingup_manifold_alive`` with the angle differences wrapped by
``mjx_envs.geometry.wrap_angle`` (atan2 of sin and cos over the whole bank) instead of the rounding it
ships with: the reason it does not.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax
import jax.numpy as jnp

import mjx_envs
from mjx_envs import geometry
from mjx_envs import rewards as rw


def _atan2_distance2(s, bank):
  b = jnp.asarray(bank)
  own = (s.x, s.theta1, s.theta2, s.x_dot, s.theta1_dot, s.theta2_dot)
  d2 = jnp.zeros(b.shape[:1], jnp.float32)
  for i, (v, sc) in enumerate(zip(own, rw.MANIFOLD_SCALE)):
    if sc:
      diff = b[:, i] - v
      d2 = d2 + ((geometry.wrap_angle(diff) if i in (1, 2) else diff) / sc) ** 2
  return jnp.min(d2)


def timer(reward: str, batch: int, steps: int):
  env = mjx_envs.make("double_cartpole_swingup", reward=reward, end_at_rail=True, rail_limit_m=0.95)
  s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), batch))
  step = jax.jit(jax.vmap(env.step))
  a = jnp.zeros((batch, 1))
  jax.block_until_ready(step(s0, a).obs)

  def run():
    s, t = s0, time.perf_counter()
    for _ in range(steps):
      s = step(s, a)
    jax.block_until_ready(s.obs)
    return (time.perf_counter() - t) / steps * 1e3

  return run


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--reward", default="swingup_manifold_alive")
  p.add_argument("--baseline", default="swingup_catch_alive")
  p.add_argument("--wrap", choices=("round", "atan2"), default="round")
  p.add_argument("--batch", type=int, default=512)
  p.add_argument("--steps", type=int, default=20)
  p.add_argument("--repeats", type=int, default=3)
  a = p.parse_args(argv)
  if a.wrap == "atan2":
    rw.manifold_distance2 = _atan2_distance2  # the reward looks it up at trace time
  runs = {r: timer(r, a.batch, a.steps) for r in (a.baseline, a.reward)}
  best = {r: float("inf") for r in runs}
  for _ in range(a.repeats):
    for r, f in runs.items():
      best[r] = min(best[r], f())
  for r in runs:
    print(f"{r:28s} {best[r]:8.2f} ms per {a.batch}-env step")
  print(f"ratio {a.reward} ({a.wrap} wrap) / {a.baseline}: {best[a.reward] / best[a.baseline]:.2f}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
