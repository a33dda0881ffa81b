"""Dataset schema: writer/loader round trip (biped and N feet), version 1, every bad-input case, biped CSV import."""

import os

import h5py
import numpy as np
import pytest

from estimator import data
from mjx_envs.biped import model as bm
from toolkit import dataset as schema


def _traj(T=50, joint_every=1, seed=0):
  r = np.random.default_rng(seed)
  t = np.arange(T) * 1e-3
  q = r.normal(size=(T, 4))
  q /= np.linalg.norm(q, axis=1, keepdims=True)
  tj = t[::joint_every]
  Tj = tj.shape[0]
  return {
    "time": t,
    "imu/quat": q,
    "imu/gyro": r.normal(size=(T, 3)),
    "imu/acc": r.normal(size=(T, 3)),
    "joints/time": tj,
    "joints/q": r.normal(size=(Tj, 6)),
    "joints/qd": r.normal(size=(Tj, 6)),
    "contact/flag": (r.random((Tj, 2)) > 0.5) * 1.0,
    "contact/force": r.random((Tj, 2)) * 100,
    "truth/base_pos": r.normal(size=(T, 3)),
    "truth/base_vel": r.normal(size=(T, 3)),
    "truth/base_quat": q,
    "truth/foot_pos": r.normal(size=(T, 2, 3)),
  }


def _write(path, trajs):
  with schema.Writer(str(path), {"dt_s": 1e-3, **data.biped_attrs()}) as w:
    for name, tr in trajs.items():
      w.create(name, {"command": [0.5, 0.0, 0.0]})
      w.append(name, tr)
  return str(path)


def test_round_trip_pads_with_a_mask(tmp_path):
  a, b = _traj(50, seed=1), _traj(30, seed=2)
  p = _write(tmp_path / "x.h5", {"a": a, "b": b})
  batch = data.load(p)
  assert batch.names == ["a", "b"] and batch.acc.shape == (2, 50, 3)
  assert batch.mask.sum(1).tolist() == [50, 30] and batch.lengths.tolist() == [50, 30]
  np.testing.assert_allclose(batch.acc[1, :30], b["imu/acc"], rtol=1e-6)
  np.testing.assert_allclose(batch.true_foot_pos[0], a["truth/foot_pos"], rtol=1e-6)
  assert np.all(np.diff(batch.t[1]) > 0)  # padding keeps time increasing
  assert batch.traj_attrs[0]["command"] == [0.5, 0.0, 0.0]
  assert batch.meta["schema_version"] == schema.SCHEMA_VERSION == 2
  assert batch.meta["foot_names"] == ["foot_L", "foot_R"] and batch.meta["base_frame"] == "imu"
  assert batch.meta["model_format"] == "mjcf" and "<mujoco" in batch.meta["model_xml"]


def test_four_feet_without_orientation_stream_or_full_truth(tmp_path):
  r = np.random.default_rng(3)
  T, J, N = 30, 12, 4
  t = np.arange(T) * 2.5e-3
  tr = {
    "time": t,
    "imu/gyro": r.normal(size=(T, 3)),
    "imu/acc": r.normal(size=(T, 3)),
    "joints/time": t,
    "joints/q": r.normal(size=(T, J)),
    "joints/qd": r.normal(size=(T, J)),
    "contact/flag": (r.random((T, N)) > 0.5) * 1.0,
    "contact/force": r.random((T, N)),
    "truth/base_pos": r.normal(size=(T, 3)),
  }
  attrs = {
    "joint_names": [f"j{i}" for i in range(J)],
    "foot_names": ["FR_foot", "FL_foot", "RR_foot", "RL_foot"],
    "base_frame": "trunk",
    "model_xml": '<robot name="x"></robot>',
    "dt_s": 2.5e-3,
  }
  p = schema.write(str(tmp_path / "q.h5"), attrs, {"a": tr})
  b = data.load(p)
  assert b.q.shape == (1, T, J) and b.contact.shape == (1, T, N) and b.true_foot_pos.shape == (1, T, N, 3)
  assert b.meta["model_format"] == "urdf" and b.meta["base_frame"] == "trunk" and b.n_feet == 4
  assert not b.meta["has_orientation"] and np.all(np.isnan(b.imu_quat))
  assert b.has_truth and b.meta["truth_channels"] == ["truth/base_pos"] and np.all(np.isnan(b.true_vel))
  np.testing.assert_allclose(b.q[0], tr["joints/q"], rtol=1e-6)
  assert data.main(["check", p]) == 0
  with h5py.File(p, "r+") as f:
    del f.attrs["base_frame"]
  with pytest.raises(data.DatasetError, match="base_frame"):
    data.load(p)


def test_slow_joint_stream_is_held_and_flagged(tmp_path):
  a = _traj(40, joint_every=4)
  p = _write(tmp_path / "x.h5", {"a": a})
  batch = data.load(p)
  assert batch.joint_fresh[0, :8].tolist() == [True, False, False, False, True, False, False, False]
  np.testing.assert_allclose(batch.q[0, 5], a["joints/q"][1], rtol=1e-6)


def _corrupt(tmp_path, fn):
  p = _write(tmp_path / "bad.h5", {"good": _traj(20, seed=3), "t7": _traj(20, seed=4)})
  with h5py.File(p, "r+") as f:
    fn(f, f["trajectories/t7"])
  return p


def _replace(g, path, value):
  del g[path]
  g[path] = value


