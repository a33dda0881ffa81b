"""Real-log import: column map, conditioning oracles, truth alignment, bad input, ROS 2 bags, the Go1 log."""

import copy
import json
import os

import numpy as np
import pytest

from estimator import data
from estimator.importers import column_map as C
from estimator.importers import robot_file, rosbag, signals, truth_align
from mjx_envs.biped import model as bm

G = 9.81
MASS = robot_file.read(bm.ASSET).mass_kg
GO1 = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "realdata", "go1")
GO1 = os.environ.get("GO1_DATA", os.path.abspath(GO1))
needs_go1 = pytest.mark.skipif(not os.path.exists(os.path.join(GO1, "go1.csv")), reason=f"Go1 log absent at {GO1}")
GO1_MAP = os.path.join(os.path.dirname(__file__), "..", "examples", "go1_columns.toml")

F_JOINT_HZ, COUNTS_PER_N, BIAS = 1.5, 10.0, np.array([-5.0, 3.0])


def yaw_rate(t):
  return 0.6 * np.sin(2 * np.pi * 0.15 * t) + 0.3 * np.sin(2 * np.pi * 0.37 * t + 0.4)


def yaw(t):
  return -0.6 / (2 * np.pi * 0.15) * np.cos(2 * np.pi * 0.15 * t) - 0.3 / (2 * np.pi * 0.37) * np.cos(
    2 * np.pi * 0.37 * t + 0.4
  )


def stance(t):
  """(T, 2): the left foot on the ground in the first half of each second, the right in the second."""
  left = (t % 1.0) < 0.5
  return np.stack([left, ~left], -1).astype(float)


def _log(tmp_path, seconds=12.0, rate=200.0, seed=0):
  """A biped log as a robot would write it: irregular and duplicated stamps, degrees, a flipped
  gyro axis, force counts with a bias; a mocap file without stamps at 57.3 Hz from 1.2 s earlier."""
  r = np.random.default_rng(seed)
  n = int(seconds * rate)
  t = 10.0 + np.cumsum(np.full(n, 1 / rate) + r.uniform(-0.3, 0.3, n) / rate)
  dup = r.choice(np.arange(5, n - 5), 6, replace=False)
  t = np.sort(np.concatenate([t, t[dup]]))  # duplicated stamps
  phase = np.arange(6) * 0.5
  q = 0.3 * np.sin(2 * np.pi * F_JOINT_HZ * t[:, None] + phase) + np.array([0, 0.4, -0.8, 0, 0.4, -0.8])
  gyro = np.stack([0.1 * np.sin(3 * t), 0.05 * np.cos(2 * t), yaw_rate(t)], -1)
  acc = np.stack([0.2 * np.sin(t), 0.1 * np.cos(t), G + 0.3 * np.sin(5 * t)], -1)
  force = stance(t) * MASS * G * COUNTS_PER_N + BIAS
  cols = {"stamp_ms": t * 1e3}
  cols.update({f"w{a}": gyro[:, i] * (-1 if a == "y" else 1) for i, a in enumerate("xyz")})  # y flipped
  cols.update({f"a{a}": acc[:, i] for i, a in enumerate("xyz")})
  cols.update({f"q_{j}": np.degrees(q[:, k]) for k, j in enumerate(bm.JOINTS)})
  cols.update({"fL": np.round(force[:, 0]), "fR": np.round(force[:, 1])})
  psi_log = yaw(t)
  cols.update({"ox": 0 * t, "oy": 0 * t, "oz": np.sin(psi_log / 2), "ow": np.cos(psi_log / 2)})  # x, y, z, w
  log = tmp_path / "walk.csv"
  np.savetxt(log, np.stack(list(cols.values()), -1), delimiter=",", header=",".join(cols), comments="", fmt="%.9g")
  tt = 10.0 - 1.2 + np.arange(int((seconds + 2.0) * 57.3)) / 57.3
  psi = yaw(tt)
  quat = np.stack([np.cos(psi / 2), 0 * psi, 0 * psi, np.sin(psi / 2)], -1)  # wxyz, heading only
  pos = np.stack([0.3 * tt, 0.1 * np.sin(tt), 0.5 + 0 * tt], -1)
  truth = tmp_path / "mocap.csv"
  np.savetxt(
    truth, np.concatenate([pos, quat[:, [1, 2, 3, 0]]], -1), delimiter=",", header="x,y,z,x,y,z,w", comments=""
  )
  return str(log), str(truth)


