"""The estimator's kinematics and filter against oracles (MuJoCo, a literal NumPy filter, a
linear-Gaussian simulation of the filter's own model)."""

import functools
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy import stats

from estimator import filter as F
from estimator import kinematics as K
from estimator import numpy_ref as nr
from estimator import robot
from mjx_envs.biped import model as bm

# ---- kinematics ------------------------------------------------------------------------------


def test_foot_kinematics_equals_mujoco_site_positions():
  m = bm.load_model()
  d = mujoco.MjData(m)
  rng = np.random.default_rng(0)
  lo, hi = m.jnt_range[1:, 0], m.jnt_range[1:, 1]
  imu, feet = bm.ids(m)["imu"], bm.ids(m)["foot_site"]
  worst = 0.0
  for _ in range(100):
    d.qpos[:3] = rng.normal(size=3)
    quat = rng.normal(size=4)
    d.qpos[3:7] = quat / np.linalg.norm(quat)
    d.qpos[7:] = rng.uniform(lo, hi)
    mujoco.mj_kinematics(m, d)
    p_body = K.foot_pos_body(d.qpos[7:].copy())
    R = d.site_xmat[imu].reshape(3, 3)
    for leg, s in enumerate(feet):
      worst = max(worst, np.abs(d.site_xpos[imu] + R @ p_body[leg] - d.site_xpos[s]).max())
  assert worst <= 1e-9


def test_foot_velocity_is_the_jacobian_of_the_position():
  rng = np.random.default_rng(1)
  q, qd = rng.uniform(-1, 1, (5, 6)), rng.normal(size=(5, 6))
  with jax.enable_x64(True):
    jac = jax.vmap(jax.jacfwd(lambda x: K.foot_pos_body(x, xp=jnp)))(jnp.asarray(q))
    _, v_jax = K.foot_pos_vel_body(jnp.asarray(q), jnp.asarray(qd))
    jac, v_jax = np.asarray(jac), np.asarray(v_jax)
  _, v_np = K.foot_pos_vel_body(q, qd)
  np.testing.assert_allclose(K.foot_jacobian_body(q), jac, atol=1e-12)
  np.testing.assert_allclose(v_np, np.einsum("blij,bj->bli", jac, qd), atol=1e-12)
  np.testing.assert_allclose(v_jax, v_np, atol=1e-12)
  # a leg's foot does not move with the other leg's joints
  assert np.all(jac[:, 0, :, 3:] == 0) and np.all(jac[:, 1, :, :3] == 0)


def test_mujoco_foot_velocity_matches():
  m = bm.load_model()
  d = mujoco.MjData(m)
  rng = np.random.default_rng(2)
  d.qpos[:] = bm.stand_qpos()
  d.qpos[7:] = rng.uniform(-0.5, 0.5, 6)
  d.qvel[6:] = rng.normal(size=6)  # base fixed: the foot velocity is J qd alone
  mujoco.mj_forward(m, d)
  _, v = K.foot_pos_vel_body(d.qpos[7:].copy(), d.qvel[6:].copy())
  for leg, s in enumerate(bm.ids(m)["foot_site"]):
    res = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, s, res, 0)  # world-aligned
    np.testing.assert_allclose(res[3:], v[leg], atol=1e-9)


def test_modified_dh_transform_by_hand():
  # planar two-link arm a1 = 0.3, a2 = 0.2 (modified DH: the length sits on the next row)
  t = np.eye(4)
  for row in [(0.0, 0.0, 0.0, 0.4), (0.3, 0.0, 0.0, -0.7), (0.2, 0.0, 0.0, 0.0)]:
    t = t @ K.dh_transform(*row)
  want = [0.3 * np.cos(0.4) + 0.2 * np.cos(-0.3), 0.3 * np.sin(0.4) + 0.2 * np.sin(-0.3), 0.0]
  np.testing.assert_allclose(t[:3, 3], want, atol=1e-12)
  # classic DH: a rotation about the new x by alpha after the translation
  np.testing.assert_allclose(
    K.dh_transform(0.1, np.pi / 2, 0.2, 0.0, modified=False)[:3, 3], [0.1, 0.0, 0.2], atol=1e-12
  )


