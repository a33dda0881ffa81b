"""The contact-aided invariant EKF: the JAX scan against the literal NumPy reference, consistency on
its own model (biped and quadruped motion), the invariance it is named for, gradients, and bad input."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from scipy import stats

from estimator import inekf as I
from estimator import inekf_numpy_ref as IR
from estimator import numpy_ref as nr
from estimator import robot as rl
from toolkit import rotations

GO1_URDF = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "realdata", "go1", "go1.urdf")
QUAD_XML = os.path.join(os.path.dirname(__file__), "..", "estimator", "assets", "quadruped_test.xml")


def _quadruped():
  """The Go1 (its URDF from the shared log folder) or, where that is absent, the test quadruped."""
  if os.path.exists(GO1_URDF):
    with open(GO1_URDF) as fh:
      text = fh.read()
    return rl.from_xml(text, "trunk", ("FR_foot", "FL_foot", "RR_foot", "RL_foot")), rl.load_model(text)
  return rl.from_file(QUAD_XML, "imu", ("FL_foot", "FR_foot", "RL_foot", "RR_foot")), rl.load_model(
    open(QUAD_XML).read()
  )


def _float_params(p):
  return {k: float(np.asarray(getattr(p, k))) for k in I.FLOAT_FIELDS}


def _compare(est, b, rb, params, tol=1e-9):
  """JAX float64 estimates == the NumPy reference on every valid step of every trajectory."""
  pd = _float_params(params)
  N = rb.n_feet
  switches = 0
  for i in range(b.mask.shape[0]):
    q, qd = np.asarray(b.q[i], np.float64), np.asarray(b.qd[i], np.float64)
    foot, cov, w = IR.kinematics(q, rb, pd["encoder_var"], pd["kin_var"], qd)
    if pd["force_full_n"] > 0:  # the contact-force trust, by hand
      trust = np.clip(np.asarray(b.contact_force[i], np.float64) / pd["force_full_n"], 0, 1)
      cov = cov * (1 + (1 - trust) * pd["trust_scale"])[..., None, None]
    g = np.asarray(b.gyro[i], np.float64)
    vel = {}
    if params.leg_velocity:  # J qd and the rows' variance factor, by hand
      J = rl.foot_jacobian_body(q, rb, xp=np)
      scale = 1 + (1 - trust) * pd["trust_scale"] if pd["force_full_n"] > 0 else np.ones(b.contact[i].shape)
      vel = dict(foot_rate=np.einsum("tnij,tj->tni", J, qd), vel_scale=scale)
    ref = IR.inekf_reference(
      pd,
      g,
      np.asarray(b.acc[i], np.float64),
      foot,
      cov,
      b.contact[i],
      g[:, None] + w,
      b.mask[i],
      1e-3,
      np.asarray(b.imu_quat[i, 0], np.float64),
      bias=params.bias,
      **vel,
    )
    m = np.asarray(b.mask[i])
    x = np.asarray(est.x[i])[m]
    R = rotations.quat_to_mat_np(np.asarray(est.quat[i])[m])
    pairs = {
      "p": (x[:, 0:3], ref["p"][m]),
      "v": (x[:, 3:6], ref["v"][m]),
      "feet": (x[:, 6:].reshape(-1, N, 3), ref["feet"][m]),
      "R": (R, ref["R"][m]),
      "theta": (np.asarray(est.bias[i])[m], ref["theta"][m]),
      "P_base": (np.asarray(est.P_base[i])[m], ref["P_base"][m]),
      "var": (np.asarray(est.var[i])[m], ref["var"][m]),
      "nis": (np.asarray(est.nis[i])[m], ref["nis"][m]),
      "loglik": (np.asarray(est.loglik[i])[m], ref["loglik"][m]),
      "dof": (np.asarray(est.nis_dof[i])[m], ref["dof"][m]),
    }
    for name, (a, r) in pairs.items():
      np.testing.assert_allclose(a, r, atol=tol, rtol=tol, err_msg=f"trajectory {i}: {name}")
    np.testing.assert_array_equal(np.asarray(est.active[i])[m], ref["active"][m])
    switches += int(np.abs(np.diff(b.contact[i][m], axis=0)).sum())
  return switches


@pytest.mark.parametrize("bias,leg_velocity", [(False, False), (True, True)])
def test_jax_scan_equals_the_numpy_reference_on_the_biped(bias, leg_velocity):
  """Padding (three lengths), contact switches, rolling feet; the paper's filter, and with bias states
  and the leg-odometry velocity rows (bias states without the rows: the quadruped's test)."""
  b = nr.synthetic_batch(3, 0.7, seed=3, noise=nr.DEFAULT_NOISE, lengths=[700, 500, 650], dtype=np.float64)
  # contact-force trust on: the synthetic walk's force is 147 N in single and 73 N in double support
  params = I.default_params(
    bias=bias, leg_velocity=leg_velocity, leg_vel_var=1e-3, roll_radius_m=0.02, force_full_n=100.0, trust_scale=10.0
  )
  with jax.enable_x64(True):
    est = I.run_filter(params, b, dtype=jnp.float64, return_cov=True)
    switches = _compare(est, b, rl.biped(), params)
  assert switches >= 4  # touch-downs and lift-offs were exercised


def test_jax_scan_equals_the_numpy_reference_on_a_quadruped():
  rb, m = _quadruped()
  b = nr.synthetic_legged_batch(rb, nr.nominal_joints(rb, m), n=1, seconds=0.6, seed=2, dtype=np.float64)
  params = I.default_params(bias=True, foot_height_m=0.02)
  with jax.enable_x64(True):
    est = I.run_filter(params, b, dtype=jnp.float64, return_cov=True, robot=rb)
    switches = _compare(est, b, rb, params)
  assert switches >= 4


# ---- consistency on the filter's own model --------------------------------------------------------


def _model_matched(traj, n_runs, params, seed, dt=1e-3):
  """Monte-Carlo runs of the filter's own model along one motion: the truth integrated by the
  filter's exact discretisation from the noise-free IMU; IMU, kinematics and the initial state
  drawn with the parameters' noise. Returns inputs (n_runs, T, ...), truth and the initial State."""
  rng = np.random.default_rng(seed)
  T = traj["gyro"].shape[0]
  N = traj["contact"].shape[1]
  w_true, a_true = traj["gyro"], traj["acc"]
  R = rotations.quat_to_mat_np(traj["true_quat"][0])
  v, p = traj["true_vel"][0].copy(), traj["true_pos"][0].copy()
  pd = _float_params(params)
  Rs, vs, ps, feet = np.zeros((T, 3, 3)), np.zeros((T, 3)), np.zeros((T, 3)), np.zeros((T, N, 3))
  d = p + traj["foot_body"][0] @ R.T
  for k in range(T):
    Rs[k], vs[k], ps[k] = R, v, p
    c = traj["contact"][k] > 0.5
    new = c & ~(traj["contact"][k - 1] > 0.5) if k else c
    d = np.where(new[:, None] | ~c[:, None], p + traj["foot_body"][k] @ R.T, d)  # a stance foot stays put
    feet[k] = d
    Mx = np.zeros((5, 5))
    Mx[:3, :3] = IR._skew(w_true[k] * dt)
    Mx[:3, 3] = a_true[k] * dt
    Mx[3, 4] = dt
    E = scipy.linalg.expm(Mx)
    p = p + v * dt + R @ E[:3, 4] + 0.5 * IR.G * dt * dt
    v = v + R @ E[:3, 3] + IR.G * dt
    R = R @ E[:3, :3]
  h_true = np.einsum("tji,tnj->tni", Rs, feet - ps[:, None])  # stance: the kinematics of the truth
  cov = traj["foot_cov"]
  Lc = np.linalg.cholesky(cov)
  runs = []
  for _ in range(n_runs):
    runs.append(
      dict(
        gyro=w_true + np.sqrt(pd["gyro_var"] / dt) * rng.standard_normal((T, 3)),
        acc=a_true + np.sqrt(pd["acc_var"] / dt) * rng.standard_normal((T, 3)),
        foot=h_true + np.einsum("tnij,tnj->tni", Lc, rng.standard_normal((T, N, 3))),
      )
    )
  inputs = I.InEKFInputs(
    dt_s=np.full(n_runs, dt),
    valid=np.ones((n_runs, T), bool),
    gyro=np.stack([r["gyro"] for r in runs]),
    acc=np.stack([r["acc"] for r in runs]),
    foot=np.stack([r["foot"] for r in runs]),
    foot_cov=np.broadcast_to(cov, (n_runs,) + cov.shape),
    contact=np.broadcast_to(traj["contact"] > 0.5, (n_runs, T, N)),
    shank_rate=np.zeros((n_runs, T, N, 3)),
  )
  # initial estimate: exp(xi0) X_true(0), xi0 ~ N(0, P0)
  P0 = np.diag([pd["p0_rot"]] * 3 + [pd["p0_vel"]] * 3 + [pd["p0_pos"]] * 3)
  xi = rng.multivariate_normal(np.zeros(9), P0, n_runs)
  R0s, v0s, p0s = [], [], []
  for j in range(n_runs):
    X = np.eye(5)
    X[:3, :3], X[:3, 3], X[:3, 4] = Rs[0], vs[0], ps[0]
    X = np.linalg.inv(scipy.linalg.expm(IR._twist(xi[j], 0))) @ X  # X_est = exp(-xi) X_true
    R0s.append(X[:3, :3])
    v0s.append(X[:3, 3])
    p0s.append(X[:3, 4])
  D = I.dims(N, False)
  P0full = np.eye(D)
  P0full[:9, :9] = P0
  init = I.State(
    R=jnp.moveaxis(jnp.asarray(np.stack(R0s)), 0, -1),
    v=jnp.asarray(np.stack(v0s).T),
    p=jnp.asarray(np.stack(p0s).T),
    d=jnp.zeros((N, 3, n_runs)),
    theta=jnp.zeros((6, n_runs)),
    P=jnp.asarray(np.broadcast_to(P0full[:, :, None], (D, D, n_runs))),
    active=jnp.zeros((N, n_runs), bool),
  )
  return jax.tree_util.tree_map(jnp.asarray, inputs), dict(R=Rs, v=vs, p=ps), init


def _motion_biped(seconds):
  tr = nr.synthetic_trajectory(5, seconds)
  rb = rl.biped()
  tr["foot_body"] = rl.foot_pos_body(tr["q"], rb, xp=np)
  J = rl.foot_jacobian_body(tr["q"], rb, xp=np)
  tr["foot_cov"] = (2e-3) ** 2 * np.einsum("...ij,...kj->...ik", J, J) + 1e-8 * np.eye(3)
  return tr


def _motion_quadruped(seconds):
  rb, m = _quadruped()
  tr = nr.synthetic_legged_trajectory(rb, nr.nominal_joints(rb, m), 4, seconds)
  tr["foot_body"] = rl.foot_pos_body(tr["q"], rb, xp=np)
  J = rl.foot_jacobian_body(tr["q"], rb, xp=np)
  tr["foot_cov"] = (2e-3) ** 2 * np.einsum("...ij,...kj->...ik", J, J) + 1e-8 * np.eye(3)
  return tr


_RUN = jax.jit(lambda p, inp, st: I.filter_batch(p, inp, init=st))  # params traced: one program per robot


@pytest.mark.parametrize("robot", ["biped", "quadruped"])
def test_nees_is_inside_its_95_percent_band_with_the_true_noise(robot):
  traj = _motion_biped(1.0) if robot == "biped" else _motion_quadruped(1.0)
  params = I.default_params(gyro_var=1e-6, acc_var=1e-4, contact_var=1e-12, p0_rot=1e-4, p0_vel=1e-3, p0_pos=1e-6)
  n_runs = 256
  with jax.enable_x64(True):
    # one fixed draw: the 256 runs share their initial errors at every checked time, so the checks
    # are not independent (over seeds 7 and 8, both robots and six times, 46 of 48 checks fell in the band)
    inputs, truth, init = _model_matched(traj, n_runs, params, seed=8)
    est = _RUN(params.astype(jnp.float64), inputs, init)
    R = np.asarray(jax.vmap(jax.vmap(rotations.quat_to_mat))(est.quat))
    x, P = np.asarray(est.x), np.asarray(est.P_base)
  T = truth["p"].shape[0]
  lo, hi = stats.chi2.ppf([0.025, 0.975], 9 * n_runs) / n_runs
  for k in (T // 3, T - 1):
    err = I.se3_error(truth["R"][k], truth["v"][k], truth["p"][k], R[:, k], x[:, k, 3:6], x[:, k, 0:3])
    nees = np.einsum("ni,nij,nj->n", err, np.linalg.inv(P[:, k]), err)
    assert lo <= nees.mean() <= hi, (robot, k, nees.mean(), lo, hi)
  # a filter that believes the kinematics 10x better than they are fails the band
  with jax.enable_x64(True):
    est = _RUN(params.astype(jnp.float64), inputs._replace(foot_cov=inputs.foot_cov / 10), init)
    R = np.asarray(jax.vmap(jax.vmap(rotations.quat_to_mat))(est.quat))
    x, P = np.asarray(est.x), np.asarray(est.P_base)
  err = I.se3_error(
    truth["R"][T - 1], truth["v"][T - 1], truth["p"][T - 1], R[:, T - 1], x[:, T - 1, 3:6], x[:, T - 1, 0:3]
  )
  assert np.einsum("ni,nij,nj->n", err, np.linalg.inv(P[:, T - 1]), err).mean() > hi


def test_a_rotated_and_translated_world_gives_the_transformed_estimate():
  """Left invariance: start the same sensor stream in a world turned by a yaw and shifted; every
  estimate is the transformed one and the covariance is Ad_G P Ad_G^T."""
  b = nr.synthetic_batch(2, 0.8, seed=4, noise=nr.DEFAULT_NOISE, dtype=np.float64)
  params = I.default_params(bias=True, roll_radius_m=0.02)
  yaw, t = 0.7, np.array([1.5, -2.0, 0.3])
  Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
  Ad = np.zeros((9, 9))
  Ad[0:3, 0:3] = Ad[3:6, 3:6] = Ad[6:9, 6:9] = Rz
  Ad[6:9, 0:3] = IR._skew(t) @ Rz
  with jax.enable_x64(True):
    p64 = params.astype(jnp.float64)
    inputs = I.make_inputs(p64, b, jnp.float64)
    st = I.initial_state(p64, inputs, jnp.asarray(b.imu_quat[:, 0]))
    D = st.P.shape[0]
    G = np.eye(D)
    G[:9, :9] = Ad
    P0 = np.einsum("ij,jkb,lk->ilb", G, np.asarray(st.P), G)
    moved = st._replace(
      R=jnp.einsum("ij,jkb->ikb", Rz, st.R),
      v=jnp.einsum("ij,jb->ib", Rz, st.v),
      p=jnp.einsum("ij,jb->ib", Rz, st.p) + t[:, None],
      P=jnp.asarray(P0),
    )
    run = jax.jit(lambda st0: I.filter_batch(p64, inputs, init=st0))
    a, m = run(st), run(moved)
  N = 2
  xa, xm = np.asarray(a.x), np.asarray(m.x)
  np.testing.assert_allclose(xm[..., 0:3], xa[..., 0:3] @ Rz.T + t, atol=1e-9)
  np.testing.assert_allclose(xm[..., 3:6], xa[..., 3:6] @ Rz.T, atol=1e-9)
  np.testing.assert_allclose(xm[..., 6:].reshape(2, -1, N, 3), xa[..., 6:].reshape(2, -1, N, 3) @ Rz.T + t, atol=1e-9)
  Ra = rotations.quat_to_mat_np(np.asarray(a.quat))
  np.testing.assert_allclose(rotations.quat_to_mat_np(np.asarray(m.quat)), Rz @ Ra, atol=1e-9)
  np.testing.assert_allclose(np.asarray(m.P_base), Ad @ np.asarray(a.P_base) @ Ad.T, atol=1e-12)
  np.testing.assert_allclose(np.asarray(m.nis), np.asarray(a.nis), rtol=1e-8, atol=1e-10)
  np.testing.assert_allclose(np.asarray(m.bias), np.asarray(a.bias), atol=1e-12)


def test_gradients_through_the_scan_match_finite_differences():
  b = nr.synthetic_batch(1, 0.3, seed=8, noise=nr.DEFAULT_NOISE, dtype=np.float64)
  with jax.enable_x64(True):
    base = I.default_params().astype(jnp.float64)
    tv = jnp.asarray(b.true_vel)

    def loss(log_kin):
      p = base.replace(kin_var=jnp.exp(log_kin))
      est = I.filter_batch(p, I.make_inputs(p, b, jnp.float64), quat0=jnp.asarray(b.imu_quat[:, 0]), remat=True)
      return jnp.mean(jnp.sum((est.x[..., 3:6] - tv) ** 2, -1))

    f = jax.jit(jax.value_and_grad(loss))
    x0 = jnp.log(1e-6)
    _, g = f(x0)
    h = 1e-4
    fd = (f(x0 + h)[0] - f(x0 - h)[0]) / (2 * h)
  assert np.isfinite(float(g)) and abs(float(g)) > 0
  np.testing.assert_allclose(float(g), float(fd), rtol=1e-4)


def test_bad_parameters_and_float64_without_x64_are_refused():
  with pytest.raises(ValueError, match=r"unknown InEKF parameter\(s\) \['q_vel'\]"):
    I.default_params(q_vel=1.0)
  with pytest.raises(ValueError, match="unknown InEKF parameter"):
    I.params_from_dict({"filter": "inekf", "gyro_var": 1e-6, "r_pos": 1.0})
  b = nr.synthetic_batch(1, 0.1, seed=1)
  with pytest.raises(ValueError, match="64-bit JAX"):
    I.run_filter(I.default_params(), b, dtype=jnp.float64)
  assert I.params_from_dict(I.params_to_dict(I.default_params(bias=True, kin_var=2e-6))).bias is True
  assert I.params_from_dict(I.params_to_dict(I.default_params(leg_velocity=True))).leg_velocity is True
  from estimator import tune

  with pytest.raises(ValueError, match=r"--inekf-fields \['q_vel', 'roll_radius_m'\]"):  # unknown; 0 in the start
    tune.make_inekf_loss(I.default_params(), b, fields=("kin_var", "q_vel", "roll_radius_m"))