def _map(log, truth=None):
  m = {
    "name": "walk",
    "log": {"file": log, "time": {"column": "stamp_ms", "unit": "ms"}, "rate_hz": 200.0},
    "robot": {"file": bm.ASSET, "base_frame": "imu", "feet": list(bm.FEET), "joints": list(bm.JOINTS)},
    "imu": {
      "gyro": {"columns": ["wx", "wy", "wz"], "unit": "rad/s", "frame": "base", "sign": [1, -1, 1]},
      "acc": {"columns": ["ax", "ay", "az"], "unit": "m/s^2", "frame": "base"},
    },
    "joints": {
      "q": {"columns": [f"q_{j}" for j in bm.JOINTS], "unit": "deg"},
      "differentiator": {"method": "savgol", "window_s": 0.03, "order": 2},
    },
    "contact": {"bias": "auto", "on": 0.6 * MASS * G * COUNTS_PER_N, "off": 0.2 * MASS * G * COUNTS_PER_N},
  }
  m["contact"]["force"] = {"columns": ["fL", "fR"], "unit": "count", "scale": "weight"}
  if truth:
    m["truth"] = {
      "file": truth,
      "position": {"columns": [0, 1, 2], "unit": "m"},
      "quat": {"columns": [3, 4, 5, 6], "order": "xyzw"},
      "align": "gyro",
    }
  return m


def _write_map(tmp_path, m, name="map.json"):
  p = tmp_path / name
  p.write_text(json.dumps(m))
  return str(p)


# ---- conditioning oracles -------------------------------------------------------------------
def test_savgol_derivative_is_exact_on_quadratics_and_quieter_than_central_difference():
  dt = 2.5e-3
  t = np.arange(400) * dt
  x = (3.0 * t**2 - 2.0 * t + 0.5)[:, None]
  np.testing.assert_allclose(signals.differentiate(x, dt), (6.0 * t - 2.0)[:, None], atol=1e-9)
  r = np.random.default_rng(0)
  noise = r.normal(0, 1e-3, (4000, 1))  # encoder noise only
  sg = signals.differentiate(noise, dt, "savgol", 0.03, 2).std()
  cd = signals.differentiate(noise, dt, "central").std()
  assert sg < cd / 5


def test_schmitt_trigger_by_hand():
  x = np.array([0, 5, 11, 9, 6, 4, 6, 9, 11, 3, 12.0])[:, None]
  got = signals.schmitt(x, on=10, off=5)[:, 0]
  assert got.tolist() == [0, 0, 1, 1, 1, 0, 0, 0, 1, 0, 1]
  with pytest.raises(signals.SignalError, match=r"off=10\.0 must be below on=5"):
    signals.schmitt(x, on=5.0, off=10.0)


def test_time_repair_drops_duplicates_and_refuses_backwards():
  assert signals.repair_time(np.array([0, 1, 1, 2, 2, 2, 3.0]), "t").tolist() == [0, 1, 3, 6]
  with pytest.raises(signals.SignalError, match=r"t: time goes backwards at row 3"):
    signals.repair_time(np.array([0, 1, 2, 1.5, 3.0]), "t")


