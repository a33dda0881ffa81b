"""mjx_envs.biped.rollout: the biped programs' shared episodes, fall rule and chunked scan."""

import dataclasses
import math

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest

from mjx_envs.biped import model as bm
from mjx_envs.biped import record, rollout
from mjx_envs.biped import walk_eval as we

EPISODE_FIELDS = [f.name for f in dataclasses.fields(rollout.EpisodeConfig)]


def test_both_programs_configs_extend_the_episode_config():
  for cfg in (record.RecordConfig, we.EvalConfig):
    assert issubclass(cfg, rollout.EpisodeConfig)
    names = [f.name for f in dataclasses.fields(cfg)]
    assert names[: len(EPISODE_FIELDS)] == EPISODE_FIELDS  # every shared field, declared once
  # the shared validation names the field in both
  for cfg in (record.RecordConfig, we.EvalConfig):
    with pytest.raises(ValueError, match="push_earliest_s"):
      cfg(push_earliest_s=-1.0).validate()


def test_same_seed_gives_the_same_episodes_in_both_programs():
  shared = dict(episodes=7, seconds=6.0, seed=11, vy_max=0.2, yaw_rate_max=0.3, push_min_n=5.0, push_max_n=40.0)
  rec = record.sample_episodes(record.RecordConfig(**shared, init_noise=0.04).validate())
  ev = we.sample_episodes(we.EvalConfig(**shared, init_joint_rad=0.04, init_vel=0.04, init_tilt_rad=0.0).validate())
  assert set(ev) <= set(rec) and set(rec) - set(ev) == {"noise_key"}
  for k in ev:
    np.testing.assert_array_equal(rec[k], ev[k], err_msg=k)
  # with each program's own start perturbation, the commands, floors and pushes still agree
  ev_default = we.sample_episodes(we.EvalConfig(**shared))
  for k in ("command", "friction", "push_time_s", "push_force_n"):
    np.testing.assert_array_equal(rec[k], ev_default[k], err_msg=k)
  # a different seed, different episodes
  other = we.sample_episodes(we.EvalConfig(**{**shared, "seed": 12}))
  assert not np.array_equal(other["command"], ev["command"])


def test_episodes_lie_in_their_ranges():
  cfg = we.EvalConfig(episodes=2000, seconds=10.0, vy_max=0.3, yaw_rate_max=0.5, push_earliest_s=2.0)
  ep = we.sample_episodes(cfg)
  c = ep["command"]
  assert c.shape == (2000, 3) and c[:, 0].min() >= 0.2 and c[:, 0].max() <= 1.0
  assert np.abs(c[:, 1]).max() <= 0.3 and np.abs(c[:, 2]).max() <= 0.5 and np.abs(c[:, 1]).max() > 0.29
  assert ep["friction"].min() >= 0.4 and ep["friction"].max() <= 1.0
  assert ep["push_time_s"].min() >= 2.0 and ep["push_time_s"].max() <= 9.0 and ep["push_time_s"].max() > 8.9
  mag = np.linalg.norm(ep["push_force_n"], axis=1)
  assert mag.min() >= 10.0 - 1e-9 and mag.max() <= 30.0 + 1e-9 and np.all(ep["push_force_n"][:, 2] == 0)
  assert ep["joint_noise"].std() == pytest.approx(0.05, rel=0.05)
  assert ep["tilt_noise"].std() == pytest.approx(0.03, rel=0.05)
  # short episodes: the window collapses onto its earliest time
  short = we.sample_episodes(we.EvalConfig(episodes=5, seconds=1.0, push_earliest_s=0.5))
  np.testing.assert_array_equal(short["push_time_s"], 0.5)


def _qpos(z=0.6, tilt_rad=0.0):
  q = np.zeros(13)
  q[2] = z
  q[3:7] = [math.cos(tilt_rad / 2), math.sin(tilt_rad / 2), 0.0, 0.0]  # roll about x
  return q


