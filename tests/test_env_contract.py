"""One contract test over every registered env (after dm_control's suite_test)."""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mjx_envs

NAMES = mjx_envs.names()
T = 12  # control steps per test rollout: enough to move, small to compile
# Batch of resets: keys 0, 0 (same key -> same trajectory) and 1 (another key -> another start).
KEYS = jax.random.split(jax.random.PRNGKey(0), 2)
BATCH_KEYS = jnp.stack([KEYS[0], KEYS[0], KEYS[1]])


@functools.cache
def _rollout(name):
  """One compile per env: Brax's training wrappers (vmap, time limit, auto-reset) around the
  env, reset on ``BATCH_KEYS`` and ``T`` steps of random actions in one jitted scan."""
  env = mjx_envs.make(name)
  wrapped = mjx_envs.wrap_for_training(env)

  def rollout(keys, k_act):
    s0 = wrapped.reset(keys)
    acts = jax.random.uniform(k_act, (T, keys.shape[0], 1), minval=-1.0, maxval=1.0)

    def body(s, a):
      s = wrapped.step(s, a)
      return s, (s.obs, s.reward, s.done)

    s, out = jax.lax.scan(body, s0, acts)
    return s0.obs, out, s

  run = jax.jit(rollout)
  first = jax.tree.map(np.asarray, run(BATCH_KEYS, KEYS[1]))
  return env, run, first


def test_registry_lists_the_six_tasks():
  assert NAMES == sorted(
    [
      "cartpole_balance",
      "cartpole_swingup",
      "cartpole_swingup_robust",
      "cartpole_swingup_dmc",
      "double_cartpole_balance",
      "double_cartpole_swingup",
    ]
  )


@pytest.mark.parametrize("name", NAMES)
def test_contract(name):
  env, _, (obs0, (obs, rew, done), _) = _rollout(name)
  B = BATCH_KEYS.shape[0]
  # Shapes and dtypes match the declared sizes.
  assert obs0.shape == (B, env.observation_size)
  assert obs.shape == (T, B, env.observation_size)
  assert obs.dtype == jnp.float32 and rew.dtype == jnp.float32
  assert rew.shape == (T, B) and done.shape == (T, B)
  assert env.action_size == 1
  assert env.dt == pytest.approx(env.config.physics_dt_s * env.config.n_substeps)
  # Finite everywhere.
  assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
  # No observation is constant over a random-action rollout.
  assert np.all(np.ptp(obs, axis=0) > 0), "an observation never changes"
  # Same key -> identical trajectory (the same actions drive rows 0 and 1).
  np.testing.assert_array_equal(obs0[0], obs0[1])
  # Different keys -> different resets.
  assert not np.array_equal(obs0[0], obs0[2])


@pytest.mark.parametrize("name", NAMES)
def test_same_key_same_trajectory_across_calls(name):
  _, run, (obs0, (obs, rew, done), _) = _rollout(name)
  obs0b, (obsb, rewb, doneb), _ = run(BATCH_KEYS, KEYS[1])  # the compiled program again
  np.testing.assert_array_equal(obs0, obs0b)
  np.testing.assert_array_equal(obs, obsb)
  np.testing.assert_array_equal(rew, rewb)
  np.testing.assert_array_equal(done, doneb)


@pytest.mark.parametrize("name", NAMES)
def test_jit_vmap_step_and_brax_wrappers(name):
  """The env is a Brax env: Brax's own training wrappers (vmap, time limit, auto-reset) take it
  as it is, and the vmapped state carries Brax's fields."""
  env, _, (_, (obs, _, done), final) = _rollout(name)
  B = BATCH_KEYS.shape[0]
  assert obs.shape == (T, B, env.observation_size)
  assert final.pipeline_state.qpos.shape == (B, env.n_joints)
  assert "truncation" in final.info and "steps" in final.info
  # the time-limit wrapper counts the steps of the running episode (the auto-reset restarts it)
  ran_through = ~done[:-1].any(axis=0)
  np.testing.assert_array_equal(final.info["steps"][ran_through], T)
  assert np.all((final.info["steps"] >= 1) & (final.info["steps"] <= T))


def test_observation_size_is_derived_not_typed():
  single = mjx_envs.make("cartpole_swingup")
  double = mjx_envs.make("double_cartpole_swingup")
  # x, ẋ, θ, θ̇, sin θ, cos θ  /  x, ẋ, θ1, θ̇1, θ2, θ̇2, sin/cos of both, y
  assert single.observation_size == 6
  assert double.observation_size == 11
  # (jitted: an eager reset_to dispatches mjx.forward op by op, far slower than one compile)
  s = jax.jit(single.reset_to)(jnp.array([0.3, 1.0]), jnp.array([-0.5, 2.0]))
  np.testing.assert_allclose(s.obs, [0.3, -0.5, 1.0, 2.0, np.sin(1.0), np.cos(1.0)], rtol=1e-6, atol=1e-7)
  # DMC observes as DeepMind Control does: sin/cos only, no wrapped angle (the
  # hanging start sits on the ±π wrap); x, ẋ, θ̇, sin θ, cos θ
  dmc = mjx_envs.make("cartpole_swingup_dmc")
  assert dmc.observation_size == 5
  s = jax.jit(dmc.reset_to)(jnp.array([0.3, 3.1]), jnp.array([-0.5, 2.0]))
  np.testing.assert_allclose(s.obs, [0.3, -0.5, 2.0, np.sin(3.1), np.cos(3.1)], rtol=1e-6, atol=1e-7)
  with pytest.raises(ValueError, match="observe_angles"):
    mjx_envs.make("cartpole_swingup_dmc", observe_angles=1)


def test_control_step_is_n_substeps_of_physics():
  """One control step of n substeps equals n native mj_step calls."""
  env = mjx_envs.make("cartpole_balance", n_substeps=3, physics_dt_s=0.005)
  assert env.dt == pytest.approx(0.015)
  s = jax.jit(lambda q, v, a: env.step(env.reset_to(q, v), a))(
    jnp.array([0.1, 0.2]), jnp.array([0.0, -0.3]), jnp.array([0.5])
  )
  m = env.mj_model
  d = mujoco.MjData(m)
  d.qpos[:] = [0.1, 0.2]
  d.qvel[:] = [0.0, -0.3]
  d.ctrl[:] = 0.5 * 3.0
  for _ in range(3):
    mujoco.mj_step(m, d)
  np.testing.assert_allclose(s.data.qpos, d.qpos, atol=2e-5)
  np.testing.assert_allclose(s.data.qvel, d.qvel, atol=2e-4)
  np.testing.assert_allclose(s.data.time, 0.015, atol=1e-6)


@pytest.mark.parametrize("name", ["double_cartpole_balance", "cartpole_swingup_dmc"])
def test_tip_height_matches_mujoco_site(name):
  env = mjx_envs.make(name)
  m = env.mj_model
  d = mujoco.MjData(m)
  rng = np.random.default_rng(0)
  for _ in range(20):
    q = rng.uniform(-np.pi, np.pi, m.nq)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    want = d.site("tip").xpos[2] - m.body("cart").pos[2]
    assert float(env.tip_height(jnp.asarray(q, jnp.float32))) == pytest.approx(want, abs=1e-5)
