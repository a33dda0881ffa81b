"""The shaped double swing-up rewards and the mixed, banked and file start distributions."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mjx_envs
from mjx_envs import assets, registry
from mjx_envs import geometry as geo
from mjx_envs import initial_states as inits
from mjx_envs import rewards as rw
from mjx_envs.cartpole import load_mj_model


def _state(x=0.0, th1=0.0, th2=0.0, xd=0.0, w1=0.0, w2=0.0, u=0.0):
  f = lambda v: jnp.float32(v)
  return rw.PoleState(
    x=f(x),
    x_dot=f(xd),
    theta1=f(th1),
    theta1_dot=f(w1),
    theta2=f(th2),
    theta2_dot=f(w2),
    tip_height_m=f(0.0),
    ctrl=jnp.array([u], jnp.float32),
  )


def _energy(q, v):
  """The links' energy (NumPy float64) of positions ``(..., 3)`` and velocities ``(..., 3)``."""
  return geo.link_energy_of_state(rw.DOUBLE_GEOMETRY, q, v)


def _r(**kw):
  t = rw.double_swingup_smooth(_state(**kw))
  return {k: float(v) for k, v in t.items()}, float(rw.combine("swingup_smooth", t))


def test_smooth_reward_by_hand():
  terms, r = _r(th1=-math.pi)  # hanging, still, centred
  assert r == pytest.approx(0.0, abs=1e-6)
  terms, r = _r()  # upright, still, centred
  assert terms["upright"] == pytest.approx(0.5) and terms["top"] == pytest.approx(1.0) and r == pytest.approx(1.5)
  # moving at the top halves the 'still' half: 0.5 + 0.5 exp(-0.1 * 10)
  terms, _ = _r(w1=3.0, w2=1.0)
  assert terms["top"] == pytest.approx(0.5 + 0.5 * math.exp(-1.0), rel=1e-5)
  # first link up, second hanging: u1 = 1, u2 = 0
  terms, _ = _r(th2=math.pi)
  assert terms["upright"] == pytest.approx(0.25) and terms["top"] == pytest.approx(0.0, abs=1e-6)
  # cart terms: x penalty bounded at 0.1, the rail ramp from 0.7 m to -2 at 0.95 m
  assert _r(x=0.5)[0]["x"] == pytest.approx(-0.025) and _r(x=0.5)[0]["rail"] == 0.0
  assert _r(x=0.825)[0]["rail"] == pytest.approx(-1.0, rel=1e-5)
  assert _r(x=-0.95)[0]["rail"] == pytest.approx(-2.0) and _r(x=3.0)[0]["rail"] == pytest.approx(-2.0)
  assert _r(x=50.0)[0]["x"] == pytest.approx(-0.1)
  assert _r(u=1.0)[0]["ctrl"] == pytest.approx(-0.01)
  # bounded everywhere
  lo = sum(v for v in _r(x=5.0, th1=-math.pi, u=1.0)[0].values())
  assert lo == pytest.approx(-2.11, abs=1e-6)


def test_mixture_draws_each_part_by_its_weight():
  spec = inits.DOUBLE["swingup_mix"]
  x = np.asarray(jax.jit(jax.vmap(spec.sample))(jax.random.split(jax.random.PRNGKey(0), 4000)))
  thrower = inits.DOUBLE["thrower"]
  # thrower part: positions within ±0.1 of hanging; the broad part lands there with p ≈ 0.1^3/(0.5 π π)
  in_thrower = np.all(np.abs(x[:, :3] - np.asarray(thrower.center[:3])) <= 0.1 + 1e-6, axis=1)
  assert 0.46 < in_thrower.mean() < 0.54
  # the broad part spans its whole box: every angle of both links
  broad = x[~in_thrower]
  assert broad[:, 1].min() < -math.pi - 2.9 and broad[:, 1].max() > -math.pi + 2.9
  assert broad[:, 2].min() < -2.9 and broad[:, 2].max() > 2.9
  c, h = np.asarray(spec.center), np.asarray(spec.half)
  assert np.all(x >= c - h - 1.0) and np.all(x <= c + h + 1.0)  # thrower's N(0, .1) tails at most
  # a one-part mixture is that part
  only = inits.MixSpec(
    thrower.center, thrower.half, thrower.std, doc="", parts=(thrower, inits.DOUBLE["balance"]), weights=(1.0, 0.0)
  )
  y = np.asarray(jax.vmap(only.sample)(jax.random.split(jax.random.PRNGKey(1), 200)))
  assert np.all(np.abs(y[:, 1] + math.pi) <= 0.1 + 1e-6)


