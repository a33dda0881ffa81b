"""ROS 2 bags (sqlite3 or MCAP) into the dataset schema, read with the pure-Python ``rosbags``.

    python -m estimator.importers bag MAP.toml --bag BAG_DIR_OR.mcap --out data/robot.h5

The map is a column map (:mod:`estimator.importers.column_map`: ``[robot]``, ``[contact]``,
``[joints.differentiator]``) whose ``[bag]`` section names the topics instead of columns:

``imu``      ``sensor_msgs/msg/Imu``: ``angular_velocity`` (rad/s), ``linear_acceleration``
             (m/s², specific force), ``orientation`` used when ``use_orientation = true``
``joints``   ``sensor_msgs/msg/JointState``: ``position`` and, when filled, ``velocity``, matched
             by name to ``robot.joints``
``forces``   one ``geometry_msgs/msg/WrenchStamped`` topic per foot (order of ``robot.feet``):
             ``force.z``; ``force_unit`` / ``force_scale`` as ``contact.force``'s unit / scale
``truth``    optional ``geometry_msgs/msg/PoseStamped`` or ``nav_msgs/msg/Odometry``

Units follow ROS's REP 103 (SI, rad). Message time is the header stamp (the sensor's clock); the
joint and force streams are interpolated onto the IMU's stamps, then everything goes through the
same checks and conditioning as a CSV log (one code path: :func:`column_map.convert`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from estimator.importers import column_map, robot_file
from estimator.importers.column_map import Table
from estimator.importers.errors import MapError


def _stamp(msg, t_recv_ns: int) -> float:
  h = getattr(msg, "header", None)
  if h is not None and (h.stamp.sec or h.stamp.nanosec):
    return h.stamp.sec + 1e-9 * h.stamp.nanosec
  return 1e-9 * t_recv_ns


def read_topics(bag: str, topics: dict[str, str]) -> dict[str, list]:
  """(stamp s, message) lists per topic name; errors name the map field of a missing topic."""
  path = Path(bag)
  if not path.exists():
    raise MapError(f"--bag: {bag!r} does not exist")
  out: dict[str, list] = {t: [] for t in topics.values()}
  with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
    have = {c.topic for c in r.connections}
    for field, t in topics.items():
      if t not in have:
        raise MapError(f"{field} = {t!r}: no such topic in {bag} (topics: {sorted(have)})")
    conns = [c for c in r.connections if c.topic in out]
    for c, t_ns, raw in r.messages(connections=conns):
      msg = r.deserialize(raw, c.msgtype)
      out[c.topic].append((_stamp(msg, t_ns), msg))
  for rows in out.values():
    rows.sort(key=lambda x: x[0])
  return out


def _xyz(v) -> list[float]:
  return [v.x, v.y, v.z]


def bag_tables(m: dict, bag: str) -> tuple[Table, Table | None, dict]:
  """The bag as a log table on the IMU's stamps (and a truth table), plus the column map that reads them."""
  b = m.get("bag")
  if not isinstance(b, dict):
    raise MapError("column map: a [bag] section is required to import a bag")
  joints, feet = column_map.get(m, "robot.joints"), column_map.get(m, "robot.feet")
  forces = b.get("forces", [])
  if len(forces) != len(feet):
    raise MapError(f"bag.forces: {len(forces)} topics but robot.feet names {len(feet)} feet")
  topics = {"bag.imu": column_map.get(m, "bag.imu"), "bag.joints": column_map.get(m, "bag.joints")}
  topics.update({f"bag.forces[{i}]": t for i, t in enumerate(forces)})
  if "truth" in b:
    topics["bag.truth"] = b["truth"]
  msgs = read_topics(bag, topics)
  imu = msgs[topics["bag.imu"]]
  if len(imu) < 3:
    raise MapError(f"bag.imu = {topics['bag.imu']!r}: {len(imu)} messages; need at least 3")
  t = np.array([s for s, _ in imu])
  cols = {"t": t}
  for i, ax in enumerate("xyz"):
    cols[f"gyro_{ax}"] = np.array([_xyz(mm.angular_velocity)[i] for _, mm in imu])
    cols[f"acc_{ax}"] = np.array([_xyz(mm.linear_acceleration)[i] for _, mm in imu])
  if b.get("use_orientation", False):
    for c in "wxyz":
      cols[f"quat_{c}"] = np.array([getattr(mm.orientation, c) for _, mm in imu])
  js = msgs[topics["bag.joints"]]
  if not js:
    raise MapError(f"bag.joints = {topics['bag.joints']!r}: no messages")
  tj = np.array([s for s, _ in js])
  names = list(js[0][1].name)
  missing = [j for j in joints if j not in names]
  if missing:
    raise MapError(f"robot.joints: {missing[:3]} not in the JointState names of {topics['bag.joints']!r} ({names[:6]})")
  idx = [names.index(j) for j in joints]
  pos = np.array([np.asarray(mm.position)[idx] for _, mm in js])
  has_vel = all(len(mm.velocity) == len(names) for _, mm in js)
  for k, j in enumerate(joints):
    cols[f"q_{j}"] = np.interp(t, tj, pos[:, k])
  if has_vel:
    vel = np.array([np.asarray(mm.velocity)[idx] for _, mm in js])
    for k, j in enumerate(joints):
      cols[f"qd_{j}"] = np.interp(t, tj, vel[:, k])
  for f, topic in zip(feet, forces):
    rows = msgs[topic]
    if not rows:
      raise MapError(f"bag.forces: topic {topic!r} has no messages")
    cols[f"force_{f}"] = np.interp(t, [s for s, _ in rows], [mm.wrench.force.z for _, mm in rows])
  log = Table(list(cols), np.stack(list(cols.values()), -1), bag)
  sub = {k: v for k, v in m.items() if k not in ("bag", "log", "imu", "joints", "truth")}
  sub["log"] = {"time": {"column": "t", "unit": "s"}, "rate_hz": m.get("log", {}).get("rate_hz")}
  sub["imu"] = {
    "gyro": {"columns": [f"gyro_{a}" for a in "xyz"], "unit": "rad/s"},
    "acc": {"columns": [f"acc_{a}" for a in "xyz"], "unit": "m/s^2"},
  }
  if b.get("use_orientation", False):
    sub["imu"]["quat"] = {"columns": [f"quat_{c}" for c in "wxyz"], "order": "wxyz"}
  sub["joints"] = {"q": {"columns": [f"q_{j}" for j in joints], "unit": "rad"}}
  if has_vel:
    sub["joints"]["qd"] = {"columns": [f"qd_{j}" for j in joints], "unit": "rad/s"}
  if "differentiator" in m.get("joints", {}):
    sub["joints"]["differentiator"] = m["joints"]["differentiator"]
  sub["contact"] = {
    **m.get("contact", {}),
    "force": {"columns": [f"force_{f}" for f in feet], "unit": b.get("force_unit", "N")},
  }
  if "force_scale" in b:
    sub["contact"]["force"]["scale"] = b["force_scale"]
  truth = None
  if "truth" in b:
    rows = msgs[b["truth"]]
    if not rows:
      raise MapError(f"bag.truth = {b['truth']!r}: no messages")
    pose = lambda mm: mm.pose.pose if hasattr(mm.pose, "pose") else mm.pose  # Odometry | PoseStamped
    tt = [[s, *_xyz(pose(mm).position), *(getattr(pose(mm).orientation, c) for c in "wxyz")] for s, mm in rows]
    truth = Table(["t", "x", "y", "z", "qw", "qx", "qy", "qz"], np.asarray(tt, np.float64), f"{bag}:{b['truth']}")
    sub["truth"] = {
      "time": {"column": "t", "unit": "s"},
      "position": {"columns": ["x", "y", "z"], "unit": "m"},
      "quat": {"columns": ["qw", "qx", "qy", "qz"], "order": "wxyz"},
    }
  return log, truth, sub


def import_bag(
  map_path: str, bag: str, out: str, data_dir: str | None = None, split: int = 1, name: str | None = None
) -> str:
  """Import one bag under the map ``map_path`` into ``out`` (HDF5, atomic, validated)."""
  m = column_map.load_map(map_path)
  root = data_dir or os.path.dirname(os.path.abspath(map_path))
  rpath = column_map.get(m, "robot.file")
  rf = robot_file.read(rpath if os.path.isabs(rpath) else os.path.join(root, rpath))
  log, truth, sub = bag_tables(m, bag)
  nm = name or m.get("name") or Path(bag).stem
  tr, attrs, tattrs = column_map.convert(sub, log, rf, truth, nm)
  attrs = {**attrs, "source": "ros2 bag", "column_map": m}
  if truth is not None:
    attrs["truth_world_aligned"] = bool(m["bag"].get("truth_world_aligned", False))
  trajs, tat = column_map.split_trajectory(tr, nm, split, tattrs)
  column_map.write_validated(out, attrs, trajs, tat)
  return out
