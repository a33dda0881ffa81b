"""The recorder's native-MuJoCo backend: its stepping, its kinematics, its file against the MJX backend's."""

import copy
import dataclasses
import json

import h5py
import mujoco
import numpy as np
import pytest

from estimator import data
from mjx_envs.biped import model as bm
from mjx_envs.biped import native, record


def test_stepping_call_by_call_is_one_continuous_mj_step_loop():
  """One rollout call per step (warm start rebuilt from the velocity change) = plain mj_step."""
  m = bm.load_model()
  friction = np.array([0.4, 0.7, 1.0])
  r = np.random.default_rng(0)
  qpos = np.stack([bm.stand_qpos() for _ in friction])
  qpos[:, 7:] += 0.05 * r.standard_normal((3, 6))
  qvel = 0.05 * r.standard_normal((3, m.nv))
  tau = 30.0 * r.standard_normal((60, 3, m.nu))
  push = np.zeros((60, 3, 3))
  push[20:40, :, :2] = [25.0, -10.0]
  batch = native.NativeBatch(m, friction, threads=2)
  try:
    batch.set_state(qpos, qvel)
    got_sens = [batch.step(tau[k], 1, push[k]).copy() for k in range(60)]
    got_qpos, got_qvel = batch.qpos.copy(), batch.qvel.copy()
  finally:
    batch.close()
  for i, f in enumerate(friction):
    mi = copy.copy(m)
    mi.geom_friction[:, 0] = f
    d = mujoco.MjData(mi)
    d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
    contacts = 0
    for k in range(60):
      d.ctrl[:] = tau[k, i]
      d.xfrc_applied[1, :3] = push[k, i]
      mujoco.mj_step(mi, d)
      contacts += d.ncon
      np.testing.assert_allclose(got_sens[k][i], d.sensordata, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got_qpos[i], d.qpos, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(got_qvel[i], d.qvel, rtol=1e-9, atol=1e-9)
    assert contacts > 0  # a foot was on the floor: the contact solver took part


def test_site_positions_are_mujocos_kinematics():
  m = bm.load_model()
  d = mujoco.MjData(m)
  fk = native.site_positions(m)
  r = np.random.default_rng(1)
  for _ in range(5):
    d.qpos[:3] = r.normal(size=3)
    q = r.normal(size=4)
    d.qpos[3:7] = q / np.linalg.norm(q)
    d.qpos[7:] = r.uniform(-1.0, 1.0, 6)
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(np.asarray(fk(np.asarray(d.qpos, np.float32))), d.site_xpos, atol=3e-6)


def test_site_positions_of_world_sites_static_bodies_and_offset_hinges():
  m = mujoco.MjModel.from_xml_string(
    '<mujoco><worldbody><site name="w" pos="1 2 3"/><body name="post" pos="0 1 0" euler="0 0 0.3">'
    '<site name="p" pos="0.1 0 0"/></body><body name="base"><freejoint/><geom size="0.1"/>'
    '<body name="arm" pos="0.2 0 0" quat="0.9 0.1 0.3 0.2"><joint axis="0.6 0 0.8" pos="0.05 0.02 0" ref="0.2"/>'
    '<geom size="0.05"/><site name="tip" pos="0 0 -0.3"/></body></body></worldbody></mujoco>'
  )
  d = mujoco.MjData(m)
  d.qpos[:] = [0.1, -0.2, 0.5, 0.8, 0.2, -0.4, 0.1, 0.7]
  mujoco.mj_kinematics(m, d)
  np.testing.assert_allclose(
    np.asarray(native.site_positions(m)(np.asarray(d.qpos, np.float32))), d.site_xpos, atol=3e-6
  )


def test_site_positions_refuse_a_joint_they_do_not_model():
  m = mujoco.MjModel.from_xml_string(
    '<mujoco><worldbody><body name="cart"><freejoint/><geom size="0.1"/><body name="slider"><joint type="slide"/>'
    '<geom size="0.1"/></body></body></worldbody></mujoco>'
  )
  with pytest.raises(ValueError, match="'slider'"):
    native.site_positions(m)


def test_bad_backend_is_refused_naming_the_valid_ones(capsys):
  with pytest.raises(ValueError, match=r"RecordConfig\.backend='gpu': expected one of 'mujoco', 'mjx'"):
    record.RecordConfig(backend="gpu").validate()
  with pytest.raises(ValueError, match="threads"):
    record.RecordConfig(threads=-1).validate()
  assert record.main(["--backend", "gpu", "--episodes", "1", "--seconds", "0.01"]) == 2
  assert "backend='gpu'" in capsys.readouterr().err


def _schema(path):
  """Every group and dataset of a file: (kind, shape after the time axis, dtype, chunks, filters,
  attribute names and types)."""
  out = {}

  def visit(name, obj):
    attrs = {k: type(v).__name__ if not isinstance(v, np.ndarray) else v.dtype.str for k, v in obj.attrs.items()}
    if isinstance(obj, h5py.Dataset):
      out[name] = ("dataset", obj.shape[1:], obj.dtype.str, obj.chunks, obj.compression, obj.shuffle, attrs)
    else:
      out[name] = ("group", attrs)

  with h5py.File(path, "r") as f:
    visit("/", f)
    f.visititems(visit)
  return out


EPISODES = dict(episodes=2, seconds=0.05, chunk_seconds=0.05, seed=3)


@pytest.fixture(scope="module")
def both_backends(tmp_path_factory):
  """The same two 50-step episodes recorded by each backend (the one MJX compile of this file)."""
  d = tmp_path_factory.mktemp("backends")
  cfg = record.RecordConfig(**EPISODES, threads=2)
  paths = {}
  for backend in record.BACKENDS:
    paths[backend] = str(d / f"{backend}.h5")
    record.Recorder(dataclasses.replace(cfg, backend=backend, out=paths[backend])).run(progress=False)
  return paths


def test_backends_write_the_same_schema(both_backends):
  a, b = (_schema(both_backends[k]) for k in ("mjx", "mujoco"))
  assert a == b and "trajectories/traj_0001/truth/foot_pos" in a
  with h5py.File(both_backends["mjx"], "r") as fa, h5py.File(both_backends["mujoco"], "r") as fb:
    differ = {k for k in fa.attrs if not np.array_equal(fa.attrs[k], fb.attrs[k])}
    assert differ <= {"created", "wall_s", "record_config"}
    ca, cb = json.loads(fa.attrs["record_config"]), json.loads(fb.attrs["record_config"])
    assert {k for k in ca if ca[k] != cb[k]} == {"backend", "out"}
  assert data.load(both_backends["mujoco"]).names == ["traj_0000", "traj_0001"]  # the loader's checks pass


def test_backends_record_the_same_episodes_from_the_same_starts(both_backends):
  with h5py.File(both_backends["mjx"], "r") as fa, h5py.File(both_backends["mujoco"], "r") as fb:
    for name in fa["trajectories"]:
      ga, gb = fa["trajectories"][name], fb["trajectories"][name]
      for k in ("episode", "command", "friction", "push_time_s", "push_force_n", "push_seconds", "n_steps"):
        np.testing.assert_array_equal(ga.attrs[k], gb.attrs[k], err_msg=k)
      for c in ("truth/base_pos", "truth/base_vel", "truth/base_quat", "joints/q", "time", "joints/time"):
        np.testing.assert_array_equal(ga[c][0], gb[c][0], err_msg=c)  # row 0 is the start itself
      np.testing.assert_array_equal(ga["time"][()], gb["time"][()])
      np.testing.assert_allclose(ga["joints/qd"][0], gb["joints/qd"][0], atol=1e-6)  # the same noise draws


# MJX and native MuJoCo agree to float32 and solver precision step by step; what separates them
# over 50 steps is the first one: the start puts the lower foot exactly on the floor, where the
# contact is active in float64 and, after rounding to float32, not (20-30 N of touch force, about
# 1 mm/s of base velocity and 0.1 rad/s of joint rate after the step), which fades as the foot
# loads. The bounds are about 3x the largest differences measured over these and other seeds.
AGREE_50_STEPS = {
  "truth/base_pos": 1e-4,  # m
  "truth/base_quat": 1e-4,
  "truth/foot_pos": 5e-4,  # m
  "joints/q": 2e-3,  # rad (the 14-bit encoder's LSB is 3.8e-4)
  "truth/base_vel": 4e-3,  # m/s
  "joints/qd": 0.4,  # rad/s
  "imu/gyro": 0.03,  # rad/s
}
AGREE_AFTER_FIRST_STEP = {"imu/acc": 0.5, "contact/force": 10.0}  # m/s², N


def test_backends_agree_over_the_first_steps(both_backends):
  with h5py.File(both_backends["mjx"], "r") as fa, h5py.File(both_backends["mujoco"], "r") as fb:
    for name in fa["trajectories"]:
      ga, gb = fa["trajectories"][name], fb["trajectories"][name]
      for c, tol in AGREE_50_STEPS.items():
        np.testing.assert_allclose(ga[c][()], gb[c][()], rtol=0, atol=tol, err_msg=c)
      for c, tol in AGREE_AFTER_FIRST_STEP.items():
        np.testing.assert_allclose(ga[c][1:], gb[c][1:], rtol=0, atol=tol, err_msg=c)
      assert (ga["contact/flag"][1:] == gb["contact/flag"][1:]).mean() >= 0.95


def test_native_robot_walks_and_threads_do_not_change_the_file(tmp_path):
  """A second of walking without a fall, and the same file from 1 and 2 rollout threads."""
  # two episodes, as in both_backends: the same jitted step, compiled once per run of the suite
  cfg = record.RecordConfig(episodes=2, seconds=1.0, chunk_seconds=0.5, seed=5, vx_min=0.5, push_max_n=10.0)
  paths = []
  for threads in (1, 2):
    paths.append(str(tmp_path / f"t{threads}.h5"))
    res = record.Recorder(dataclasses.replace(cfg, threads=threads, out=paths[-1])).run(progress=False)
    assert res["fell"] == 0 and res["backend"] == "mujoco"
  a, b = data.load(paths[0]), data.load(paths[1])
  for f in ("acc", "gyro", "q", "contact_force", "true_pos", "true_vel", "true_foot_pos"):
    np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
  assert np.all(a.lengths == 1000)
  assert a.true_pos[:, :, 2].min() > 0.5  # the base stays up
  step_m = np.linalg.norm(a.true_pos[:, -1, :2] - a.true_pos[:, 0, :2], axis=1)
  # and moves on: 0.14 and 0.18 m in this first second (double support, a short first step, the
  # command ramping at 1 m/s² to >= 0.5 m/s)
  assert np.all(step_m > 0.1), step_m
