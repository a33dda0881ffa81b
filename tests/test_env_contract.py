"""One contract test over every registered env (after dm_control's suite_test)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_envs

NAMES = mjx_envs.names()
T = 12  # control steps per test rollout: enough to move, small to compile


@functools.cache
def _env(name):
  env = mjx_envs.make(name)

  def rollout(key):
    k_reset, k_act = jax.random.split(key)
    s0 = env.reset(k_reset)
    acts = jax.random.uniform(k_act, (T, 1), minval=-1.0, maxval=1.0)

    def body(s, a):
      s = env.step(s, a)
      return s, (s.obs, s.reward, s.done)

    _, out = jax.lax.scan(body, s0, acts)
    return s0.obs, out

  return env, jax.jit(rollout)


def test_registry_lists_the_five_tasks():
  assert NAMES == sorted(
    [
      "cartpole_balance",
      "cartpole_swingup",
      "cartpole_swingup_dmc",
      "double_cartpole_balance",
      "double_cartpole_swingup",
    ]
  )


@pytest.mark.parametrize("name", NAMES)
def test_contract(name):
  env, rollout = _env(name)
  obs0, (obs, rew, done) = rollout(jax.random.PRNGKey(0))
  # Shapes and dtypes match the declared sizes.
  assert obs0.shape == (env.observation_size,)
  assert obs.shape == (T, env.observation_size)
  assert obs.dtype == jnp.float32 and rew.dtype == jnp.float32
  assert rew.shape == (T,) and done.shape == (T,)
  assert env.action_size == 1
  assert env.dt == pytest.approx(env.config.physics_dt_s * env.config.n_substeps)
  # Finite everywhere.
  assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
  # No observation is constant over a random-action rollout.
  assert np.all(np.ptp(np.asarray(obs), axis=0) > 0), "an observation never changes"
  # Same key -> identical trajectory.
  obs0b, (obsb, rewb, doneb) = rollout(jax.random.PRNGKey(0))
  np.testing.assert_array_equal(obs, obsb)
  np.testing.assert_array_equal(rew, rewb)
  # Different keys -> different resets.
  obs0c, _ = rollout(jax.random.PRNGKey(1))
  assert not np.array_equal(obs0, obs0c)


@pytest.mark.parametrize("name", NAMES)
def test_jit_vmap_step_and_brax_wrappers(name):
  env = mjx_envs.make(name)
  keys = jax.random.split(jax.random.PRNGKey(0), 4)
  states = jax.jit(jax.vmap(env.reset))(keys)
  states = jax.jit(jax.vmap(env.step))(states, jnp.zeros((4, 1)))
  assert states.obs.shape == (4, env.observation_size)
  # Brax's own training wrappers take the env as it is.
  wrapped = mjx_envs.wrap_for_training(env)
  ws = jax.jit(wrapped.reset)(keys)
  ws = jax.jit(wrapped.step)(ws, jnp.zeros((4, 1)))
  assert ws.obs.shape == (4, env.observation_size)
  assert ws.pipeline_state.qpos.shape == (4, env.n_joints)
  assert "truncation" in ws.info and "steps" in ws.info


def test_observation_size_is_derived_not_typed():
  single = mjx_envs.make("cartpole_swingup")
  double = mjx_envs.make("double_cartpole_swingup")
  # x, ẋ, θ, θ̇, sin θ, cos θ  /  x, ẋ, θ1, θ̇1, θ2, θ̇2, sin/cos of both, y
  assert single.observation_size == 6
  assert double.observation_size == 11
  s = single.reset_to(jnp.array([0.3, 1.0]), jnp.array([-0.5, 2.0]))
  np.testing.assert_allclose(s.obs, [0.3, -0.5, 1.0, 2.0, np.sin(1.0), np.cos(1.0)], rtol=1e-6, atol=1e-7)
  # DMC observes as DeepMind Control does: sin/cos only, no wrapped angle (the
  # hanging start sits on the ±π wrap); x, ẋ, θ̇, sin θ, cos θ
  dmc = mjx_envs.make("cartpole_swingup_dmc")
  assert dmc.observation_size == 5
  s = dmc.reset_to(jnp.array([0.3, 3.1]), jnp.array([-0.5, 2.0]))
  np.testing.assert_allclose(s.obs, [0.3, -0.5, 2.0, np.sin(3.1), np.cos(3.1)], rtol=1e-6, atol=1e-7)
  with pytest.raises(ValueError, match="observe_angles"):
    mjx_envs.make("cartpole_swingup_dmc", observe_angles=1)


def test_control_step_is_n_substeps_of_physics():
  """One control step of n substeps equals n native mj_step calls."""
  import mujoco

  env = mjx_envs.make("cartpole_balance", n_substeps=3, physics_dt_s=0.005)
  assert env.dt == pytest.approx(0.015)
  s = env.reset_to(jnp.array([0.1, 0.2]), jnp.array([0.0, -0.3]))
  s = jax.jit(env.step)(s, jnp.array([0.5]))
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
  import mujoco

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