@pytest.mark.parametrize(
  "case, fn, words",
  [
    ("missing channel", lambda f, g: g.__delitem__("imu/gyro"), ["'t7'", "imu/gyro", "missing"]),
    ("wrong shape", lambda f, g: _replace(g, "imu/acc", np.zeros((20, 4))), ["'t7'", "imu/acc", "(T, 3)"]),
    ("NaN", lambda f, g: g["joints/q"].__setitem__((5, 2), np.nan), ["'t7'", "joints/q", "NaN", "sample 5"]),
    ("Inf", lambda f, g: g["imu/acc"].__setitem__((3, 0), np.inf), ["'t7'", "imu/acc", "NaN/Inf"]),
    ("time not increasing", lambda f, g: g["time"].__setitem__(10, 0.0), ["'t7'", "'time'", "increasing"]),
    (
      "streams of different lengths",
      lambda f, g: _replace(g, "joints/qd", np.zeros((19, 6))),
      ["'t7'", "joints/qd", "19", "20"],
    ),
    (
      "quaternion not unit",
      lambda f, g: g["imu/quat"].__setitem__(4, [1.0, 0.1, 0, 0]),
      ["'t7'", "imu/quat", "unit", "sample 4"],
    ),
    (
      "unknown schema version",
      lambda f, g: f.attrs.__setitem__("schema_version", 99),
      ["schema_version=99", "unknown"],
    ),
    ("wrong schema", lambda f, g: f.attrs.__setitem__("schema", "other"), ["schema='other'"]),
    ("joint count", lambda f, g: _replace(g, "joints/q", np.zeros((20, 5))), ["'t7'", "joints/q", "(T, 6)"]),
    ("robot file missing", lambda f, g: f.attrs.__delitem__("model_xml"), ["model_xml", "missing"]),
  ],
)
def test_bad_input_is_named(tmp_path, case, fn, words):
  p = _corrupt(tmp_path, fn)
  with pytest.raises(data.DatasetError) as e:
    data.load(p)
  msg = str(e.value)
  for w in words:
    assert w in msg, (case, msg)


def test_truncated_file_is_a_clear_error(tmp_path):
  p = _write(tmp_path / "x.h5", {"a": _traj(400), "b": _traj(400)})
  size = os.path.getsize(p)
  with open(p, "r+b") as f:
    f.truncate(size // 2)
  with pytest.raises(data.DatasetError, match="truncated"):
    data.load(p)


def test_writer_leaves_no_half_file(tmp_path):
  out = tmp_path / "x.h5"
  with pytest.raises(RuntimeError):
    with schema.Writer(str(out), data.biped_attrs()) as w:
      w.create("a")
      w.append("a", _traj(10))
      raise RuntimeError("interrupted")
  assert not out.exists() and not [p for p in os.listdir(tmp_path) if p.startswith(".tmp")]


def test_csv_import_round_trips_and_names_missing_columns(tmp_path):
  tr = _traj(25, seed=5)
  cols = {
    "t": tr["time"],
    "qw": tr["imu/quat"][:, 0],
    "qx": tr["imu/quat"][:, 1],
    "qy": tr["imu/quat"][:, 2],
    "qz": tr["imu/quat"][:, 3],
  }
  for i, ax in enumerate("xyz"):
    cols[f"gyro_{ax}"] = tr["imu/gyro"][:, i]
    cols[f"acc_{ax}"] = tr["imu/acc"][:, i]
  for j, n in enumerate(bm.JOINTS):
    cols[f"q_{n}"] = tr["joints/q"][:, j]
    cols[f"qd_{n}"] = tr["joints/qd"][:, j]
  cols.update(
    contact_L=tr["contact/flag"][:, 0],
    contact_R=tr["contact/flag"][:, 1],
    force_L=tr["contact/force"][:, 0],
    force_R=tr["contact/force"][:, 1],
  )
  path = tmp_path / "walk01.csv"
  names = list(cols)
  np.savetxt(path, np.stack([cols[n] for n in names], 1), delimiter=",", header=",".join(names), comments="")
  out = data.import_csv([str(path)], str(tmp_path / "robot.h5"))
  b = data.load(out)
  assert b.names == ["walk01"] and not b.has_truth
  np.testing.assert_allclose(b.gyro[0], tr["imu/gyro"], rtol=1e-6)
  bad = tmp_path / "bad.csv"
  np.savetxt(bad, np.zeros((3, 2)), delimiter=",", header="t,qw", comments="")
  with pytest.raises(data.DatasetError, match="missing CSV column"):
    data.import_csv([str(bad)], str(tmp_path / "bad.h5"))
  assert not (tmp_path / "bad.h5").exists()


def test_iter_chunks_covers_every_trajectory(tmp_path):
  p = _write(tmp_path / "x.h5", {f"t{i}": _traj(10 + i, seed=i) for i in range(5)})
  got = [n for b in data.iter_chunks(p, chunk_trajectories=2) for n in b.names]
  assert got == [f"t{i}" for i in range(5)]


def test_example_dataset_loads():
  p = os.path.join(os.path.dirname(__file__), "..", "examples", "biped_small.h5")
  b = data.load(p)
  assert b.has_truth and len(b.names) >= 2 and os.path.getsize(p) <= 5 * 2**20
  # a version-1 file (schema mjx-biped-walk) reads as the biped
  assert (b.meta["schema"], b.meta["schema_version"]) == ("mjx-biped-walk", 1)
  assert b.meta["foot_names"] == list(bm.FEET) and b.meta["foot_labels"] == ["left", "right"]
  assert b.meta["base_frame"] == "imu" and b.q.shape[-1] == 6 and b.contact.shape[-1] == 2
