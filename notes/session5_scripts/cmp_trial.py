import sys

import jax
import numpy as np

import mjx_envs
from train import evaluate as ev
from train import pilco

run = sys.argv[1]
algo, cfg, env_name, over, params, step = ev.load_run(run)
pol = pilco.controller_params(pilco.restore_params(params))
env = mjx_envs.make(env_name, init="swingup_noise")
k_start, _ = jax.random.split(jax.random.PRNGKey(cfg.seed + 10_000))
x0 = jax.vmap(env._init.sample)(jax.random.split(k_start, 100))
S, A = pilco.rollout_real(env, cfg, pol, x0, 100)
S = np.asarray(S)
up = pilco.upright_at_end(pilco.Geometry(env), S, env.dt)
print("rollout_real 5 s upright_at_end:", up.mean())
out = ev.evaluate_policy(
  env_name,
  {},
  pilco.make_policy(cfg, 11, 1, params),
  episodes=100,
  init="swingup_noise",
  seconds=5.0,
  seed=cfg.seed + 10_000,
)
q = out["_traj"]["qpos"]
print("evaluate 5 s: start equal", np.allclose(out["_traj"]["qpos"][:, 0], S[:, 1, :3], atol=1e-4))
up2 = pilco.upright_at_end(pilco.Geometry(env), np.concatenate([q, np.zeros_like(q)], -1), env.dt)
print("evaluate 5 s upright_at_end:", up2.mean(), "alive end", out["_traj"]["alive"][:, -1].mean())
d = np.abs(q[:, :, 0] - S[:, 1:, 0]).max(1)
print("max |x diff| per episode (first 10):", np.round(d[:10], 3))