# ---- the importer ---------------------------------------------------------------------------
def test_csv_import_converts_units_signs_contact_and_joint_velocity(tmp_path):
  log, _ = _log(tmp_path)
  out = C.import_log(_write_map(tmp_path, _map(log)), str(tmp_path / "walk.h5"))
  b = data.load(out)
  assert b.names == ["walk"] and b.q.shape[-1] == 6 and b.n_feet == 2 and not b.has_truth
  assert b.meta["base_frame"] == "imu" and b.meta["model_format"] == "mjcf" and b.meta["foot_names"] == list(bm.FEET)
  assert not b.meta["has_orientation"]
  t = b.t[0]
  np.testing.assert_allclose(np.diff(t), 1 / 200, atol=1e-9)  # uniform grid
  q = 0.3 * np.sin(2 * np.pi * F_JOINT_HZ * t[:, None] + np.arange(6) * 0.5) + np.array([0, 0.4, -0.8, 0, 0.4, -0.8])
  np.testing.assert_allclose(b.q[0], q, atol=2e-4)  # degrees -> rad, resampled
  qd = 0.3 * 2 * np.pi * F_JOINT_HZ * np.cos(2 * np.pi * F_JOINT_HZ * t[:, None] + np.arange(6) * 0.5)
  np.testing.assert_allclose(b.qd[0, 5:-5], qd[5:-5], atol=0.02)  # Savitzky-Golay on the grid
  np.testing.assert_allclose(b.gyro[0, :, 2], yaw_rate(t), atol=2e-3)
  np.testing.assert_allclose(b.gyro[0, :, 1], 0.05 * np.cos(2 * t), atol=2e-3)  # sign flipped back
  assert (b.contact[0] == stance(t)).mean() > 0.98  # hysteresis on the bias-free counts
  np.testing.assert_allclose(b.traj_attrs[0]["contact_bias"], BIAS, atol=1.0)
  np.testing.assert_allclose(b.traj_attrs[0]["contact_scale_n_per_unit"], 1 / COUNTS_PER_N, rtol=0.02)
  np.testing.assert_allclose(b.contact_force[0].sum(-1).mean(), MASS * G, rtol=1e-3)


def test_an_orientation_stream_is_reordered_and_resampled(tmp_path):
  log, _ = _log(tmp_path, seconds=3.0)
  m = _map(log)
  m["imu"]["quat"] = {"columns": ["ox", "oy", "oz", "ow"], "order": "xyzw"}
  b = data.load(C.import_log(_write_map(tmp_path, m), str(tmp_path / "walk.h5")))
  assert b.meta["has_orientation"]
  psi = yaw(b.t[0])
  np.testing.assert_allclose(
    b.imu_quat[0], np.stack([np.cos(psi / 2), 0 * psi, 0 * psi, np.sin(psi / 2)], -1), atol=1e-4
  )


def test_truth_without_time_stamps_is_aligned_by_the_gyro(tmp_path, capsys):
  from estimator.importers.__main__ import main

  log, truth = _log(tmp_path)
  mp = _write_map(tmp_path, _map(log, truth))
  assert main(["align-truth", mp]) == 0
  fits = json.loads(capsys.readouterr().out)
  assert fits["order xyzw (declared)"]["rate_hz"] == pytest.approx(57.3, abs=0.05)
  assert fits["order wxyz"]["residual_deg"] > 10 * fits["order xyzw (declared)"]["residual_deg"]
  out = C.import_log(mp, str(tmp_path / "walk.h5"))
  b = data.load(out)
  a = b.traj_attrs[0]["truth_alignment"]
  assert a["rate_hz"] == pytest.approx(57.3, abs=0.05)
  assert a["t0_s"] == pytest.approx(10.0 - 1.2, abs=0.01)
  assert a["residual_deg"] < 0.5 and a["correlation"] > 0.8
  assert b.has_truth and b.meta["truth_world_aligned"] is False
  np.testing.assert_allclose(b.true_pos[0, :, 0], 0.3 * b.t[0], atol=2e-3)
  np.testing.assert_allclose(b.true_vel[0, 5:-5, 0], 0.3, atol=2e-3)