def test_fall_rule_by_hand_in_numpy_and_jax():
  cases = [(_qpos(), False), (_qpos(z=0.34), True), (_qpos(tilt_rad=math.radians(40)), False)]
  cases += [(_qpos(tilt_rad=math.radians(50)), True), (_qpos(tilt_rad=math.radians(-50)), True)]
  q = np.stack([c for c, _ in cases])
  want = [w for _, w in cases]
  assert rollout.fallen(q).tolist() == want
  assert np.asarray(jax.jit(rollout.fallen)(jp.asarray(q, jp.float32))).tolist() == want
  assert record.fallen is rollout.fallen and we.fallen is rollout.fallen


def test_scan_chunk_keeps_every_kth_step_like_a_loop():
  def step(c, k):
    c = c * 0.5 + k.astype(jp.float32)
    return c, {"c": c, "k": k}

  for record_every in (1, 3):
    run = jax.jit(lambda c0, every=record_every: rollout.scan_chunk(step, c0, jp.int32(5), 9, every))
    carry, outs = run(jp.float32(1.0))
    c, want_c, want_k = 1.0, [], []
    for k in range(5, 14):
      c = c * 0.5 + k
      if (k - 5) % record_every == record_every - 1:
        want_c.append(c)
        want_k.append(k)
    assert float(carry) == pytest.approx(c)
    np.testing.assert_allclose(np.asarray(outs["c"]), want_c, rtol=1e-6)
    assert np.asarray(outs["k"]).tolist() == want_k


def test_run_chunks_covers_the_horizon_once():
  seen = []

  def chunk_fn(c, k0):
    return c + 1, {"k0": jp.full((4,), k0)}

  chunks = list(rollout.run_chunks(chunk_fn, 0, 10, 4))
  assert [(k0, n) for k0, n, _, _ in chunks] == [(0, 4), (4, 4), (8, 2)]
  assert [int(c) for _, _, c, _ in chunks] == [1, 2, 3]
  for _, _, _, outs in chunks:
    assert isinstance(outs["k0"], np.ndarray)
    seen.append(int(outs["k0"][0]))
  assert seen == [0, 4, 8]


def test_initial_data_puts_a_foot_on_the_floor_and_computes_each_episodes_sensors():
  cfg = we.EvalConfig(episodes=3, seed=5, friction_min=0.3, friction_max=0.9)
  ep = we.sample_episodes(cfg)
  m = bm.load_model()
  friction0 = m.geom_friction.copy()
  _, d0 = rollout.initial_data(m, ep)
  np.testing.assert_array_equal(m.geom_friction, friction0)  # the model is left as it was
  assert d0.qpos.shape == (3, m.nq) and d0.sensordata.shape == (3, m.nsensordata)
  d = mujoco.MjData(m)
  foot = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f) for f in bm.FEET]
  for i in range(3):  # the documented start, built step by step in float64
    mujoco.mj_resetData(m, d)
    d.qpos[:] = bm.stand_qpos()
    d.qpos[7:] += ep["joint_noise"][i]
    mujoco.mju_euler2Quat(d.qpos[3:7], np.array([*ep["tilt_noise"][i], 0.0]), "xyz")
    mujoco.mj_kinematics(m, d)
    d.qpos[2] -= min(d.site_xpos[foot, 2]) - bm.FOOT_RADIUS_M
    d.qvel[0:3], d.qvel[6:12] = ep["vel_noise"][i, :3], ep["vel_noise"][i, 3:]
    m.geom_friction[:, 0] = ep["friction"][i]
    mujoco.mj_forward(m, d)
    assert min(d.site_xpos[foot, 2]) == pytest.approx(bm.FOOT_RADIUS_M, abs=1e-9)  # one foot on the floor
    np.testing.assert_allclose(np.asarray(d0.qpos[i]), d.qpos, atol=1e-6)
    np.testing.assert_allclose(np.asarray(d0.qvel[i]), d.qvel, atol=1e-6)
    np.testing.assert_allclose(np.asarray(d0.sensordata[i]), d.sensordata, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(d0.site_xpos[i]), d.site_xpos, atol=1e-6)
  m.geom_friction[:] = friction0