def test_report_dh_tables_describe_a_different_leg_than_the_mjcf():
  """The measured cross-check (notes/issue5.md): link lengths agree, the chains do not."""
  out = K.dh_crosscheck(n=200)
  ll = out["link_lengths_m"]
  assert abs(ll["thigh_dh"] - ll["thigh_mjcf"]) < 1e-3
  assert abs(ll["shank_dh"] - ll["shank_mjcf"]) < 5e-3
  for key in ("code_modified_L", "code_modified_R", "figure_modified_L"):
    assert out[key]["aligned_rms_m"] > 0.05  # not a choice of frame: a different geometry


# ---- filter vs the literal float64 NumPy filter ------------------------------------------------


@functools.cache
def _noisy_batch():
  return nr.synthetic_batch(3, 2.0, seed=3, noise=nr.DEFAULT_NOISE, lengths=[2000, 1500, 1730], dtype=np.float64)


def _compare(params, batch, traj_ids=(0, 1, 2)):
  with jax.enable_x64(True):
    est = F.run_filter(params, batch, dtype=jnp.float64, return_cov=True)
    P = np.asarray(F.full_cov(est.P_axes))
    x, nis, dof, ll = (np.asarray(a) for a in (est.x, est.nis, est.nis_dof, est.loglik))
  for b in traj_ids:
    ref = nr.filter_reference(params, nr.traj_dict(batch, b), F.batch_dt(batch))
    np.testing.assert_allclose(x[b], ref["x"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(P[b], ref["P"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(nis[b], ref["nis"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ll[b], ref["loglik"], rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(dof[b], ref["nis_dof"])
  return x


@pytest.mark.parametrize("make", [F.report_defaults, F.cheetah_defaults])
def test_filter_equals_float64_numpy_reference(make):
  x = _compare(make(), _noisy_batch())
  # masked (padding) steps leave the state unchanged
  np.testing.assert_array_equal(x[1, 1500:], np.broadcast_to(x[1, 1499], x[1, 1500:].shape))


def test_reference_agreement_with_options():
  """Force ramp, Joseph form and both decimation modes, on one trajectory each."""
  b = _noisy_batch()
  _compare(F.cheetah_defaults(force_full_n=60.0, joseph=True, roll_radius_m=0.03), b, (0,))
  _compare(F.report_defaults(decimation=7), b, (1,))
  _compare(F.report_defaults(decimation=5, decimation_mode="filter_dt"), b, (2,))


def test_float32_tracks_float64():
  b = _noisy_batch()
  p = F.cheetah_defaults()
  x32 = np.asarray(F.run_filter(p, b, dtype=jnp.float32).x)
  with jax.enable_x64(True):
    x64 = np.asarray(F.run_filter(p, b, dtype=jnp.float64).x)
  assert np.abs(x32[..., 3:6] - x64[..., 3:6]).max() < 1e-3  # m/s, after 2000 steps


def test_float64_without_x64_is_an_actionable_error():
  with pytest.raises(ValueError, match="enable_x64"):
    F.run_filter(F.report_defaults(), _noisy_batch(), dtype=jnp.float64)


def test_noise_free_synthetic_walk_is_tracked():
  b = nr.synthetic_batch(2, 3.0, seed=5)
  est = F.run_filter(F.report_defaults(), b)
  v_err = np.asarray(est.x[..., 3:6]) - b.true_vel
  assert np.sqrt(np.mean(v_err**2)) < 2e-3  # m/s


def test_decimation_bug_costs_velocity_accuracy():
  """Report §1.3.2: the filter run only every `decimation` steps with the physics dt."""
  b = nr.synthetic_batch(2, 3.0, seed=6, noise=nr.DEFAULT_NOISE)
  rmse = {}
  for name, p in [
    ("fixed", F.report_defaults()),
    ("bug", F.report_defaults(decimation=10, decimation_mode="filter_dt")),
  ]:
    e = np.asarray(F.run_filter(p, b).x[..., 3:6]) - b.true_vel
    rmse[name] = float(np.sqrt(np.mean(e**2)))
  assert rmse["bug"] > 3 * rmse["fixed"], rmse


# ---- consistency on the filter's own linear-Gaussian model --------------------------------------


def _simulate_lg(params, n_runs, T, seed):
  sim = nr.simulate_linear_gaussian(params, n_runs, T, seed)
  return F.Inputs(**sim["inputs"]), sim["x0"], sim["P0"], sim["truth"]


def test_filter_is_consistent_on_a_linear_gaussian_model():
  params = F.cheetah_defaults(swing_scale=50.0, ramp_s=0.0)
  N, T = 256, 600
  inputs, x0, P0, truth = _simulate_lg(params, N, T, seed=11)
  with jax.enable_x64(True):
    p64 = params.astype(jnp.float64)
    x0_axes = jnp.asarray(x0.reshape(4, 3).T)
    P0_axes = jnp.asarray(np.stack([P0[c::3, c::3] for c in range(3)]))
    run = jax.jit(jax.vmap(lambda inp: F.filter_trajectory(p64, inp, return_cov=True, init=(x0_axes, P0_axes))))
    est = run(jax.tree_util.tree_map(jnp.asarray, inputs))
    x, P = np.asarray(est.x), np.asarray(F.full_cov(est.P_axes))
    nis, dof = np.asarray(est.nis), np.asarray(est.nis_dof)
  err = truth - x
  for k in (T // 3, T - 1):  # NEES over independent runs at fixed times
    nees = np.einsum("ni,nij,nj->n", err[:, k], np.linalg.inv(P[:, k]), err[:, k])
    lo, hi = stats.chi2.ppf([0.025, 0.975], 12 * N) / N
    assert lo <= nees.mean() <= hi, (k, nees.mean(), lo, hi)
  # innovations are white: time- and run-averaged NIS per degree of freedom
  n_dof = dof.sum()
  lo, hi = stats.chi2.ppf([0.025, 0.975], n_dof) / n_dof
  assert lo <= nis.sum() / n_dof <= hi, (nis.sum() / n_dof, lo, hi)
  # ... and a mis-tuned filter (R 4x too small) fails the same band
  bad = params.replace(r_pos=params.r_pos / 4, r_vel=params.r_vel / 4)
  with jax.enable_x64(True):
    est_bad = jax.jit(jax.vmap(lambda inp: F.filter_trajectory(bad.astype(jnp.float64), inp, init=(x0_axes, P0_axes))))(
      jax.tree_util.tree_map(jnp.asarray, inputs)
    )
    assert float(est_bad.nis.sum() / est_bad.nis_dof.sum()) > hi


# ---- the batch-last scan against the literal per-axis step ---------------------------------------


def test_batch_last_scan_equals_the_per_axis_step():
  """run_filter and filter_inputs (batch last, one x/y covariance for both axes) equal vmap of the
  literal per-axis step, also with the Joseph form, the force ramp and filter_dt decimation; an
  explicit init whose axes differ carries three covariances."""
  b = _noisy_batch()
  with jax.enable_x64(True):
    for p in (
      F.cheetah_defaults(force_full_n=60.0, joseph=True, roll_radius_m=0.03, decimation=3),
      F.report_defaults(decimation=5, decimation_mode="filter_dt"),
    ):
      p64 = p.astype(jnp.float64)
      inp = F.make_inputs(p64, b, jnp.float64)
      ref = jax.jit(jax.vmap(lambda i, p64=p64: F.filter_trajectory_axes(p64, i, return_cov=True)))(inp)
      for est in (
        F.run_filter(p, b, dtype=jnp.float64, return_cov=True),
        jax.jit(lambda i, p64=p64: F.filter_inputs(p64, i, return_cov=True))(inp),
      ):
        for field in F.Estimates._fields:
          np.testing.assert_allclose(
            np.asarray(getattr(est, field)), np.asarray(getattr(ref, field)), rtol=0, atol=1e-12, err_msg=field
          )
    rng = np.random.default_rng(0)
    x0 = jnp.asarray(rng.normal(size=(3, 4)) * 0.01)
    L = rng.normal(size=(3, 4, 4)) * 0.01
    P0 = jnp.asarray(L @ np.swapaxes(L, -1, -2) + 1e-4 * np.eye(4))  # a different P0 per axis
    one = jax.tree_util.tree_map(lambda a: a[0], inp)
    est = jax.jit(lambda i: F.filter_trajectory(p64, i, return_cov=True, init=(x0, P0)))(one)
    ref = jax.jit(lambda i: F.filter_trajectory_axes(p64, i, return_cov=True, init=(x0, P0)))(one)
    for field in F.Estimates._fields:
      np.testing.assert_allclose(
        np.asarray(getattr(est, field)), np.asarray(getattr(ref, field)), rtol=0, atol=1e-12, err_msg=field
      )


def test_time_chunked_run_equals_the_per_axis_step():
  """Above 8 trajectories run_filter interleaves the measurement model and the scan over time
  chunks (the first one partly masked): the same estimates as vmap of the literal per-axis step
  on whole sequences, with the touch-down ramp and decimation grid running across chunks."""
  b = nr.synthetic_batch(9, 0.7, seed=4, noise=nr.DEFAULT_NOISE, lengths=[700, 650] + [700] * 7, dtype=np.float64)
  assert b.mask.shape[1] % F._chunk_steps(16) != 0  # B = 9 pads to 16 lanes
  with jax.enable_x64(True):
    for p in (F.cheetah_defaults(force_full_n=60.0, roll_radius_m=0.03), F.report_defaults(decimation=3)):
      p64 = p.astype(jnp.float64)
      ref = jax.jit(jax.vmap(lambda i, p64=p64: F.filter_trajectory_axes(p64, i, return_cov=True)))(
        F.make_inputs(p64, b, jnp.float64)
      )
      est = F.run_filter(p, b, dtype=jnp.float64, return_cov=True)
      for field in F.Estimates._fields:
        np.testing.assert_allclose(
          np.asarray(getattr(est, field)), np.asarray(getattr(ref, field)), rtol=0, atol=1e-12, err_msg=field
        )


def test_a_trajectory_gives_the_same_bits_in_any_batch():
  """run_filter pads B (masked copies) so that its batch-last kernels run the same loops for any
  B: a trajectory's estimates do not depend on the batch it is in (nor, so, on the sharding)."""
  b = nr.synthetic_batch(17, 0.3, seed=12, noise=nr.DEFAULT_NOISE)
  p = F.cheetah_defaults()
  sub = lambda n: b._replace(
    **{k: getattr(b, k)[:n] for k in F.SENSOR_FIELDS}, names=b.names[:n], lengths=b.lengths[:n]
  )
  full = F.run_filter(p, b, return_cov=True)
  for n in (9, 12):
    part = F.run_filter(p, sub(n), return_cov=True)
    for field in F.Estimates._fields:
      np.testing.assert_array_equal(
        np.asarray(getattr(part, field)), np.asarray(getattr(full, field))[:n], err_msg=field
      )


# ---- N feet: a quadruped through the same code ----------------------------------------------------

QUAD = os.path.join(os.path.dirname(robot.__file__), "assets", "quadruped_test.xml")
QUAD_FEET = ("FL_foot", "FR_foot", "RL_foot", "RR_foot")


@functools.cache
def _quad_trot():
  """The 4-leg test quadruped (one leg with 4 joints) trotting, noise-free, from its kinematics."""
  m = mujoco.MjModel.from_xml_path(QUAD)
  rb = robot.from_model(m, "imu", QUAD_FEET)
  b = nr.synthetic_legged_batch(rb, nr.nominal_joints(rb, m), n=2, seconds=1.0, seed=1, dtype=np.float64)
  assert b.meta["ik_residual_m"] < 1e-9
  return rb, b


def test_four_feet_filter_equals_float64_numpy_reference():
  rb, b = _quad_trot()
  for p in (F.cheetah_defaults(), F.report_defaults(roll_radius_m=0.02, force_full_n=60.0, decimation=3)):
    with jax.enable_x64(True):
      est = F.run_filter(p, b, dtype=jnp.float64, return_cov=True, robot=rb)
      P = np.asarray(F.full_cov(est.P_axes))
      x, nis, dof, ll = (np.asarray(a) for a in (est.x, est.nis, est.nis_dof, est.loglik))
    assert x.shape == (2, 1000, 18) and P.shape == (2, 1000, 18, 18)
    for i in range(2):
      ref = nr.filter_reference(p, nr.traj_dict(b, i), F.batch_dt(b), robot=rb)
      np.testing.assert_allclose(x[i], ref["x"], rtol=0, atol=1e-9)
      np.testing.assert_allclose(P[i], ref["P"], rtol=0, atol=1e-9)
      np.testing.assert_allclose(nis[i], ref["nis"], rtol=1e-9, atol=1e-9)
      np.testing.assert_allclose(ll[i], ref["loglik"], rtol=1e-9, atol=1e-9)
      np.testing.assert_array_equal(dof[i], ref["nis_dof"])
    assert set(np.unique(dof)) <= {0.0, 7.0 * 2, 7.0 * 3, 7.0 * 4}  # a trot: 2 to 4 feet down


def test_four_feet_batch_last_scan_equals_the_per_axis_step():
  rb, b = _quad_trot()
  with jax.enable_x64(True):
    p64 = F.cheetah_defaults(joseph=True, roll_radius_m=0.02).astype(jnp.float64)
    inp = F.make_inputs(p64, b, jnp.float64, robot=rb)
    ref = jax.jit(jax.vmap(lambda i: F.filter_trajectory_axes(p64, i, return_cov=True)))(inp)
    est = jax.jit(lambda i: F.filter_inputs(p64, i, return_cov=True))(inp)
    for field in F.Estimates._fields:
      np.testing.assert_allclose(
        np.asarray(getattr(est, field)), np.asarray(getattr(ref, field)), rtol=0, atol=1e-12, err_msg=field
      )


def test_four_feet_noise_free_trot_is_tracked_and_the_robot_comes_from_the_file():
  rb, b = _quad_trot()
  with open(QUAD, encoding="utf-8") as f:
    meta = {**b.meta, "model_xml": f.read(), "model_format": "mjcf"}
  b32 = b._replace(
    **{k: np.asarray(getattr(b, k), np.float32) for k in ("imu_quat", "gyro", "acc", "q", "qd")}, meta=meta
  )
  est = F.run_filter(F.cheetah_defaults(), b32)  # the robot from meta["model_xml"]
  np.testing.assert_array_equal(np.asarray(est.x), np.asarray(F.run_filter(F.cheetah_defaults(), b32, robot=rb).x))
  v_err = np.asarray(est.x[:, 300:, 3:6]) - b.true_vel[:, 300:]  # after the start from rest
  assert np.sqrt(np.mean(v_err**2)) < 0.01  # m/s
  with pytest.raises(ValueError, match="contact has 4 feet"):
    F.run_filter(F.cheetah_defaults(), b32._replace(q=b32.q[..., :6]), robot=robot.biped())