def test_truth_align_finds_rate_and_start_directly():
  t = 5.0 + np.arange(0, 15, 1 / 400)
  gyro = np.stack([0 * t, 0 * t, yaw_rate(t) + 0.01], -1)  # a gyro z bias
  tt = 5.0 + 0.7 + np.arange(int(13 * 91.0)) / 91.0
  psi = yaw(tt)
  fit = truth_align.estimate(t, gyro, np.stack([np.cos(psi / 2), 0 * psi, 0 * psi, np.sin(psi / 2)], -1))
  assert fit.rate_hz == pytest.approx(91.0, abs=0.02) and fit.offset_s == pytest.approx(0.7, abs=0.005)
  assert fit.gyro_z_bias_rad_s == pytest.approx(0.01, abs=1e-3)


def _no_leftovers(tmp_path, out):
  assert not os.path.exists(out)
  assert not [p for p in os.listdir(tmp_path) if p.startswith(".tmp")]


def _set(m, dotted, value):
  cur = m
  *path, last = dotted.split(".")
  for k in path:
    cur = cur[k]
  cur[last] = value


def _edit_csv(path, fn):
  with open(path) as fh:
    lines = fh.read().splitlines()
  lines = fn(lines)
  with open(path, "w") as fh:
    fh.write("\n".join(lines) + "\n")


def _nan_row(lines, value):
  cells = lines[40].split(",")
  cells[3] = value
  lines[40] = ",".join(cells)
  return lines


def _backwards(lines):
  lines[60], lines[61] = lines[61], lines[60]
  return lines


@pytest.mark.parametrize(
  "case, edit_map, edit_csv, words",
  [
    (
      "missing column",
      ("joints.q.columns", ["q_nope"] + [f"q_{j}" for j in bm.JOINTS[1:]]),
      None,
      ["joints.q.columns[0]", "'q_nope'", "not in"],
    ),
    ("degrees declared as radians", ("joints.q.unit", "rad"), None, ["joints.q.unit = 'rad'", "degrees"]),
    (
      "counts declared as newtons",
      ("contact.force", {"columns": ["fL", "fR"], "unit": "N"}),
      None,
      ["contact.force.unit = 'N'", "weight", "counts"],
    ),
    ("g declared as m/s^2", ("imu.acc.unit", "g"), None, ["imu.acc.unit = 'g'", "m/s^2"]),
    ("deg/s declared as rad/s", ("imu.gyro.unit", "rad/s"), "gyro_deg", ["imu.gyro.unit = 'rad/s'", "deg/s"]),
    ("NaN row", None, lambda ls: _nan_row(ls, "nan"), ["imu.gyro.columns[2]", "'wz'", "NaN/Inf", "line 41"]),
    ("Inf row", None, lambda ls: _nan_row(ls, "inf"), ["'wz'", "NaN/Inf"]),
    ("time backwards", None, _backwards, ["log.time", "backwards", "row 60"]),
    (
      "robot file without the foot frame",
      ("robot.feet", ["foot_L", "toe_R"]),
      None,
      ["robot.feet[1] = 'toe_R'", "no body or site"],
    ),
    ("robot file without the base frame", ("robot.base_frame", "trunk"), None, ["robot.base_frame = 'trunk'"]),
    ("joint count", ("robot.joints", list(bm.JOINTS[:5])), None, ["robot.joints", "5 joints named", "6 movable"]),
    (
      "joint columns count",
      ("joints.q.columns", [f"q_{j}" for j in bm.JOINTS[:5]]),
      None,
      ["joints.q.columns", "5 columns", "6 joints"],
    ),
    (
      "joint not in the robot",
      ("robot.joints", ["abad_L", "hip_L", "knee_L", "abad_R", "hip_R", "ankle_R"]),
      None,
      ["robot.joints", "ankle_R"],
    ),
  ],
)
def test_bad_input_is_named_and_nothing_is_written(tmp_path, case, edit_map, edit_csv, words):
  log, _ = _log(tmp_path, seconds=2.0)
  m = _map(log)
  if edit_map:
    _set(m, *edit_map)
  if edit_csv == "gyro_deg":
    _edit_csv(
      log,
      lambda ls: (
        ls[:1]
        + [",".join(c if i != 3 else str(float(c) * 57.3 * 40) for i, c in enumerate(l.split(","))) for l in ls[1:]]
      ),
    )
  elif edit_csv:
    _edit_csv(log, edit_csv)
  out = str(tmp_path / "bad.h5")
  with pytest.raises(C.MapError) as e:
    C.import_log(_write_map(tmp_path, m), out)
  for w in words:
    assert w in str(e.value), (case, str(e.value))
  _no_leftovers(tmp_path, out)


