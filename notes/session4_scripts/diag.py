import sys

import numpy as np

from train import evaluate as ev
from train import pilco

run = sys.argv[1]
algo, cfg, env_name, over, params, step = ev.load_run(run)
pol = pilco.make_policy(cfg, 11, 1, params)
out = ev.evaluate_policy(
  env_name,
  {k: v for k, v in over.items() if k != "init"},
  pol,
  episodes=100,
  init="swingup_noise",
  seconds=30.0,
  seed=cfg.seed + 10_000,
)
env = out["_env"]
q = out["_traj"]["qpos"]
dt = env.dt
h = pilco.hold_result(env, out["_traj"], 20.0)
print(h)
x = q[..., 0]
rail = np.abs(x) >= env.mj_model.jnt_range[0, 1] - ev.RAIL_MARGIN_M
tip = env._l1 * np.cos(q[..., 1]) + env._l2 * np.cos(q[..., 1] + q[..., 2])
for i in np.where(rail.any(1))[0]:
  t_r = np.argmax(rail[i]) * dt
  up = tip[i] > 0.95 * (env._l1 + env._l2)
  t_up = np.argmax(up) * dt if up.any() else None
  print(
    f"ep {i}: first rail {t_r:.2f} s, first upright {t_up}, max|x| first 3 s {np.abs(x[i, :60]).max():.2f}, q0 {q[i, 0, 1:]}"
  )
print("max |x| during 0-4 s, all eps: pct 50/90/99", np.percentile(np.abs(x[:, :80]).max(1), [50, 90, 99]))
