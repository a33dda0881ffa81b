"""The legged-robot log schema (HDF5) and its atomic, streaming writer.

One file holds many trajectories of different lengths from one robot. The schema is written out
for users in ``DATASET.md``; :data:`CHANNELS` is the machine form of the same table, used by the
writer here, by the validator in :mod:`estimator.data` and by every importer (so they cannot
disagree). It lives in the bottom layer so that simulators (``mjx_envs``) and the estimator can
both write it.

Per-sample shapes name two sizes symbolically: ``"J"`` the number of joints (``len(joint_names)``)
and ``"N"`` the number of contact frames (``len(foot_names)``); :func:`shape` resolves them.

Layout::

    /                        attrs: schema, schema_version, project_version, created, source,
                                    model_xml, model_format, base_frame, joint_names, foot_names,
                                    dt_s, imu_rate_hz, joint_rate_hz, ...
    /trajectories/<name>/    attrs per trajectory
        time                 (T,)     s      IMU / truth stream
        imu/gyro, imu/acc    (T, 3)
        imu/quat             (T, 4)   optional: absent when the log has no orientation stream
        truth/base_pos       (T, 3)   optional group; inside it only base_pos is required
        truth/base_vel, truth/base_quat, truth/foot_pos
        joints/time          (Tj,)  s      joint / contact stream
        joints/q, joints/qd  (Tj, J)
        contact/flag, contact/force  (Tj, N)

Version 1 (schema ``mjx-biped-walk``) is the same layout with J = 6, N = 2, every channel but the
truth group required and no ``base_frame``/``model_format`` attributes; readers keep reading it.

Datasets are chunked and gzip-compressed; the file is written under a temporary name in the
destination folder and renamed when complete, so an interrupted write never leaves a half file at
``path``.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from importlib import metadata
from typing import Any, NamedTuple

import h5py
import numpy as np

from toolkit.io import default_mode

SCHEMA = "mjx-legged-log"
SCHEMA_VERSION = 2
LEGACY_SCHEMAS = {("mjx-biped-walk", 1)}  # (schema, version) pairs readers still accept


class Channel(NamedTuple):
  path: str
  shape: tuple[int | str, ...]  # per-sample shape; "J" joints, "N" contact frames
  stream: str  # "imu" (with /time) or "joint" (with /joints/time)
  unit: str
  frame: str
  required: bool  # False: a file may omit it (truth/* also when the whole truth group is absent)
  doc: str


CHANNELS: tuple[Channel, ...] = (
  Channel("time", (), "imu", "s", "-", True, "sample time of the IMU and ground-truth streams"),
  Channel(
    "imu/quat", (4,), "imu", "1", "world<-body", False, "IMU orientation (w, x, y, z), unit norm; absent: none logged"
  ),
  Channel("imu/gyro", (3,), "imu", "rad/s", "body", True, "angular velocity"),
  Channel(
    "imu/acc",
    (3,),
    "imu",
    "m/s^2",
    "body",
    True,
    "specific force (acceleration minus gravity; +9.81 on z standing still)",
  ),
  Channel("joints/time", (), "joint", "s", "-", True, "sample time of the joint and contact streams"),
  Channel("joints/q", ("J",), "joint", "rad", "joint", True, "joint positions, order of /attrs joint_names"),
  Channel("joints/qd", ("J",), "joint", "rad/s", "joint", True, "joint velocities"),
  Channel("contact/flag", ("N",), "joint", "1", "-", True, "foot contact, order of /attrs foot_names, 0 or 1"),
  Channel("contact/force", ("N",), "joint", "N", "-", True, "foot normal force, order of /attrs foot_names"),
  Channel("truth/base_pos", (3,), "imu", "m", "world", True, "base (IMU) origin position"),
  Channel("truth/base_vel", (3,), "imu", "m/s", "world", False, "base (IMU) origin linear velocity"),
  Channel("truth/base_quat", (4,), "imu", "1", "world<-body", False, "base orientation (w, x, y, z)"),
  Channel("truth/foot_pos", ("N", 3), "imu", "m", "world", False, "contact-frame positions"),
)
CHANNEL_BY_PATH = {c.path: c for c in CHANNELS}
TRUTH_CHANNELS = tuple(c.path for c in CHANNELS if c.path.startswith("truth/"))


def shape(channel: Channel, n_joints: int, n_feet: int) -> tuple[int, ...]:
  """Per-sample shape of ``channel`` with the symbolic sizes resolved."""
  return tuple(n_joints if s == "J" else n_feet if s == "N" else s for s in channel.shape)


def model_format(model_text: str) -> str:
  """``"urdf"`` or ``"mjcf"`` from the robot file's root element."""
  head = model_text.lstrip()[:4096]
  if "<robot" in head:
    return "urdf"
  if "<mujoco" in head:
    return "mjcf"
  raise ValueError("robot file: root element is neither <robot> (URDF) nor <mujoco> (MJCF)")


