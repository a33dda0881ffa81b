import sys

import numpy as np

from train import evaluate as ev
from train import pilco

for run in sys.argv[1:]:
  algo, cfg, env_name, over, params, step = ev.load_run(run)
  out = ev.evaluate_policy(
    env_name,
    {k: v for k, v in over.items() if k != "init"},
    pilco.make_policy(cfg, 11, 1, params),
    episodes=100,
    init="swingup_noise",
    seconds=30.0,
    seed=cfg.seed + 10_000,
  )
  env, tr = out["_env"], out["_traj"]
  q = tr["qpos"]
  lim = env.mj_model.jnt_range[0, 1] - ev.RAIL_MARGIN_M
  hit = np.abs(q[..., 0]) >= lim
  t = np.where(hit.any(1), np.argmax(hit, 1) * env.dt, np.nan)
  h = pilco.hold_result(env, tr, 20.0)
  x0 = q[:, 0, 1:]
  print(run.split("/")[3], "held", h["success_rate"], "rail touch times", np.round(np.sort(t[~np.isnan(t)]), 2))
  bad = ~np.isnan(t)
  print("  starts of rail episodes (th1+pi, th2):", np.round(x0[bad][:8] + np.array([np.pi, 0]), 3).tolist())
