"""The field's trajectory metrics equal evo's on the same trajectories; drift and yaw drift by hand."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estimator import metrics as M
from estimator.data import Batch

evo_core = pytest.importorskip("evo.core", reason="evo (the test extra) is not installed")
from evo.core import geometry, sync  # noqa: E402
from evo.core import metrics as evo_metrics  # noqa: E402
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402


def _loop(T=600, seed=0):
  """A wobbly closed-ish walk: positions (T, 3) m, orientations (T, 4) wxyz, heading along the path."""
  r = np.random.default_rng(seed)
  s = np.linspace(0, 2 * np.pi, T)
  p = np.stack([2 * np.cos(s) + 0.05 * r.normal(size=T).cumsum() / 10, 1.5 * np.sin(s), 0.3 + 0.02 * np.sin(7 * s)], -1)
  yaw = np.unwrap(np.arctan2(np.gradient(p[:, 1]), np.gradient(p[:, 0])))
  rot = Rotation.from_euler("zyx", np.stack([yaw, 0.05 * np.sin(3 * s), 0.03 * np.cos(5 * s)], -1))
  return p, rot.as_quat()[:, [3, 0, 1, 2]]


def _estimate(p, q, seed=1):
  """The truth seen from another world (yaw 40°, shifted) with a growing drift and noise."""
  r = np.random.default_rng(seed)
  T = p.shape[0]
  R = Rotation.from_euler("z", 40, degrees=True)
  drift = np.linspace(0, 1, T)[:, None] * np.array([0.3, -0.2, 0.05])
  pe = R.apply(p + drift + 0.01 * r.normal(size=p.shape)) + np.array([4.0, -1.0, 0.2])
  ye = Rotation.from_euler("z", np.linspace(0, 0.1, T)[:, None]) * Rotation.from_quat(q[:, [1, 2, 3, 0]])
  qe = (R * ye).as_quat()[:, [3, 0, 1, 2]]
  return pe, qe


def _evo(p, q):
  return PoseTrajectory3D(positions_xyz=p, orientations_quat_wxyz=q, timestamps=np.arange(p.shape[0]) * 0.01)


def test_umeyama_and_ate_equal_evo():
  p, q = _loop()
  pe, qe = _estimate(p, q)
  R, t, _ = M.umeyama(pe, p)
  Re, te, _ = geometry.umeyama_alignment(pe.T, p.T, False)
  np.testing.assert_allclose(R, Re, atol=1e-12)
  np.testing.assert_allclose(t, te, atol=1e-12)
  ref, est = _evo(p, q), _evo(pe, qe)
  ref, est = sync.associate_trajectories(ref, est)
  est.align(ref, correct_scale=False)
  ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
  ape.process_data((ref, est))
  want = ape.get_statistic(evo_metrics.StatisticsType.rmse)
  assert want > 0.02
  assert M.ate(pe, p, "se3") == pytest.approx(want, rel=1e-10)


def test_origin_aligned_ate_equals_evo_align_origin_on_positions():
  p, _ = _loop(seed=2)
  pe = p + np.linspace(0, 1, p.shape[0])[:, None] * np.array([0.2, 0.1, 0.0]) + np.array([1.0, 2.0, 3.0])
  ident = np.tile([1.0, 0, 0, 0], (p.shape[0], 1))
  ref, est = _evo(p, ident), _evo(pe, ident)
  est.align_origin(ref)
  ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
  ape.process_data((ref, est))
  assert M.ate(pe, p, "origin") == pytest.approx(ape.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-10)


@pytest.mark.parametrize("delta_m", [0.5, 1.0, 2.0])
def test_rpe_per_distance_equals_evo(delta_m):
  p, q = _loop(seed=3)
  pe, qe = _estimate(p, q, seed=4)
  rpe = evo_metrics.RPE(
    evo_metrics.PoseRelation.translation_part,
    delta=delta_m,
    delta_unit=evo_metrics.Unit.meters,
    all_pairs=False,
    pairs_from_reference=True,
  )
  rpe.process_data((_evo(p, q), _evo(pe, qe)))
  got = M.rpe(pe, p, qe, q, delta_m)
  assert got["segments"] == len(rpe.error) > 3
  assert got["rmse_m"] == pytest.approx(rpe.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-10)
  assert got["mean_m"] == pytest.approx(rpe.get_statistic(evo_metrics.StatisticsType.mean), rel=1e-10)


def test_drift_and_yaw_drift_by_hand():
  T = 201
  s = np.linspace(0, 1, T)
  true = np.stack([4 * s, np.zeros(T), np.zeros(T)], -1)  # 4 m straight
  est = true + s[:, None] * np.array([0.06, 0.08, 0.5])  # ends 0.1 m off horizontally
  assert M.path_length(true) == pytest.approx(4.0)
  assert M.drift_pct(est, true) == pytest.approx(100 * 0.1 / 4.0)
  assert M.drift_pct(est + 7.0, true) == pytest.approx(2.5)  # a constant offset is no drift
  yaw_t = np.linspace(0, 2 * np.pi, T)  # one full turn
  qt = Rotation.from_euler("z", yaw_t[:, None]).as_quat()[:, [3, 0, 1, 2]]
  qe = Rotation.from_euler("z", yaw_t[:, None] * 1.05 + 0.3).as_quat()[:, [3, 0, 1, 2]]  # turns 18° too far
  assert M.yaw_drift_deg(qe, qt) == pytest.approx(18.0, abs=1e-9)


def test_per_trajectory_in_another_world_is_aligned_by_the_start_pose_only():
  p, q = _loop(T=400, seed=5)
  T = p.shape[0]
  R = Rotation.from_euler("z", -65, degrees=True)
  pe = R.apply(p - p[0]) + np.array([0, 0, p[0, 2]])  # the filter's world: start at (0, 0, z), yaw rotated
  qe = (R * Rotation.from_quat(q[:, [1, 2, 3, 0]])).as_quat()[:, [3, 0, 1, 2]]
  v = np.gradient(p, axis=0) / 0.01
  x = np.concatenate([pe, R.apply(v), np.zeros((T, 12))], -1)[None]
  nan = np.full((1, T, 4, 3), np.nan)
  b = Batch(
    t=np.arange(T)[None] * 0.01,
    mask=np.ones((1, T), bool),
    imu_quat=np.full((1, T, 4), np.nan),
    gyro=np.zeros((1, T, 3)),
    acc=np.zeros((1, T, 3)),
    q=np.zeros((1, T, 12)),
    qd=np.zeros((1, T, 12)),
    joint_fresh=np.ones((1, T), bool),
    contact=np.zeros((1, T, 4)),
    contact_force=np.zeros((1, T, 4)),
    true_pos=p[None],
    true_vel=v[None],
    true_quat=q[None],
    true_foot_pos=nan,
    lengths=np.array([T]),
    names=["loop"],
    meta={
      "truth_world_aligned": False,
      "has_orientation": False,
      "truth_channels": ["truth/base_pos", "truth/base_vel", "truth/base_quat"],
    },
    traj_attrs=[{}],
  )
  (row,) = M.per_trajectory(b, x, P_axes=np.tile(np.eye(6), (1, T, 3, 1, 1)), quat=qe[None])
  for k in ("drift_pct", "ate_m", "ate_origin_m", "z_error_m"):
    assert abs(row[k]) < 1e-9, k
  assert abs(row["yaw_drift_deg"]) < 1e-9 and row["rpe"]["rmse_m"] < 1e-9
  assert row["vel_rmse_mps"]["norm"] < 1e-9
  assert "nees_sum" not in row  # the feet have no truth
  o = M.combine([row])
  assert o["drift_pct"] < 1e-9 and o["vel_rmse_mps"]["norm"] < 1e-9
