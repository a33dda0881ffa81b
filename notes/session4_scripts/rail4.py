import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import mjx_envs

env = mjx_envs.make("double_cartpole_swingup")
B, T = 128, env.episode_length


def ep(k):
  s = env.reset(k)
  q0 = s.data.qpos
  v0 = s.data.qvel

  def body(s, kk):
    a = jnp.sign(jax.random.uniform(kk, (1,), minval=-1, maxval=1))
    s = env.step(s, a)
    return s, (s.data.qpos, s.data.qvel, a)

  s, (q, v, a) = jax.lax.scan(body, s, jax.random.split(k, T))
  return q0, v0, q, v, a


q0, v0, q, v, a = [np.asarray(t) for t in jax.jit(jax.vmap(ep))(jax.random.split(jax.random.PRNGKey(0), B))]
jump = np.abs(np.diff(q[:, :, 0], axis=1)).max(1) > 5
print("any |qvel| >= 1e3 left:", (np.abs(v) >= 1e3).any())
print("MJX one-step jumps > 5 m:", jump.sum(), "of", B)
m = env.mj_model
d = mujoco.MjData(m)
print("native opt", m.opt.iterations, m.opt.solver, m.opt.timestep, env.config.n_substeps)
nat = 0
first_div = []
for i in range(B):
  mujoco.mj_resetData(m, d)
  d.qpos[:] = q0[i]
  d.qvel[:] = v0[i]
  xs = []
  for t in range(T):
    d.ctrl[:] = a[i, t]
    for _ in range(env.config.n_substeps):
      mujoco.mj_step(m, d)
    xs.append(d.qpos[0])
  xs = np.array(xs)
  nat += np.abs(np.diff(xs)).max() > 5
  if jump[i] and len(first_div) < 3:
    t = np.argmax(np.abs(np.diff(q[i, :, 0])) > 5)
    first_div.append((i, t, q[i, t - 1], xs[t - 1], v[i, t - 1]))
print("native one-step jumps > 5 m with the same actions:", nat)
for r in first_div:
  print("ep", r[0], "t", r[1], "mjx q", np.round(r[2], 3), "native x", round(r[3], 3), "mjx v", np.round(r[4], 2))
