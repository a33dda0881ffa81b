"""Where does a double swing-up policy hold? Upright-at-the-end rates by start family.

    python notes/session6_scripts/diag_starts.py RUN_DIR [--checkpoint best]

For each init (reversed_fall bank, swingup_noise hanging, handover box) on the
task as registered (joint-limit rail): 128 episodes of 15 s; prints the share
upright (tip > 0.95 max) over the last 5 s, the share ever upright, and the mean
time spent upright.
"""

import sys

import numpy as np

from train import evaluate as ev
from train import policies

run = sys.argv[1]
ck = sys.argv[sys.argv.index("--checkpoint") + 1] if "--checkpoint" in sys.argv else "best"
algo, cfg, env_name, _, params, step = ev.load_run(run, ck)
import mjx_envs  # noqa: E402

env = mjx_envs.make(env_name)
pol = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
print(f"{run} checkpoint {step:,}")
for init in ("reversed_fall", "swingup_noise", "handover"):
  r = ev.evaluate_policy(env_name, {}, pol, episodes=128, init=init, seconds=15.0, seed=7)
  q = r["_traj"]["qpos"]
  tip = 0.6 * np.cos(q[..., 1]) + 0.6 * np.cos(q[..., 1] + q[..., 2])
  up = tip > 0.95 * 1.2
  T = up.shape[1]
  last = up[:, T - int(5 / env.dt) :].all(1)
  print(
    f"  {init:14s} held last 5 s {100 * last.mean():5.1f} %  ever up {100 * up.any(1).mean():5.1f} %  "
    f"time up {up.mean() * 15:4.1f} s of 15  max tip {tip.max(1).mean():.2f} m"
  )
