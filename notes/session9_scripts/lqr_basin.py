"""Diagnostic: how much of each start family a true-model discrete LQR (50 ms ZOH) catches."""

import sys

import jax.numpy as jnp
import mujoco
import numpy as np
import scipy.linalg as sl

import mjx_envs
from mjx_envs.cartpole import load_mj_model
from train.throw_catch import hold_test_policy

env = mjx_envs.make("double_cartpole_swingup")
m = load_mj_model(env.config)
d = mujoco.MjData(m)
d.qpos[:] = 0
d.qvel[:] = 0
d.ctrl[:] = 0
mujoco.mj_forward(m, d)
nx = 2 * m.nv
A1 = np.zeros((nx, nx))
B1 = np.zeros((nx, m.nu))
mujoco.mjd_transitionFD(m, d, 1e-6, True, A1, B1, None, None)
n = env.config.n_substeps
A = np.linalg.matrix_power(A1, n)
B = sum(np.linalg.matrix_power(A1, k) @ B1 for k in range(n))
q = [float(v) for v in (sys.argv[1] if len(sys.argv) > 1 else "1,20,20,0.1,1,1").split(",")]
R = np.array([[float(sys.argv[2]) if len(sys.argv) > 2 else 1.0]])
Q = np.diag(q)
P = sl.solve_discrete_are(A, B, Q, R)
K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
print("eig A (per step):", np.round(np.abs(np.linalg.eigvals(A)), 3))
print("K", np.round(K, 3), "closed-loop |eig|", np.round(np.abs(np.linalg.eigvals(A - B @ K)), 3))
Kj = jnp.asarray(K[0], jnp.float32)


def policy(obs, key):
  # obs: x, xd, th1, th1d, th2, th2d, ...
  s = jnp.stack([obs[..., 0], obs[..., 2], obs[..., 4], obs[..., 1], obs[..., 3], obs[..., 5]], -1)
  return jnp.clip(-(s @ Kj), -1, 1)[..., None], {}


for init in (
  sys.argv[3] if len(sys.argv) > 3 else "balance,catcher,handover,arrival,reversed_fall_1s,reversed_fall"
).split(","):
  r = hold_test_policy("double_cartpole_swingup", {}, policy, episodes=256, init=init, seconds=15, hold_min_s=5, seed=1)
  print(
    f"{init:20s} held {100 * r['success_rate']:.1f} %  upright {100 * r['upright_held_rate']:.1f} %  rail {100 * r['rail_rate']:.1f} %"
  )
