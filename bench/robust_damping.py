"""Where a swing-up policy's damping robustness ends: success by joint, by factor, and the
all-at-once row broken down by the hinge damping and the latency it drew.

``python bench/robust_damping.py RUN_DIR [--episodes 200] [--seed 0]``

The perturbation table's damping rows scale every joint at once (``train.perturb``); this splits
them: the slider's damping and the hinge's apart, and every joint at ×1.5 and ×3 beside the rows'
×0.5 and ×2, each on the table's starts (MJX, the table's env, no noise, no push). Then the
all-at-once row on its own draws, its success per bin of the hinge's damping factor and, inside a
bin, per latency. The success rule is ``train.evaluate``'s.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np

import mjx_envs
from mjx_envs import geometry as geo
from train import evaluate as ev
from train import perturb as perturb_lib
from train import policies

# (label, damping factor per joint (slider, hinge))
SPLITS = (
  ("slider x2", (2.0, 1.0)),
  ("hinge x2", (1.0, 2.0)),
  ("every joint x2 (the row)", (2.0, 2.0)),
  ("every joint x1.5", (1.5, 1.5)),
  ("hinge x2.5", (1.0, 2.5)),
  ("every joint x3", (3.0, 3.0)),
)
HINGE_BINS = ((0.5, 1.0), (1.0, 1.4), (1.4, 1.7), (1.7, 2.0 + 1e-6))


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("run_dir")
  p.add_argument("--episodes", type=int, default=200)
  p.add_argument("--seed", type=int, default=0)
  a = p.parse_args(argv)
  algo, cfg, env_name, over, params, step = ev.load_run(a.run_dir, "best")
  env0 = mjx_envs.make(env_name, **over)
  if env0.family != "single":
    p.error(f"{env_name}: expected a single-pole swing-up (slider and one hinge)")
  tover = {**over, **perturb_lib.table_overrides(env0.config)}
  env = mjx_envs.make(env_name, **tover)
  pol = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
  secs = env0.config.episode_seconds
  kw = dict(episodes=a.episodes, seconds=secs, seed=a.seed)
  base = perturb_lib.rows(env, a.episodes, secs, a.seed, ["nominal"])["nominal"]
  print(f"{env_name} ({algo}, best at {step:,} steps), {a.episodes} table starts, {secs:g} s, MJX")
  for label, factors in SPLITS:
    plant = base.replace(damping_scale=np.tile(np.asarray(factors, np.float32), (a.episodes, 1)))
    r = ev.evaluate_policy(env_name, tover, pol, perturbation=plant, **kw)
    fail = ~r["_success"]
    closest = ""
    if fail.any():  # how near the top the failed episodes came: min |θ| over the episode
      th = np.abs(geo.wrap_angle(r["_traj"]["qpos"][fail, :, 1]))
      closest = f"; failed episodes' closest approach to upright: median {np.median(th.min(axis=1)):.2f} rad"
    print(f"  {label}: success {100 * r['success_rate']:.1f} % (rail {100 * r['rail_rate']:.1f} %){closest}")
  plant = perturb_lib.rows(env, a.episodes, secs, a.seed, ["all"])["all"]
  r = ev.evaluate_policy(env_name, tover, pol, perturbation=plant, **kw)
  ok, hinge, lat = r["_success"], np.asarray(plant.damping_scale)[:, 1], np.asarray(plant.latency_steps)
  print(f"  all at once: success {100 * r['success_rate']:.1f} %, by the hinge's damping factor:")
  for lo, hi in HINGE_BINS:
    m = (hinge >= lo) & (hinge < hi)
    by_lat = ", ".join(
      f"latency {k}: {100 * ok[m & (lat == k)].mean():.0f} % of {(m & (lat == k)).sum()}"
      for k in range(perturb_lib.MAX_LATENCY_STEPS + 1)
      if (m & (lat == k)).any()
    )
    print(f"    ×[{lo:g}, {min(hi, 2.0):g}): {100 * ok[m].mean():.1f} % of {m.sum()} ({by_lat})")
  return 0


if __name__ == "__main__":
  sys.exit(main())
