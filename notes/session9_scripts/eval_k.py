import dataclasses
import sys

import jax.numpy as jnp
import numpy as np

import mjx_envs
from train import cem_swingup as cs
from train import evaluate as ev
from train import pilco
from train.throw_catch import _ppo_policy, hold_test_policy

CAT = "/tmp/s7/cat/double_cartpole_balance-ppo-20261217-110414"
cfg = cs._with_catcher_fields(dataclasses.replace(cs.defaults_for("double_cartpole_swingup"), catcher_run=CAT))
_, _, _, _, cp, _ = ev.load_run(CAT, "best")
catcher = _ppo_policy(cs._catcher_cfg(cfg), 11, 1, cp[0], cp[1], True)
sr = cs.Search(cfg, catcher)
U = cs.interp_knots(jnp.asarray(np.load(sys.argv[1]), jnp.float32), sr.n)
S = sr.record(U, jnp.asarray(cs.hanging(np.zeros((1, 2)))[0]))
th = np.load(sys.argv[2])
K = cs.interp_knots(jnp.asarray(th, jnp.float32).reshape(cfg.gain_knots, 6), sr.n) * jnp.asarray(cs.GAIN_SCALE)
pol = cs.make_policy(cfg, 11, 1, (U, K, S, cp[0], cp[1]))
for init in ("swingup_noise", "thrower"):
  r = hold_test_policy(
    "double_cartpole_swingup", {}, pol, episodes=100, init=init, seconds=30, hold_min_s=20, seed=40000
  )
  print(init, {k: r[k] for k in ("success_rate", "upright_held_rate", "rail_rate")}, flush=True)
env = mjx_envs.make("double_cartpole_swingup", init="swingup_noise")
e = pilco.evaluate_controller(dataclasses.replace(cfg, eval_episodes=100), env, pol, seed=10000)
print("pilco-style hold", e["hold"])
print("train.evaluate success", e["res"]["success_rate"])