def project_version() -> str:
  try:
    return metadata.version("mjx-pendulum-biped")
  except metadata.PackageNotFoundError:
    return "unknown"


def jsonable_attr(v: Any):
  """An HDF5 attribute value: containers (other than numeric vectors) as JSON, None as "null"."""
  if isinstance(v, (dict, list, tuple)) and not (
    isinstance(v, (list, tuple)) and v and all(isinstance(x, (int, float)) for x in v)
  ):
    return json.dumps(v, sort_keys=True)
  if v is None:
    return "null"
  return v


class Writer:
  """Streams trajectories into ``path`` atomically (temp file + rename on :meth:`close`).

  ``attrs`` must name ``joint_names`` and ``foot_names`` (they size the ``J`` and ``N``
  channels) and should carry the robot file as ``model_xml``; ``model_format`` is filled in from
  its text when absent.

  >>> with Writer("data/x.h5", attrs={...}) as w:
  ...   w.create("traj_0000", attrs={...})
  ...   w.append("traj_0000", {"time": t, "imu/gyro": ..., ...})
  """

  def __init__(self, path: str, attrs: Mapping[str, Any], compression: str | None = "gzip", chunk_rows: int = 1000):
    for k in ("joint_names", "foot_names"):
      if k not in attrs:
        raise ValueError(f"dataset attrs: {k!r} is required (it sizes the per-joint / per-foot channels)")
    self.n_joints, self.n_feet = len(attrs["joint_names"]), len(attrs["foot_names"])
    attrs = dict(attrs)
    if "model_xml" in attrs and "model_format" not in attrs:
      attrs["model_format"] = model_format(attrs["model_xml"])
    self.path = os.path.abspath(path)
    d = os.path.dirname(self.path)
    os.makedirs(d, exist_ok=True)
    fd, self.tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=".h5")
    os.close(fd)
    self.f = h5py.File(self.tmp, "w")
    self.compression, self.chunk_rows = compression, chunk_rows
    base = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "project_version": project_version()}
    for k, v in {**base, **attrs}.items():
      self.f.attrs[k] = jsonable_attr(v)
    self.root = self.f.create_group("trajectories")
    self._closed = False

  def create(self, name: str, attrs: Mapping[str, Any] | None = None, omit: tuple[str, ...] = ()) -> None:
    """A trajectory group with every channel, less the optional ones in ``omit`` (paths, or
    ``"truth"`` for the whole ground-truth group)."""
    for o in omit:
      if o != "truth" and (o not in CHANNEL_BY_PATH or CHANNEL_BY_PATH[o].required):
        raise ValueError(f"dataset: channel {o!r} cannot be omitted (not an optional channel)")
    g = self.root.create_group(name)
    for k, v in (attrs or {}).items():
      g.attrs[k] = jsonable_attr(v)
    for c in CHANNELS:
      if c.path in omit or ("truth" in omit and c.path.startswith("truth/")):
        continue
      s = shape(c, self.n_joints, self.n_feet)
      g.create_dataset(
        c.path,
        shape=(0, *s),
        maxshape=(None, *s),
        dtype="f8" if c.path.endswith("time") else "f4",
        chunks=(self.chunk_rows, *s),
        compression=self.compression,
        shuffle=self.compression is not None,
      )

  def append(self, name: str, rows: Mapping[str, np.ndarray]) -> None:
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
      if c.path in g:
        g[c.path].resize(n_imu if c.stream == "imu" else n_joint, axis=0)

  def set_attrs(self, name: str | None, attrs: Mapping[str, Any]) -> None:
    obj = self.f if name is None else self.root[name]
    for k, v in attrs.items():
      obj.attrs[k] = jsonable_attr(v)

  def close(self) -> str:
    if not self._closed:
      self.f.close()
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


def write(
  path: str, attrs: Mapping[str, Any], trajectories: Mapping[str, Mapping[str, np.ndarray]], traj_attrs=None
) -> str:
  """Write whole trajectories (channel path -> array) in one go; optional channels a trajectory
  lacks are omitted. Atomic like :class:`Writer`."""
  with Writer(path, attrs) as w:
    for name, tr in trajectories.items():
      omit = tuple(c.path for c in CHANNELS if not c.required and c.path not in tr)
      if "truth/base_pos" not in tr:
        omit += ("truth",)
      w.create(name, (traj_attrs or {}).get(name), omit=omit)
      w.append(name, {k: v for k, v in tr.items() if k in CHANNEL_BY_PATH})
  return path
