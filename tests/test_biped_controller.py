"""The biped walking controller: kinematics against MuJoCo, config errors, contract, walking in MJX.

The MJX walking test compiles one chunked rollout (the cost of this file, ~1 min
on an idle 2-core machine) and reuses it for the rerun that checks determinism.
"""

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest

from mjx_envs.biped import controller as ctl
from mjx_envs.biped import model as bm
from mjx_envs.biped import walk_eval as we


def _random_poses(n=6, seed=0):
  m = bm.load_model()
  d = mujoco.MjData(m)
  rng = np.random.default_rng(seed)
  for _ in range(n):
    d.qpos[:] = bm.stand_qpos()
    d.qpos[7:] = rng.uniform(-0.5, 0.5, 6)
    d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    mujoco.mj_forward(m, d)
    yield m, d


def test_foot_kinematics_match_mujoco_sites():
  for m, d in _random_poses():
    for leg, site in enumerate(bm.FEET):
      sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
      want = d.site_xpos[sid] - d.xpos[1]  # base frame = world frame (identity quat)
      q_leg = jp.asarray(d.qpos[7 + 3 * leg : 10 + 3 * leg])
      np.testing.assert_allclose(ctl.foot_pos_body(q_leg, leg), want, atol=1e-6)
      # IK of the true foot position gives back the joint angles.
      np.testing.assert_allclose(ctl.leg_ik(jp.asarray(want), leg), d.qpos[7 + 3 * leg : 10 + 3 * leg], atol=1e-5)


def test_foot_jacobian_matches_mujoco():
  for m, d in _random_poses(3, seed=1):
    for leg, site in enumerate(bm.FEET):
      sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
      jacp = np.zeros((3, m.nv))
      mujoco.mj_jacSite(m, d, jacp, None, sid)
      want = jacp[:, 6 + 3 * leg : 9 + 3 * leg]
      got = ctl.foot_jacobian_body(jp.asarray(d.qpos[7 + 3 * leg : 10 + 3 * leg]), leg)
      np.testing.assert_allclose(got, want, atol=1e-5)


@pytest.mark.parametrize(
  "field,value",
  [
    ("step_period_s", 0.0),
    ("swing_kp", (1.0, 2.0)),
    ("base_height_m", 0.9),
    ("pitch_kd", -1.0),
    ("control_dt_s", 1e-4),
    ("k_vx", float("nan")),
  ],
)
def test_bad_walker_config_names_the_field(field, value):
  with pytest.raises(ValueError, match=field):
    ctl.WalkerConfig(**{field: value}).validate()


def test_bad_eval_config_names_the_field():
  with pytest.raises(ValueError, match="episodes"):
    we.EvalConfig(episodes=0).validate()
  with pytest.raises(ValueError, match="friction_min"):
    we.EvalConfig(friction_min=1.5, friction_max=1.0).validate()


def _standing_meas(t=0.0):
  return {
    "quat": jp.array([1.0, 0, 0, 0]),
    "gyro": jp.zeros(3),
    "q": jp.zeros(6),
    "qd": jp.zeros(6),
    "contact": jp.ones(2),
    "time": jp.asarray(t),
  }


def test_control_contract_jit_vmap_and_hold():
  cfg = ctl.WalkerConfig(control_dt_s=0.002).validate()
  cs = ctl.init_state(cfg)
  f = jax.jit(lambda cs, meas, v, c: ctl.control(cfg, cs, meas, v, c))
  tau0, cs1 = f(cs, _standing_meas(0.0), jp.zeros(3), jp.array([0.5, 0.0, 0.0]))
  assert tau0.shape == (6,) and tau0.dtype == jp.float32
  assert np.all(np.isfinite(tau0)) and np.all(np.abs(tau0) <= bm.TORQUE_LIMIT_NM)
  assert jax.tree.structure(cs1) == jax.tree.structure(cs)
  # Zero-order hold: 1 ms later (inside the 2 ms period) the torque is unchanged even though
  # the measurement changed; at 2 ms it is recomputed.
  meas = {**_standing_meas(0.001), "gyro": jp.array([1.0, 1.0, 0.0])}
  tau1, cs2 = f(cs1, meas, jp.zeros(3), jp.array([0.5, 0.0, 0.0]))
  np.testing.assert_array_equal(tau1, tau0)
  tau2, _ = f(cs2, {**meas, "time": jp.asarray(0.002)}, jp.zeros(3), jp.array([0.5, 0.0, 0.0]))
  assert np.abs(tau2 - tau0).max() > 0.1
  # Torques saturate at the motor limit.
  tau_big, _ = f(cs, {**_standing_meas(0.0), "gyro": jp.array([100.0, 100.0, 0.0])}, jp.zeros(3), jp.zeros(3))
  assert np.abs(tau_big).max() == pytest.approx(bm.TORQUE_LIMIT_NM)
  # vmap over a batch of states.
  B = 3
  csb = jax.vmap(lambda _: ctl.init_state(cfg))(jp.arange(B))
  measb = jax.tree.map(lambda x: jp.broadcast_to(x, (B,) + jp.shape(x)), _standing_meas(0.0))
  taub, _ = jax.vmap(lambda c, m: ctl.control(cfg, c, m, jp.zeros(3), jp.array([0.5, 0, 0])))(csb, measb)
  assert taub.shape == (B, 6)
  np.testing.assert_allclose(taub[0], tau0, atol=1e-5)