def test_env_takes_the_new_names_and_keeps_its_defaults():
  env = mjx_envs.make("double_cartpole_swingup", init="swingup_mix", reward="swingup_smooth")
  s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(2), 64))
  assert np.all(np.isfinite(np.asarray(s.obs)))
  assert set(s.metrics) >= {"reward/upright", "reward/top", "reward/x", "reward/ctrl", "reward/rail"}
  d = mjx_envs.default_config("double_cartpole_swingup")
  assert (d.reward, d.init) == ("swingup_2", "thrower")
  with pytest.raises(ValueError, match="swingup_smooth"):
    mjx_envs.make("cartpole_swingup", reward="swingup_smooth")


def test_still_reward_is_smooth_plus_a_bounded_spin_penalty():
  s = _state(th1=0.3, th2=-0.1, w1=2.0, w2=1.0, x=0.2, u=0.5)
  smooth = rw.double_swingup_smooth(s)
  still = rw.double_swingup_still(s)
  assert set(still) == set(smooth) | {"spin"}
  for k in smooth:
    assert float(still[k]) == float(smooth[k])
  assert float(still["spin"]) == pytest.approx(-0.002 * (4.0 + 9.0))
  # spinning both links at 15 rad/s: capped at -1, and worse than hanging still (0)
  spin = _state(th1=-math.pi / 2, w1=15.0, w2=0.0)
  assert float(rw.double_swingup_still(spin)["spin"]) == pytest.approx(-0.9)
  assert float(rw.combine("swingup_still", rw.double_swingup_still(_state(w1=40.0)))) == pytest.approx(
    float(rw.combine("swingup_smooth", rw.double_swingup_smooth(_state(w1=40.0)))) - 1.0, abs=1e-5
  )


def test_handover_box_is_the_default_double_region():
  spec = inits.DOUBLE["handover"]
  x = np.asarray(jax.vmap(spec.sample)(jax.random.split(jax.random.PRNGKey(4), 1000)))
  # every start lies in the hand-over rule of the double defaults (0.2 rad, 1.5 rad/s)
  assert np.all(np.abs(x[:, 1:3]) <= 0.2 + 1e-6) and np.all(np.abs(x[:, 4:6]) <= 1.5 + 1e-6)
  assert np.abs(x[:, 1:3]).max() > 0.19 and np.abs(x[:, 4:6]).max() > 1.45


def test_still_alive_reward_is_positive_everywhere():
  worst = _state(x=5.0, th1=-math.pi, w1=40.0, u=1.0)
  r = float(rw.combine("swingup_still_alive", rw.double_swingup_still_alive(worst)))
  assert r == pytest.approx(3.2 - 3.11, abs=1e-5) and r > 0
  best = float(rw.combine("swingup_still_alive", rw.double_swingup_still_alive(_state())))
  assert best == pytest.approx(4.7)
  # states drawn at random (any angle, speed, position, action): every reward > 0
  k = jax.random.split(jax.random.PRNGKey(5), 8)
  n = 5000
  s = rw.PoleState(
    x=jax.random.uniform(k[0], (n,), minval=-3, maxval=3),
    x_dot=jax.random.normal(k[1], (n,)) * 5,
    theta1=jax.random.uniform(k[2], (n,), minval=-math.pi, maxval=math.pi),
    theta1_dot=jax.random.normal(k[3], (n,)) * 20,
    theta2=jax.random.uniform(k[4], (n,), minval=-math.pi, maxval=math.pi),
    theta2_dot=jax.random.normal(k[5], (n,)) * 20,
    tip_height_m=jnp.zeros(n),
    ctrl=jax.random.uniform(k[6], (1, n), minval=-1, maxval=1),
  )
  r = np.asarray(rw.combine("swingup_still_alive", rw.double_swingup_still_alive(s)))
  assert r.min() > 0 and r.max() <= 4.7 + 1e-5