def test_cli_reports_a_map_error_with_exit_code_2(tmp_path, capsys):
  from estimator.importers.__main__ import main

  log, _ = _log(tmp_path, seconds=2.0)
  m = _map(log)
  m["imu"]["acc"]["columns"][0] = "accel_x"
  assert main(["csv", _write_map(tmp_path, m), "--out", str(tmp_path / "x.h5")]) == 2
  assert "imu.acc.columns[0]: column 'accel_x'" in capsys.readouterr().err


# ---- ROS 2 bags ------------------------------------------------------------------------------
def _write_bag(path, storage):
  from rosbags.rosbag2 import StoragePlugin, Writer
  from rosbags.typesys import Stores, get_typestore

  ts = get_typestore(Stores.ROS2_HUMBLE)
  T = ts.types
  Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
  V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
  hdr = lambda s, f="base": Header(stamp=Time(sec=int(s), nanosec=int(round((s % 1) * 1e9))), frame_id=f)
  cov = np.zeros(9)
  t_imu = 100.0 + np.arange(0, 3.0, 1 / 200)
  t_js = 100.0 + 0.0013 + np.arange(0, 3.0, 1 / 100)  # a slower joint stream on its own clock ticks
  plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
  with Writer(path, version=8, storage_plugin=plugin) as w:
    ci = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
    cj = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
    cf = [w.add_connection(f"/force/{f}", "geometry_msgs/msg/WrenchStamped", typestore=ts) for f in bm.FEET]
    cm = w.add_connection("/mocap", "geometry_msgs/msg/PoseStamped", typestore=ts)
    for s in 100.0 - 0.5 + np.arange(0, 4.0, 1 / 120):  # a mocap stream of its own, stamped
      pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=0.3 * s, y=0.0, z=0.5),
        orientation=Q(x=0.0, y=0.0, z=float(np.sin(yaw(s) / 2)), w=float(np.cos(yaw(s) / 2))),
      )
      msg = T["geometry_msgs/msg/PoseStamped"](header=hdr(s, "world"), pose=pose)
      w.write(cm, int(s * 1e9), ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))
    for s in t_imu:
      msg = T["sensor_msgs/msg/Imu"](
        header=hdr(s),
        orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=cov,
        angular_velocity=V3(x=0.0, y=0.0, z=float(yaw_rate(s))),
        angular_velocity_covariance=cov,
        linear_acceleration=V3(x=0.0, y=0.0, z=G),
        linear_acceleration_covariance=cov,
      )
      w.write(ci, int(s * 1e9), ts.serialize_cdr(msg, "sensor_msgs/msg/Imu"))
      for k, c in enumerate(cf):
        f = float(stance(np.array([s]))[0, k] * MASS * G)
        wr = T["geometry_msgs/msg/WrenchStamped"](
          header=hdr(s),
          wrench=T["geometry_msgs/msg/Wrench"](force=V3(x=0.0, y=0.0, z=f), torque=V3(x=0.0, y=0.0, z=0.0)),
        )
        w.write(c, int(s * 1e9), ts.serialize_cdr(wr, "geometry_msgs/msg/WrenchStamped"))
    for s in t_js:
      names = list(bm.JOINTS)[::-1]  # another order than the map's
      pos = [0.1 * k + 0.2 * np.sin(s) for k in range(6)][::-1]
      js = T["sensor_msgs/msg/JointState"](
        header=hdr(s), name=names, position=np.array(pos), velocity=np.array([]), effort=np.array([])
      )
      w.write(cj, int(s * 1e9), ts.serialize_cdr(js, "sensor_msgs/msg/JointState"))


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bag_import(tmp_path, storage):
  bag = str(tmp_path / "walk_bag")
  _write_bag(bag, storage)
  m = {
    "robot": {"file": bm.ASSET, "base_frame": "imu", "feet": list(bm.FEET), "joints": list(bm.JOINTS)},
    "bag": {"imu": "/imu", "joints": "/joint_states", "forces": [f"/force/{f}" for f in bm.FEET], "truth": "/mocap"},
    "contact": {"on": 0.5 * MASS * G, "off": 0.2 * MASS * G, "bias": 0.0},
    "log": {"rate_hz": 200.0},
  }
  out = rosbag.import_bag(_write_map(tmp_path, m), bag, str(tmp_path / "bag.h5"))
  b = data.load(out)
  t = b.t[0]
  assert b.meta["source"] == "ros2 bag" and b.q.shape[-1] == 6 and abs(t[0] - 100.0) < 1e-6
  np.testing.assert_allclose(b.gyro[0, :, 2], yaw_rate(t), atol=1e-6)
  inner = (t > t[0] + 0.02) & (t < t[-1] - 0.02)
  want_q = np.array([0.1 * k for k in range(6)])[None] + 0.2 * np.sin(t[:, None])
  np.testing.assert_allclose(b.q[0][inner], want_q[inner], atol=1e-4)  # names matched, stream interpolated
  np.testing.assert_allclose(b.qd[0][inner][5:-5], (0.2 * np.cos(t[:, None]) + 0 * want_q)[inner][5:-5], atol=1e-3)
  assert (b.contact[0] == stance(t)).mean() > 0.98
  assert b.has_truth and b.meta["truth_world_aligned"] is False
  np.testing.assert_allclose(b.true_pos[0, :, 0], 0.3 * t, atol=1e-4)
  np.testing.assert_allclose(np.unwrap(2 * np.arctan2(b.true_quat[0, :, 3], b.true_quat[0, :, 0])), yaw(t), atol=1e-4)
  m2 = copy.deepcopy(m)
  m2["bag"]["imu"] = "/imu_raw"
  with pytest.raises(C.MapError, match=r"bag.imu = '/imu_raw': no such topic"):
    rosbag.import_bag(_write_map(tmp_path, m2, "m2.json"), bag, str(tmp_path / "bad.h5"))
  assert not os.path.exists(tmp_path / "bad.h5")


# ---- the Go1 log ------------------------------------------------------------------------------
@needs_go1
def test_go1_log_imports(tmp_path):
  out = C.import_log(GO1_MAP, str(tmp_path / "go1.h5"), data_dir=GO1)
  b = data.load(out)
  assert b.n_feet == 4 and b.q.shape[-1] == 12 and b.meta["model_format"] == "urdf"
  assert b.meta["dt_s"] == pytest.approx(2.5e-3) and b.lengths[0] > 10000
  a = b.traj_attrs[0]["truth_alignment"]
  assert 57.0 < a["rate_hz"] < 58.5 and -2.0 < a["offset_s"] < -1.3 and a["residual_deg"] < 6
  duty = b.contact[0].mean(0)
  assert np.all((duty > 0.45) & (duty < 0.85))  # a trot: each foot down most of the time, not always
  assert b.contact_force[0].sum(-1).mean() == pytest.approx(
    b.traj_attrs[0]["contact_scale_n_per_unit"] * 0 + MASS_GO1(b), rel=1e-3
  )


def MASS_GO1(b):
  return robot_file.read(os.path.join(GO1, "go1.urdf")).mass_kg * G
