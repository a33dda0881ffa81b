"""Biped sensors and recorder: noise statistics, the IMU's physics, seeded determinism."""

import dataclasses
import math

import flax.struct
import h5py
import jax
import jax.numpy as jp
import numpy as np
import pytest

from estimator import data
from mjx_envs.biped import model as bm
from mjx_envs.biped import record, sensors, walk_eval


class _Hold:
  """A joint-space PD hold: the robot topples, which gives trajectories of different lengths."""

  @dataclasses.dataclass(frozen=True)
  class WalkerConfig:
    kp: float = 200.0
    kd: float = 5.0

  class ControllerState(flax.struct.PyTreeNode):
    n: jax.Array

  __name__ = "tests.hold"

  def init_state(self, cfg):
    return self.ControllerState(n=jp.zeros((), jp.int32))

  def control(self, cfg, cs, meas, v, cmd):
    return jp.clip(-cfg.kp * meas["q"] - cfg.kd * meas["qd"], -80, 80), cs.replace(n=cs.n + 1)


def _clean_row():
  return {
    "quat": jp.array([1.0, 0, 0, 0]),
    "gyro": jp.zeros(3),
    "acc": jp.array([0, 0, 9.81]),
    "q": jp.zeros(6),
    "qd": jp.zeros(6),
    "force": jp.array([0.0, 80.0]),
  }


def test_white_noise_matches_its_density():
  cfg = dataclasses.replace(
    sensors.NoiseConfig(), gyro_bias_init=0.0, gyro_bias_walk=0.0, acc_bias_init=0.0, acc_bias_walk=0.0
  )
  ns = sensors.init_noise(cfg, jax.random.PRNGKey(0))
  keys = jax.random.split(jax.random.PRNGKey(1), 20000)
  out, _ = jax.vmap(lambda k: sensors.corrupt(cfg, ns, _clean_row(), k))(keys)
  sd = cfg.gyro_noise_density / math.sqrt(bm.PHYSICS_DT_S)
  assert np.std(np.asarray(out["gyro"])) == pytest.approx(sd, rel=0.05)
  assert np.std(np.asarray(out["acc"][:, 0])) == pytest.approx(cfg.acc_noise_density / math.sqrt(1e-3), rel=0.05)
  assert np.allclose(np.linalg.norm(np.asarray(out["quat"]), axis=1), 1.0, atol=1e-6)
  assert np.all(np.asarray(out["contact"])[:, 1] == 1) and np.all(np.asarray(out["contact"])[:, 0] == 0)


def test_bias_random_walk_grows_like_sqrt_time():
  cfg = sensors.NoiseConfig(gyro_bias_init=0.0)

  def walk(key):
    ns = sensors.init_noise(cfg, key)

    def body(ns, k):
      _, ns = sensors.corrupt(cfg, ns, _clean_row(), k)
      return ns, None

    ns, _ = jax.lax.scan(body, ns, jax.random.split(key, 1000))
    return ns.gyro_bias

  b = jax.jit(jax.vmap(walk))(jax.random.split(jax.random.PRNGKey(2), 512))
  assert np.std(np.asarray(b)) == pytest.approx(cfg.gyro_bias_walk * math.sqrt(1.0), rel=0.1)


def test_noise_config_errors_name_the_field():
  with pytest.raises(ValueError, match=r"noise\.acc_noise_density"):
    sensors.NoiseConfig(acc_noise_density=-1.0).validate()
  with pytest.raises(ValueError, match=r"noise\.joint_pos_bits"):
    sensors.NoiseConfig(joint_pos_bits=2.5).validate()


def test_record_config_errors_name_the_field():
  with pytest.raises(ValueError, match="joint_rate_hz"):
    record.RecordConfig(joint_rate_hz=300.0).validate()
  with pytest.raises(ValueError, match="friction_min"):
    record.RecordConfig(friction_min=0.0).validate()


@pytest.fixture(scope="module")
def clean_recording(tmp_path_factory):
  d = tmp_path_factory.mktemp("rec")
  cfg = record.RecordConfig(
    episodes=3,
    seconds=0.3,
    chunk_seconds=0.1,
    noise_scale=0.0,
    push_min_n=0.0,
    push_max_n=0.0,
    seed=4,
    out=str(d / "a.h5"),
  )
  rec = record.Recorder(cfg, controller=_Hold())
  rec.run(progress=False)
  rec.cfg = dataclasses.replace(cfg, out=str(d / "b.h5"))
  rec.run(progress=False)
  return d


def _rot(q):
  w, x, y, z = q
  return np.array(
    [
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
  )


def test_accelerometer_is_specific_force_of_the_recorded_motion(clean_recording):
  """R·f + g = the finite difference of the recorded world velocity (Euler step)."""
  b = data.load(str(clean_recording / "a.h5"), dtype=np.float64)
  g = np.array([0.0, 0.0, -9.81])
  for i in range(len(b.names)):
    n = b.lengths[i]
    a_world = np.einsum("tij,tj->ti", np.stack([_rot(q) for q in b.true_quat[i, :n]]), b.acc[i, :n]) + g
    dv = np.diff(b.true_vel[i, :n], axis=0) / bm.PHYSICS_DT_S
    np.testing.assert_allclose(a_world[:-1], dv, atol=1e-3)  # float32 storage
    np.testing.assert_allclose(b.imu_quat[i, :n], b.true_quat[i, :n], atol=1e-6)


def test_same_seed_same_file_contents(clean_recording):
  a = data.load(str(clean_recording / "a.h5"))
  b = data.load(str(clean_recording / "b.h5"))
  for f in ("acc", "q", "true_pos", "contact_force"):
    np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
  assert a.meta["model_hash"] == bm.model_hash() and a.meta["controller"] == "tests.hold"


def test_recorded_episodes_are_the_walk_evaluations_of_the_same_seed(clean_recording):
  """The recorder and walk_eval draw their episodes from one sampler: the file's commands,
  floors and pushes are walk_eval's for the same seed and episode fields."""
  ev = walk_eval.sample_episodes(walk_eval.EvalConfig(episodes=3, seconds=0.3, push_min_n=0.0, push_max_n=0.0, seed=4))
  with h5py.File(str(clean_recording / "a.h5"), "r") as f:
    for i in range(3):
      g = f["trajectories"][f"traj_{i:04d}"]
      np.testing.assert_allclose(np.asarray(g.attrs["command"], np.float64), ev["command"][i], rtol=0, atol=0)
      assert float(g.attrs["friction"]) == ev["friction"][i]
      assert float(g.attrs["push_time_s"]) == ev["push_time_s"][i]