# --- walking in MJX: 8 random episodes × 5 s (half on a biased velocity) -----------------

SECONDS = 5.0
BIAS_MPS = 0.1


@pytest.fixture(scope="module")
def walk():
  cfg = we.EvalConfig(episodes=8, seconds=SECONDS, seed=0, push_earliest_s=2.0).validate()
  ep = we.sample_episodes(cfg)
  mx, d0 = we.initial_data(bm.load_model(), ep)
  bias = np.zeros((8, 3), np.float32)
  bias[4:, 0] = BIAS_MPS  # episodes 4-7 see 0.1 m/s more forward speed
  kw = dict(
    friction=jp.asarray(ep["friction"]),
    push_time_s=jp.asarray(ep["push_time_s"]),
    push_force_n=jp.asarray(ep["push_force_n"]),
    velocity_source=we.biased_velocity,
    vel_state0=jp.asarray(bias),
    settle_s=3.0,
    chunk_steps=1000,
  )
  n = int(round(SECONDS / bm.PHYSICS_DT_S))
  tr = we.simulate(mx, d0, jp.asarray(ep["command"], jp.float32), n, **kw)
  # the rerun: its first chunk (the same compiled program) is enough to show determinism
  tr2 = we.simulate(mx, d0, jp.asarray(ep["command"], jp.float32), kw["chunk_steps"], **kw)
  return ep, tr, tr2


def test_walks_without_falling_and_tracks_velocity(walk):
  ep, tr, _ = walk
  cmd = ep["command"][:4, 0]
  assert tr["alive"].all(), f"fell: {np.nonzero(~tr['alive'])[0]} at {tr['t_fall_s']}"
  # Mean heading-frame velocity over 3-5 s within 0.1 m/s of the command; the
  # instantaneous error (which includes the within-step oscillation) under 0.15 m/s.
  np.testing.assert_allclose(tr["mean_vx"][:4], cmd, atol=0.1)
  assert np.all(tr["err_vx"][:4] < 0.15), tr["err_vx"][:4]
  assert np.all(np.abs(tr["mean_vy"][:4]) < 0.1), tr["mean_vy"][:4]


def test_runs_closed_loop_on_a_biased_velocity(walk):
  ep, tr, _ = walk
  # The controller regulates the velocity it is given: with +0.1 m/s of bias the robot
  # walks ~0.1 m/s slower than commanded, and still does not fall.
  assert tr["alive"][4:].all()
  np.testing.assert_allclose(tr["mean_vx"][4:], ep["command"][4:, 0] - BIAS_MPS, atol=0.07)


def test_same_seed_same_result(walk):
  _, tr, tr2 = walk
  k = tr2["qpos"].shape[0]
  assert k == 1000 // 20  # one chunk, recorded every 20 steps
  np.testing.assert_array_equal(tr["qpos"][:k], tr2["qpos"])
  np.testing.assert_array_equal(tr["vel_used"][:k], tr2["vel_used"])
  # and the episodes sampled from a seed are the same
  a = we.sample_episodes(we.EvalConfig(episodes=8, seconds=SECONDS, seed=0))
  b = we.sample_episodes(we.EvalConfig(episodes=8, seconds=SECONDS, seed=0))
  for k in a:
    np.testing.assert_array_equal(a[k], b[k])
