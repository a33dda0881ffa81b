"""train.rollout compiles one episodes program per policy structure, and each policy's own weights drive it."""

import jax
import jax.numpy as jnp
import numpy as np

import mjx_envs
from train import rollout


def _linear(w, b):
  return lambda obs, key: (jnp.tanh(obs @ w + b)[..., None], {"unused": obs.sum()})


def test_policies_of_one_structure_share_a_program_and_keep_their_own_weights():
  env = mjx_envs.make("cartpole_balance")
  n = env.observation_size
  q0 = jnp.zeros((3, 2)).at[:, 1].set(jnp.array([0.05, -0.1, 0.15]))
  v0 = jnp.zeros((3, 2))
  keys = jax.random.split(jax.random.PRNGKey(0), 3)
  before = len(rollout._PROGRAMS)
  # weights are jax arrays (hoisted); a Python or NumPy scalar would be a literal of the program
  pols = [_linear(jnp.linspace(-1.0, 1.0, n) * s, jnp.float32(0.1 * s)) for s in (1.0, -2.0)]
  outs = [rollout.episodes_fn(env, p, 12)(q0, v0, keys) for p in pols]
  assert len(rollout._PROGRAMS) == before + 1  # the second policy reused the first one's program
  s0 = jax.jit(jax.vmap(env.reset_to))(q0, v0)
  for p, out in zip(pols, outs):
    # the first action is this policy's own on the start's observation (its weights, not the first's)
    np.testing.assert_allclose(np.asarray(out["action"][:, 0]), np.asarray(p(s0.obs, None)[0]), atol=1e-6)
  assert not np.allclose(np.asarray(outs[0]["qpos"]), np.asarray(outs[1]["qpos"]))
  # a longer episode runs as consecutive calls of the same program, continuing where each stopped
  long = rollout.episodes_fn(env, pols[0], 30, chunk_steps=12)(q0, v0, keys)
  assert len(rollout._PROGRAMS) == before + 1 and long["qpos"].shape == (3, 30, 2)
  np.testing.assert_array_equal(long["qpos"][:, :12], np.asarray(outs[0]["qpos"]))  # its first chunk
  np.testing.assert_array_equal(long["qpos0"], np.asarray(outs[0]["qpos0"]))
  # across the chunk boundary the motion goes on: each step's displacement ~ dt x its velocity, there as within
  q, v = long["qpos"], long["qvel"]
  err = np.abs(q[:, 1:] - q[:, :-1] - env.dt * v[:, 1:]).max(axis=(0, 2))
  assert err[11] <= 1.5 * np.delete(err, 11).max() + 1e-6
  # another structure (a hidden layer) is another program
  w1, w2 = jnp.ones((n, 4)) * 0.1, jnp.ones((4,)) * 0.2
  deeper = lambda obs, key: (jnp.tanh(jnp.tanh(obs @ w1) @ w2)[..., None], {})
  keys_of = [rollout.hoisted_step(p, n)[0].structure_key for p in (*pols, deeper)]
  assert keys_of[0] == keys_of[1] != keys_of[2]


def test_hoisted_step_equals_the_policy_with_its_carry():
  calls = jnp.arange(3.0)

  def step(obs, key, carry):
    return obs[:1] * calls[carry % 3], {}, carry + 1

  pol = lambda obs, key: (obs[:1], {})
  pol.step, pol.init_carry = step, jnp.int32(0)
  fn, consts, c0 = rollout.hoisted_step(pol, 4)
  assert [c.shape for c in consts] == [(3,)]
  obs = jnp.array([2.0, 0.0, 0.0, 0.0])
  a, c = fn(consts, obs, jax.random.PRNGKey(0), c0)
  a2, c2 = fn(consts, obs, jax.random.PRNGKey(0), c)
  assert (float(a[0]), int(c), float(a2[0]), int(c2)) == (0.0, 1, 2.0, 2)