def test_mix3_draws_hanging_broad_and_near_upright_starts():
  spec = inits.DOUBLE["swingup_mix3"]
  x = np.asarray(jax.jit(jax.vmap(spec.sample))(jax.random.split(jax.random.PRNGKey(6), 4000)))
  hanging = np.all(np.abs(x[:, :3] - np.array([0.0, -math.pi, 0.0])) <= 0.1 + 1e-6, axis=1)
  c = inits.DOUBLE["catcher"]
  near_up = np.all(np.abs(x - np.asarray(c.center)) <= np.asarray(c.half) + 1e-6, axis=1)
  assert 0.36 < hanging.mean() < 0.44
  assert 0.17 < near_up.mean() < 0.23  # the broad part lands there with p < 1e-3
  # the metadata box holds every start (what the shared bounds test reads)
  lo = np.asarray(spec.center) - np.asarray(spec.half)
  hi = np.asarray(spec.center) + np.asarray(spec.half)
  assert np.all(x >= lo - 1e-5) and np.all(x <= hi + 1e-5)


def test_link_energy_matches_mujoco_and_the_energy_term_by_hand():
  m = mujoco.MjModel.from_xml_path(assets.model_path("double_cartpole"))
  m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_ENERGY)
  d = mujoco.MjData(m)
  for q, v in [([0, 0.3, -0.5], [0, 1.0, 2.0]), ([0, 2.0, 1.0], [0, -3.0, 0.5]), ([0, -3.1, 0.1], [0, 0, 0])]:
    d.qpos[:], d.qvel[:] = q, v
    mujoco.mj_forward(m, d)  # cart still at x = 0: its energy is 0
    e = float(rw.double_pole_energy(_state(th1=q[1], th2=q[2], w1=v[1], w2=v[2])))
    assert e == pytest.approx(d.energy[0] + d.energy[1], rel=1e-4, abs=1e-3)
  assert rw.DOUBLE_UPRIGHT_ENERGY_J == pytest.approx(float(rw.double_pole_energy(_state())), rel=1e-6)
  t = lambda **kw: float(rw.double_swingup_energy_alive(_state(**kw))["energy"])
  assert t() == pytest.approx(0.0, abs=1e-6)
  assert t(th1=-math.pi) == pytest.approx(-1.0, abs=1e-5)  # hanging still: 2 E_up below
  assert t(th1=math.pi / 2, th2=-math.pi / 2) == pytest.approx(
    -0.5 * (1 - 0.3 / 1.2), rel=1e-4
  )  # link 1 level, link 2 up: PE 0.3/1.2 of E_up, still
  assert t(w1=30.0) == pytest.approx(-1.0)  # far above: capped
  r = lambda **kw: float(rw.combine("swingup_energy_alive", rw.double_swingup_energy_alive(_state(**kw))))
  assert r() == pytest.approx(5.7) and r(x=5.0, th1=-math.pi, w1=40.0, u=1.0) == pytest.approx(0.09, abs=1e-5)


def test_energy_reward_stays_finite_for_diverging_speeds():
  # huge but finite speeds (a diverging physics step): squares overflow float32
  s = _state(th1=0.3, th2=0.1, w1=1e20, w2=-3e20)
  terms = rw.double_swingup_energy_alive(s)
  assert all(np.isfinite(float(v)) for v in terms.values())
  assert float(terms["energy"]) == pytest.approx(-1.0)


def test_reversed_fall_bank_is_a_fall_played_backwards():
  """Each bank row is (q(t), -v(t)) of a passive fall from upright: stepping the
  un-reversed row forward ``record_every`` native MuJoCo steps gives the next row
  of the same fall, un-reversed (same integrator, so to float32 rounding)."""
  spec = inits.DOUBLE["reversed_fall"]
  bank = spec.bank()
  assert bank.dtype == np.float32 and bank.shape[1] == 6
  assert spec.bank() is bank  # simulated once per process
  # a fall starts near upright and still
  assert np.all(np.abs(bank[0, 1:3]) <= spec.perturb_rad) and np.all(bank[0, 3:] == 0)
  # ... and reaches far from it (the bank is not only balance starts)
  tip = 0.6 * np.cos(bank[:, 1]) + 0.6 * np.cos(bank[:, 1] + bank[:, 2])
  assert (tip < 0).mean() > 0.3 and (tip > 1.1).mean() > 0.01
  m = load_mj_model(registry.default_config("double_cartpole_swingup"))
  d = mujoco.MjData(m)
  for k in (0, 7, 20):
    d.qpos[:] = bank[k, :3]
    d.qvel[:] = -bank[k, 3:]
    for _ in range(spec.record_every):
      mujoco.mj_step(m, d)
    th = np.arctan2(np.sin(d.qpos[1:3]), np.cos(d.qpos[1:3]))
    np.testing.assert_allclose(np.r_[d.qpos[0], th], bank[k + 1, :3], atol=2e-4)
    np.testing.assert_allclose(-d.qvel, bank[k + 1, 3:], atol=2e-3, rtol=1e-4)
  # the env draws starts from it (and from hanging in the mix)
  env = mjx_envs.make("double_cartpole_swingup", init="swingup_reverse_mix")
  x0 = np.asarray(jax.vmap(env.sample_start)(jax.random.split(jax.random.PRNGKey(0), 2000)))
  hanging = np.abs(np.abs(x0[:, 1]) - math.pi) < 0.11 + 1e-6
  from_bank = (x0[:, None, :] == bank[None, :200, :]).all(-1).any(-1)
  assert 0.3 < hanging.mean() < 0.6 and from_bank.sum() > 0


