import dataclasses
import sys

from train import evaluate as ev
from train import pilco

run = sys.argv[1]
algo, cfg, env_name, over, params, step = ev.load_run(run)
for T in [float(t) for t in sys.argv[2].split(",")]:
  c = dataclasses.replace(cfg, track_temperature=T)
  out = ev.evaluate_policy(
    env_name,
    {k: v for k, v in over.items() if k != "init"},
    pilco.make_policy(c, 11, 1, params),
    episodes=100,
    init="swingup_noise",
    seconds=30.0,
    seed=cfg.seed + 10_000,
  )
  h = pilco.hold_result(out["_env"], out["_traj"], 20.0)
  print(f"T={T}: held {h['success_rate']:.2f} rail {h['rail_rate']:.2f} jitter {out['action_jitter']:.3f}", flush=True)
