"""Rewards against hand-computed Table 2 values; end rules; starts; bad input."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_envs
from mjx_envs import cartpole as cp
from mjx_envs import geometry as geo
from mjx_envs import initial_states as inits
from mjx_envs import rewards as rw


def _ps(x=0.0, xd=0.0, t1=0.0, t1d=0.0, t2=0.0, t2d=0.0, y=0.0, u=0.0):
  f = lambda v: jnp.float32(v)
  return rw.PoleState(
    f(x), f(xd), geo.wrap_angle(f(t1)), f(t1d), geo.wrap_angle(f(t2)), f(t2d), f(y), jnp.array([u], jnp.float32)
  )


def _r(name, fam, s):
  return float(rw.combine(name, rw.BY_FAMILY[fam][name](s)))


# Values computed by hand from the Table 2 formulas (see comments).
def test_balance_reward_by_hand():
  # 1 - 0.6*0.25 - 0.01*0.04 - 0.01*1 - 0.01*4 = 0.7996
  assert _r("balance", "single", _ps(x=0.5, t1=0.2, xd=1.0, t1d=-2.0)) == pytest.approx(0.7996, abs=1e-6)


def test_swingup_1_by_hand_and_full_turn():
  # 2 e^{cos 1} - 1 = 2.4330514
  assert _r("swingup_1", "single", _ps(t1=1.0)) == pytest.approx(2.4330514, abs=1e-5)
  # One full turn later the same pole pose gives the same reward.
  assert _r("swingup_1", "single", _ps(t1=1.0 + 2 * math.pi)) == pytest.approx(2.4330514, abs=1e-5)
  assert _r("swingup_1", "single", _ps(t1=1.0 - 4 * math.pi)) == pytest.approx(2.4330514, abs=1e-5)


def test_swingup_2_by_hand():
  # -0.2*0.9216 - 1.8*0.01 - 0.002*9 - 20 (|x| > 0.95) + 3.5 (|θ| < 0.2) = -16.72032
  assert _r("swingup_2", "single", _ps(x=0.96, t1=0.1, t1d=3.0)) == pytest.approx(-16.72032, abs=1e-5)
  # no bonus, no rail: -1.8 * 1 = -1.8 ; full turn identical
  assert _r("swingup_2", "single", _ps(t1=1.0)) == pytest.approx(-1.8, abs=1e-6)
  assert _r("swingup_2", "single", _ps(t1=1.0 + 2 * math.pi)) == pytest.approx(-1.8, abs=1e-5)
  # hanging: θ wraps to ±π, the largest penalty, never more
  assert _r("swingup_2", "single", _ps(t1=3 * math.pi)) == pytest.approx(-1.8 * math.pi**2, rel=1e-5)


def test_swingup_1_variants_by_hand():
  # + 10 per step: 10 + 2.4330514 ; hanging: 10 + 2/e - π² = 10 + 0.7357589 - 9.8696044 = 0.8661545 > 0
  assert _r("swingup_1_alive", "single", _ps(t1=1.0)) == pytest.approx(12.4330514, abs=1e-5)
  assert _r("swingup_1_alive", "single", _ps(t1=math.pi)) == pytest.approx(0.8661545, abs=1e-5)
  # row 3's rail penalty on row 2: 2.4330514 - 20
  assert _r("swingup_1_rail", "single", _ps(x=-0.97, t1=1.0)) == pytest.approx(-17.5669486, abs=1e-5)


def test_double_balance_by_hand():
  # y = 0.6 cos 0.1 + 0.6 cos(0.1 - 0.2) = 1.1940050
  # 10 - 0.08*0.09 - 10 (y-2)^2 - 0.008*1 - 0.04*4 = 3.3285206
  y = 1.2 * math.cos(0.1)
  s = _ps(x=0.3, t1=0.1, t2=-0.2, t1d=1.0, t2d=2.0, y=y)
  assert _r("balance", "double", s) == pytest.approx(3.3285206, abs=1e-5)


def test_double_swingup_rewards_by_hand():
  # row 6: θ1 = 3, θ1+θ2 = 3.5 wraps to 3.5 - 2π: -9 - (3.5-2π)^2 = -16.7461205
  assert _r("swingup_2", "double", _ps(t1=3.0, t2=0.5)) == pytest.approx(-16.7461205, abs=1e-4)
  assert _r("swingup_2", "double", _ps(t1=3.0 - 2 * math.pi, t2=0.5 + 2 * math.pi)) == pytest.approx(
    -16.7461205, abs=1e-4
  )
  # row 5: -1 per step
  assert _r("swingup_1", "double", _ps()) == -1.0


def test_dmc_smooth_by_hand():
  assert _r("dmc_smooth", "dmc", _ps()) == pytest.approx(1.0)
  # upright (cos(π/2)+1)/2 = 0.5; centred at the margin (1+0.1)/2 = 0.55;
  # control at the margin 4/5; angular velocity at the margin 0.55.
  s = _ps(x=2.0, t1=math.pi / 2, t1d=5.0, u=1.0)
  assert _r("dmc_smooth", "dmc", s) == pytest.approx(0.5 * 0.55 * 0.8 * 0.55, abs=1e-5)


def test_env_reward_terms_are_logged_and_sum_to_reward():
  s = _one_step("cartpole_swingup", [0.2, 2.5], [0.1, 1.0], [0.3], reward="swingup_2", end_at_rail=False)
  terms = {k: v for k, v in s.metrics.items() if k.startswith("reward/")}
  assert set(terms) == {"reward/x", "reward/theta", "reward/theta_dot", "reward/rail", "reward/upright"}
  assert float(sum(terms.values())) == pytest.approx(float(s.reward), abs=1e-5)
  # The env's public reward of the state reached is the step's reward, term by term.
  env, _ = _compiled("cartpole_swingup", reward="swingup_2", end_at_rail=False)
  ps = env.pole_state(s.data.qpos, s.data.qvel, jnp.array([0.3]))
  assert {f"reward/{k}" for k in env.reward_terms(ps)} == set(terms)
  assert float(env.reward_of(ps)) == pytest.approx(float(s.reward), abs=1e-6)
  # And it is Table 2 row 3 of the state reached.
  q, v = np.asarray(s.data.qpos), np.asarray(s.data.qvel)
  th = math.atan2(math.sin(q[1]), math.cos(q[1]))
  want = -0.2 * q[0] ** 2 - 1.8 * th**2 - 0.002 * v[1] ** 2
  assert float(s.reward) == pytest.approx(want, abs=1e-4)


def test_full_turn_gives_same_obs_and_reward():
  _, run = _compiled("cartpole_swingup")
  a0, a = run(jnp.array([0.1, 0.4]), jnp.array([0.0, 0.5]), jnp.array([0.2]))
  b0, b = run(jnp.array([0.1, 0.4 + 2 * math.pi]), jnp.array([0.0, 0.5]), jnp.array([0.2]))
  np.testing.assert_allclose(a0.obs, b0.obs, atol=1e-5)
  assert float(a.reward) == pytest.approx(float(b.reward), abs=1e-4)


# ---- end rules ----------------------------------------------------------


@functools.cache
def _compiled(name, **overrides):
  """``(env, start_and_step)`` for one env config, compiled once for every test that uses it:
  ``start_and_step(qpos, qvel, action) -> (reset_to state, state after one step)``."""
  env = mjx_envs.make(name, **overrides)

  def start_and_step(qpos, qvel, action):
    s0 = env.reset_to(qpos, qvel)
    return s0, env.step(s0, action)

  return env, jax.jit(start_and_step)


def _one_step(name, qpos, qvel, action=(0.0,), **overrides):
  """The state one control step after ``reset_to(qpos, qvel)``."""
  _, run = _compiled(name, **overrides)
  f = lambda v: jnp.asarray(v, jnp.float32)
  return run(f(qpos), f(qvel), f(action))[1]


def test_angle_rule():
  env, _ = _compiled("cartpole_balance")
  assert env.config.angle_limit_rad == 0.6
  s = _one_step("cartpole_balance", [0.0, 0.7], [0.0, 0.0])
  assert float(s.done) == 1.0 and float(s.metrics["end/angle"]) == 1.0
  s = _one_step("cartpole_balance", [0.0, -0.7 + 2 * math.pi], [0.0, 0.0])  # wrapped: still -0.7
  assert float(s.done) == 1.0
  s = _one_step("cartpole_balance", [0.0, 0.3], [0.0, 0.0])
  assert float(s.done) == 0.0 and float(s.metrics["end/angle"]) == 0.0


def test_rail_rule():
  s = _one_step("cartpole_balance", [1.02, 0.0], [0.5, 0.0])
  assert float(s.done) == 1.0 and float(s.metrics["end/rail"]) == 1.0
  s = _one_step("cartpole_balance", [-0.5, 0.0], [0.0, 0.0])
  assert float(s.done) == 0.0
  # Swing-up: the rail is a real joint limit, no end rule; the cart stays on it.
  sw, run = _compiled("cartpole_swingup", reward="swingup_2", end_at_rail=False)
  s0, s = run(jnp.array([0.9, 0.0]), jnp.array([3.0, 0.0]), jnp.array([1.0]))
  assert "end/rail" not in s0.metrics and "end/rail" not in s.metrics
  step = jax.jit(sw.step)
  for _ in range(24):
    s = step(s, jnp.array([1.0]))
  assert float(s.done) == 0.0
  assert abs(float(s.data.qpos[0])) < 1.05


def test_double_tip_height_and_goal_rules():
  s = _one_step("double_cartpole_balance", [0.0, 0.6, 0.0], [0.0, 0.0, 0.0])  # y = 1.2 cos 0.6 = 0.99
  assert float(s.metrics["end/tip_height"]) == 1.0 and float(s.done) == 1.0
  s = _one_step("double_cartpole_balance", [0.0, 0.05, 0.0], [0.0, 0.0, 0.0])
  assert float(s.done) == 0.0
  s = _one_step("double_cartpole_swingup", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], reward="swingup_1")  # y = 1.2 > 1.1
  assert float(s.metrics["end/goal"]) == 1.0 and float(s.done) == 1.0
  s = _one_step("double_cartpole_swingup", [0.0, -math.pi, 0.0], [0.0, 0.0, 0.0], reward="swingup_1")
  assert float(s.done) == 0.0


def test_time_limit_is_a_truncation():
  env = mjx_envs.make("cartpole_balance", episode_seconds=0.2)  # 5 control steps
  assert env.episode_length == 5
  w = mjx_envs.wrap_for_training(env)
  s = jax.jit(w.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
  step = jax.jit(w.step)
  dones = []
  for _ in range(5):
    s = step(s, jnp.zeros((2, 1)))
    dones.append(np.asarray(s.done).copy())
  assert np.all(np.array(dones[:4]) == 0)
  np.testing.assert_array_equal(dones[4], [1.0, 1.0])
  np.testing.assert_array_equal(s.info["truncation"], [1.0, 1.0])


# ---- bad input ----------------------------------------------------------


def test_nan_action_ends_and_is_flagged():
  s = _one_step("cartpole_balance", [0.0, 0.1], [0.0, 0.0], action=(float("nan"),))
  assert float(s.done) == 1.0 and float(s.metrics["end/nan"]) == 1.0
  assert np.all(np.isfinite(s.obs)) and np.isfinite(float(s.reward))


def test_diverged_speed_ends_as_nan_and_keeps_the_last_state():
  # finite but diverged (|qvel| above MAX_SPEED): ended and flagged like a NaN,
  # the state falls back to the last good one; a fast but physical spin does not
  s = _one_step("double_cartpole_swingup", [0.0, 3.0, 0.0], [0.0, 2 * cp.MAX_SPEED, 0.0])
  assert float(s.done) == 1.0 and float(s.metrics["end/nan"]) == 1.0
  np.testing.assert_allclose(np.asarray(s.data.qvel), [0.0, 2 * cp.MAX_SPEED, 0.0])  # not stepped on
  assert np.all(np.isfinite(s.obs))
  s = _one_step("double_cartpole_swingup", [0.0, 3.0, 0.0], [0.0, 30.0, 0.0])
  assert float(s.metrics["end/nan"]) == 0.0


def test_physics_nan_ends_and_training_wrapper_recovers():
  env, _ = _compiled("cartpole_swingup")
  s = _one_step("cartpole_swingup", [0.0, 0.1], [0.0, float("inf")])
  assert float(s.done) == 1.0 and float(s.metrics["end/nan"]) == 1.0
  assert np.all(np.isfinite(s.obs))
  # Under Brax's auto-reset a NaN action ends the episode and the env goes on.
  w = mjx_envs.wrap_for_training(env)
  ws = jax.jit(w.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
  ws = jax.jit(w.step)(ws, jnp.array([[float("nan")], [0.0]]))
  np.testing.assert_array_equal(ws.done, [1.0, 0.0])
  assert np.all(np.isfinite(ws.obs)) and np.all(np.isfinite(ws.reward))


def test_wrong_action_shape_fails_at_trace_time():
  env, _ = _compiled("cartpole_balance")
  s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
  with pytest.raises(ValueError, match=r"expected \(1,\)"):
    jax.eval_shape(env.step, s, jax.ShapeDtypeStruct((2,), jnp.float32))


def test_unknown_env_lists_names():
  with pytest.raises(ValueError) as e:
    mjx_envs.make("cartpole_swingup_v2")
  for n in mjx_envs.names():
    assert n in str(e.value)


def test_unknown_override_lists_keys():
  with pytest.raises(ValueError) as e:
    mjx_envs.make("cartpole_balance", episode_secs=3.0)
  assert "episode_secs" in str(e.value) and "episode_seconds" in str(e.value)


@pytest.mark.parametrize(
  "override, field",
  [
    ({"reward": "swingup_3"}, "reward"),
    ({"init": "balance_9"}, "init"),
    ({"n_substeps": 0}, "n_substeps"),
    ({"physics_dt_s": -0.01}, "physics_dt_s"),
    ({"angle_limit_rad": 0.2}, "angle_limit_rad"),  # level (3) starts reach 0.3
    ({"min_tip_height_m": 1.0}, "min_tip_height_m"),  # single pole has no tip rule
  ],
)
def test_bad_values_name_the_field(override, field):
  with pytest.raises(ValueError, match=field):
    mjx_envs.make("cartpole_balance", **override)


# ---- initial states -----------------------------------------------------


def _all_inits():
  for fam, table in inits.BY_FAMILY.items():
    for name in table:
      yield fam, name


@pytest.mark.parametrize("fam, name", list(_all_inits()))
def test_initial_states_inside_their_bounds(fam, name):
  spec = inits.BY_FAMILY[fam][name]
  x = np.asarray(jax.jit(jax.vmap(spec.sample))(jax.random.split(jax.random.PRNGKey(3), 4000)))
  c, h, sd = (np.asarray(v) for v in (spec.center, spec.half, spec.std))
  lo, hi = c - h - 6 * sd, c + h + 6 * sd
  assert np.all(x >= lo - 1e-6) and np.all(x <= hi + 1e-6)
  noisy = (h > 0) | (sd > 0)
  assert np.all(x[:, noisy].std(0) > 0), "a noisy coordinate came out constant"
  np.testing.assert_array_equal(x[:, ~noisy], np.broadcast_to(c[~noisy].astype(np.float32), x[:, ~noisy].shape))
  # A start bank (time-reversed falls, a file) declares an envelope, not a uniform box:
  # its rows lie inside it and every draw is a row. Mixtures with a bank part likewise.
  parts = getattr(spec, "parts", ()) or (spec,)
  banks = [p for p in parts if hasattr(p, "bank")]
  for b in banks:
    rows = b.bank()
    assert np.all(rows >= lo - 1e-6) and np.all(rows <= hi + 1e-6)
  if banks:
    if len(parts) == 1:
      known = {r.tobytes() for r in banks[0].bank()}
      assert all(r.tobytes() in known for r in x[:200])
    return
  # Uniform parts fill their range (a 4000-sample check that the bound is real).
  uni = (h > 0) & (sd == 0)
  if uni.any():
    span = x[:, uni].max(0) - x[:, uni].min(0)
    np.testing.assert_array_less(1.9 * h[uni], span)


def test_table3_balance_levels_through_the_env():
  for level, th in (("balance_1", 0.1), ("balance_2", 0.2), ("balance_3", 0.3)):
    env = mjx_envs.make("cartpole_balance", init=level)
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 500))
    theta = np.asarray(s.data.qpos[:, 1])
    assert np.abs(theta).max() <= th + 1e-6 and np.abs(theta).max() > 0.9 * th
    assert float(s.done.max()) == 0.0