def test_arrival_bank_is_the_filtered_reversed_fall_bank():
  """'arrival' keeps exactly the reversed-fall states with tip >= 1.08 m and |x| <= 0.5 m."""
  full = inits.DOUBLE["reversed_fall"].bank()
  spec = inits.DOUBLE["arrival"]
  arr = spec.bank()
  assert spec.bank() is arr
  tip = lambda b: 0.6 * np.cos(b[:, 1]) + 0.6 * np.cos(b[:, 1] + b[:, 2])
  keep = (tip(full) >= 1.08 - 1e-4) & (np.abs(full[:, 0]) <= 0.5)
  assert abs(len(arr) - keep.sum()) <= 3  # float32 rounding of the tip at the threshold
  assert np.all(tip(arr) >= 1.08 - 1e-4) and np.all(np.abs(arr[:, 0]) <= 0.5)
  rows = {r.tobytes() for r in full}
  assert all(r.tobytes() in rows for r in arr)  # a subset of the bank, rows unchanged
  # the earlier curriculum stages are the same falls, cut sooner
  one = inits.DOUBLE["reversed_fall_1s"].bank()
  assert 0.25 < len(one) / len(full) < 0.45 and all(r.tobytes() in rows for r in one[::50])
  # states are moving (arriving), not only balance starts
  assert np.percentile(np.abs(arr[:, 4]), 90) > 1.0
  with pytest.raises(ValueError, match="min_tip_m"):
    dataclasses.replace(spec, min_tip_m=1.5).bank()
  # the catcher's mix draws from both parts
  env = mjx_envs.make("double_cartpole_balance", init="catch_mix")
  x0 = np.asarray(jax.vmap(env.sample_start)(jax.random.split(jax.random.PRNGKey(0), 1000)))
  small = np.all(np.abs(x0) <= 0.1 + 1e-6, axis=1)
  assert 0.2 < small.mean() < 0.45


def test_catch_reward_by_hand():
  r = lambda **kw: float(rw.combine("swingup_catch_alive", rw.double_swingup_catch_alive(_state(**kw))))
  t = lambda **kw: {k: float(v) for k, v in rw.double_swingup_catch_alive(_state(**kw)).items()}
  assert "spin" not in t()
  assert r() == pytest.approx(4.2 + 0.5 + 3.0)  # upright, still: the best step
  assert r(th1=-math.pi) == pytest.approx(4.2 - 1.0, abs=1e-5)  # hanging still: energy 2 E_up short
  # the worst step: rail, hanging, full force, far from the energy level
  assert r(x=5.0, th1=-math.pi, w1=40.0, u=1.0) == pytest.approx(4.2 - 1.0 - 2.0 - 0.1 - 0.01, abs=1e-5)
  moving = t(w1=3.0, w2=1.0)  # at the top, moving: 'top' is 3 x smooth's
  assert moving["top"] == pytest.approx(3.0 * (0.5 + 0.5 * math.exp(-1.0)), rel=1e-5)
  # swinging through hanging on the upright energy level scores less than holding upright
  assert r(th1=-math.pi, w1=3.0) < r()
  assert mjx_envs.make("double_cartpole_swingup", reward="swingup_catch_alive").config.reward == "swingup_catch_alive"


