"""The biped dataset schema (HDF5) and its atomic, streaming writer.

One file holds many trajectories of different lengths. The schema is
written out for users in ``DATASET.md``; :data:`CHANNELS` is the machine
form of the same table, used by the writer here and by the validator in
:mod:`estimator.data` (so they cannot disagree).

Layout::

    /                        attrs: schema, schema_version, project_version, created,
                                    model_hash, model_xml, dt_s, joint_rate_hz,
                                    controller, controller_config, noise, seed, ...
    /trajectories/<name>/    attrs: command, friction, push_*, fell, fall_time_s, ...
        time                 (T,)   s      IMU / truth stream
        imu/quat, imu/gyro, imu/acc, truth/*            (T, ...)
        joints/time          (Tj,)  s      joint / contact stream
        joints/q, joints/qd, contact/flag, contact/force (Tj, ...)

Datasets are chunked and gzip-compressed; the file is written under a
temporary name in the destination folder and renamed when complete, so an
interrupted recording never leaves a half file at ``path``.
"""

from __future__ import annotations

import json
import os
import tempfile
from typing import Any, NamedTuple

import numpy as np

SCHEMA = "mjx-biped-walk"
SCHEMA_VERSION = 1


class Channel(NamedTuple):
  path: str
  shape: tuple[int, ...]  # per-sample shape
  stream: str  # "imu" (with /time) or "joint" (with /joints/time)
  unit: str
  frame: str
  doc: str


CHANNELS: tuple[Channel, ...] = (
  Channel("time", (), "imu", "s", "-", "sample time of the IMU and ground-truth streams"),
  Channel("imu/quat", (4,), "imu", "1", "world<-body", "IMU orientation (w, x, y, z), unit norm"),
  Channel("imu/gyro", (3,), "imu", "rad/s", "body", "angular velocity"),
  Channel(
    "imu/acc", (3,), "imu", "m/s^2", "body", "specific force (acceleration minus gravity; +9.81 on z standing still)"
  ),
  Channel("joints/time", (), "joint", "s", "-", "sample time of the joint and contact streams"),
  Channel("joints/q", (6,), "joint", "rad", "joint", "joint positions, order of /attrs joint_names"),
  Channel("joints/qd", (6,), "joint", "rad/s", "joint", "joint velocities"),
  Channel("contact/flag", (2,), "joint", "1", "-", "foot contact (left, right), 0 or 1"),
  Channel("contact/force", (2,), "joint", "N", "-", "foot normal force (left, right)"),
  Channel("truth/base_pos", (3,), "imu", "m", "world", "base (IMU) origin position"),
  Channel("truth/base_vel", (3,), "imu", "m/s", "world", "base (IMU) origin linear velocity"),
  Channel("truth/base_quat", (4,), "imu", "1", "world<-body", "base orientation (w, x, y, z)"),
  Channel("truth/foot_pos", (2, 3), "imu", "m", "world", "foot sphere centres (left, right)"),
)
CHANNEL_BY_PATH = {c.path: c for c in CHANNELS}
TRUTH_CHANNELS = tuple(c.path for c in CHANNELS if c.path.startswith("truth/"))


def project_version() -> str:
  try:
    from importlib import metadata

    return metadata.version("mjx-pendulum-biped")
  except Exception:
    return "unknown"


def _jsonable_attr(v: Any):
  if isinstance(v, (dict, list, tuple)) and not (
    isinstance(v, (list, tuple)) and v and all(isinstance(x, (int, float)) for x in v)
  ):
    return json.dumps(v, sort_keys=True)
  if v is None:
    return "null"
  return v


class Writer:
  """Streams trajectories into ``path`` atomically (temp file + rename on :meth:`close`).

  >>> with Writer("data/x.h5", attrs={...}) as w:
  ...   w.create("traj_0000", attrs={...})
  ...   w.append("traj_0000", {"time": t, "imu/quat": ..., ...})
  """

  def __init__(self, path: str, attrs: dict[str, Any], compression: str | None = "gzip", chunk_rows: int = 1000):
    import h5py

    self.path = os.path.abspath(path)
    d = os.path.dirname(self.path)
    os.makedirs(d, exist_ok=True)
    fd, self.tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=".h5")
    os.close(fd)
    self.f = h5py.File(self.tmp, "w")
    self.compression, self.chunk_rows = compression, chunk_rows
    base = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "project_version": project_version()}
    for k, v in {**base, **attrs}.items():
      self.f.attrs[k] = _jsonable_attr(v)
    self.root = self.f.create_group("trajectories")
    self._closed = False

  def create(self, name: str, attrs: dict[str, Any] | None = None) -> None:
    g = self.root.create_group(name)
    for k, v in (attrs or {}).items():
      g.attrs[k] = _jsonable_attr(v)
    for c in CHANNELS:
      g.create_dataset(
        c.path,
        shape=(0,) + c.shape,
        maxshape=(None,) + c.shape,
        dtype="f8" if c.path.endswith("time") else "f4",
        chunks=(self.chunk_rows,) + c.shape,
        compression=self.compression,
        shuffle=self.compression is not None,
      )

  def append(self, name: str, rows: dict[str, np.ndarray]) -> None:
    g = self.root[name]
    for path, a in rows.items():
      ds = g[path]
      a = np.asarray(a)
      n = ds.shape[0]
      ds.resize(n + a.shape[0], axis=0)
      ds[n:] = a

  def truncate(self, name: str, n_imu: int, n_joint: int) -> None:
    g = self.root[name]
    for c in CHANNELS:
      g[c.path].resize(n_imu if c.stream == "imu" else n_joint, axis=0)

  def set_attrs(self, name: str | None, attrs: dict[str, Any]) -> None:
    obj = self.f if name is None else self.root[name]
    for k, v in attrs.items():
      obj.attrs[k] = _jsonable_attr(v)

  def close(self) -> str:
    if not self._closed:
      self.f.close()
      from toolkit.io import default_mode

      os.chmod(self.tmp, default_mode())
      os.replace(self.tmp, self.path)
      self._closed = True
    return self.path

  def abort(self) -> None:
    if not self._closed:
      try:
        self.f.close()
      finally:
        if os.path.exists(self.tmp):
          os.remove(self.tmp)
        self._closed = True

  def __enter__(self):
    return self

  def __exit__(self, exc_type, exc, tb):
    if exc_type is None:
      self.close()
    else:
      self.abort()
    return False