def test_delayed_tip_rule_ends_only_after_its_time_and_restarts_with_the_episode():
  """``tip_rule_after_s``: hanging (tip -1.2 m) is below the 1.02 m rule from the
  start, but the episode ends only at the first control step at or after 0.5 s;
  the auto-reset restores the start's physics time, so the next episode again
  runs its first 0.5 s."""
  env = mjx_envs.make("double_cartpole_swingup", init="swingup", min_tip_height_m=1.02, tip_rule_after_s=0.5)
  n_free = int(round(0.5 / env.dt))  # 10 control steps of 50 ms
  w = mjx_envs.wrap_for_training(env)
  s = jax.jit(w.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
  step = jax.jit(w.step)
  dones = []
  for _ in range(2 * n_free + 1):
    s = step(s, jnp.zeros((2, 1)))
    dones.append(np.asarray(s.done))
  dones = np.stack(dones)[:, 0]
  assert dones.tolist() == ([0.0] * (n_free - 1) + [1.0]) * 2 + [0.0]
  assert float(s.metrics["end/tip_height"][0]) == 0.0
  with pytest.raises(ValueError, match="tip_rule_after_s"):
    mjx_envs.make("double_cartpole_swingup", tip_rule_after_s=1.0)  # no rule to delay
  with pytest.raises(ValueError, match="tip_rule_after_s"):
    mjx_envs.make("double_cartpole_swingup", min_tip_height_m=1.02, tip_rule_after_s=15.0)


def test_file_bank_init_draws_the_rows_and_bad_files_name_init(tmp_path):
  rows = np.array([[0.1, 0.2, -0.1, 0.0, 1.0, -2.0], [-0.2, 0.0, 0.3, 0.5, 0.0, 0.0]], np.float32)
  path = str(tmp_path / "bank.npy")
  np.save(path, rows)
  env = mjx_envs.make("double_cartpole_balance", init=f"file:{path}")
  x0 = np.asarray(jax.vmap(env.sample_start)(jax.random.split(jax.random.PRNGKey(0), 64)))
  hit = (x0[:, None, :] == rows[None]).all(-1)
  assert hit.any(1).all() and hit.any(0).all()  # every draw is a row; both rows drawn
  s = jax.jit(env.reset_to)(jnp.asarray(rows[0, :3]), jnp.asarray(rows[0, 3:]))
  np.testing.assert_allclose(np.asarray(s.data.qvel), rows[0, 3:])
  np.save(str(tmp_path / "bad.npy"), rows[:, :4])
  for bad, msg in ((str(tmp_path / "bad.npy"), r"shape \(N >= 1, 6\)"), (str(tmp_path / "missing.npy"), "cannot read")):
    with pytest.raises(ValueError, match=msg) as e:
      mjx_envs.make("double_cartpole_balance", init=f"file:{bad}")
    assert "init=" in str(e.value)
  with pytest.raises(ValueError, match="file:PATH"):
    mjx_envs.make("double_cartpole_balance", init="nope")


def test_manifold_reward_is_the_nearest_bank_state_by_numpy():
  """The distance term against a float64 NumPy nearest neighbour over the same 2048 rows."""
  bank = rw.manifold_bank()
  assert bank.shape == (rw.MANIFOLD_BANK_SIZE, 6) and bank is rw.manifold_bank()  # built once
  full = inits.DOUBLE["reversed_fall"].bank()
  assert np.all(np.isin(bank[:, 4], full[:, 4]))  # rows of the reversed-fall bank
  scale = np.asarray(rw.MANIFOLD_SCALE, np.float64)
  use = scale > 0

  def oracle(st):
    d = bank.astype(np.float64) - st
    d[:, 1:3] = np.arctan2(np.sin(d[:, 1:3]), np.cos(d[:, 1:3]))
    return float(np.min(np.sum((d[:, use] / scale[use]) ** 2, axis=1)))

  rng = np.random.default_rng(3)
  rows = [
    bank[7] + np.array([5.0, 0.1, -0.2, 0.3, 0.5, -1.0]),  # near a row; x is left out
    np.array([0.2, math.pi - 0.05, 0.1, 0.0, 1.0, -2.0]),  # hanging: wraps at ±π
    *rng.normal(0.0, 2.0, (4, 6)),
  ]
  for st in rows:
    s = _state(x=st[0], th1=st[1], th2=st[2], xd=st[3], w1=st[4], w2=st[5])
    assert float(rw.manifold_distance2(s, bank)) == pytest.approx(oracle(st), rel=1e-4, abs=1e-4)
  # on a bank row: the full 2 (1 + y/1.2)/2; hanging still: ~0 (far from every coasting state)
  b = bank[1000]
  y = 0.6 * math.cos(b[1]) + 0.6 * math.cos(b[1] + b[2])
  s = _state(x=b[0], th1=b[1], th2=b[2], xd=b[3], w1=b[4], w2=b[5])._replace(tip_height_m=jnp.float32(y))
  t = rw.double_swingup_manifold_alive(s)
  assert float(t["manifold"]) == pytest.approx(1.0 + y / 1.2, rel=1e-5)
  assert set(t) == set(rw.double_swingup_catch_alive(s)) | {"manifold"}
  hang = _state(th1=math.pi)._replace(tip_height_m=jnp.float32(-1.2))
  assert float(rw.double_swingup_manifold_alive(hang)["manifold"]) < 1e-6


def test_link_energy_numpy_twin_matches_the_reward_energy():
  rng = np.random.default_rng(5)
  x = rng.uniform(-4.0, 4.0, (50, 6))
  e_np = _energy(x[:, :3], x[:, 3:])
  s = rw.PoleState(
    x=jnp.asarray(x[:, 0], jnp.float32),
    x_dot=jnp.asarray(x[:, 3], jnp.float32),
    theta1=jnp.asarray(x[:, 1], jnp.float32),
    theta1_dot=jnp.asarray(x[:, 4], jnp.float32),
    theta2=jnp.asarray(x[:, 2], jnp.float32),
    theta2_dot=jnp.asarray(x[:, 5], jnp.float32),
    tip_height_m=jnp.zeros(50),
    ctrl=jnp.zeros(1),
  )
  np.testing.assert_allclose(e_np, np.asarray(rw.double_pole_energy(s)), rtol=1e-4, atol=1e-3)
  assert _energy(np.zeros(3), np.zeros(3)) == pytest.approx(rw.DOUBLE_UPRIGHT_ENERGY_J)


def test_swingdown_controller_drains_the_energy_and_the_bank_spans_hanging_to_upright():
  # one driven fall of 20 s: the links' energy goes down from the upright level, the cart stays near the centre
  rows, _ = inits.simulate_falls(20.0, 1, 0.05, 5, 0, drain_gain=0.02)
  e = _energy(rows[:, :3], rows[:, 3:])
  assert e[0] == pytest.approx(rw.DOUBLE_UPRIGHT_ENERGY_J, abs=0.5)
  assert e[-1] < e[0] - 60.0 and np.all(np.abs(rows[:, 0]) < 0.5)
  # (no passive comparison: unforced, the cart drifts to the rail within ~6 s and the links'
  # cart-frame energy is not conserved either, since the free cart takes some of it)
  # the registered bank: every energy from the stop level up to the upright one, thinned evenly
  spec = inits.DOUBLE["reversed_swingdown"]
  b = spec.bank()
  eb = _energy(b[:, :3], b[:, 3:])
  assert eb.min() >= spec.stop_energy_j - 1e-3 and eb.min() < spec.stop_energy_j + 2.0
  assert eb.max() > rw.DOUBLE_UPRIGHT_ENERGY_J - 1.0
  counts = np.bincount(np.floor((eb - eb.min()) / spec.energy_bin_j).astype(int))
  assert counts.max() <= 1.1 * np.median(counts[counts > 0])  # no bin far over the cap
  assert np.mean(eb < 0.0) < 0.8  # the near-hanging tail no longer dominates
  env = mjx_envs.make("double_cartpole_swingup", init="swingdown_mix")
  x = np.asarray(jax.vmap(env.sample_start)(jax.random.split(jax.random.PRNGKey(4), 2000)))
  hanging = np.all(np.abs(x[:, 1:3] - np.array([-math.pi, 0.0])) <= 0.1 + 1e-6, axis=1) & (
    np.abs(x[:, 0]) <= 0.1 + 1e-6
  )
  assert 0.25 < hanging.mean() < 0.40  # 0.3 thrower (+ the bank's few near-hanging rows)


def test_top_alive_reward_pays_only_the_catch():
  r = lambda **kw: float(rw.combine("swingup_top_alive", rw.double_swingup_top_alive(_state(**kw))))
  assert set(rw.double_swingup_top_alive(_state())) == {"top", "x", "ctrl", "rail", "alive"}
  assert r() == pytest.approx(2.2 + 3.0)  # upright and still: the best step
  assert r(th1=-math.pi) == pytest.approx(2.2, abs=1e-5)  # hanging still: only the alive term
  assert r(th1=-math.pi, w1=5.0) == pytest.approx(2.2, abs=1e-5)  # swinging below: nothing more
  assert r(x=5.0, th1=-math.pi, u=1.0) == pytest.approx(2.2 - 2.0 - 0.1 - 0.01, abs=1e-5)  # the worst, > 0
