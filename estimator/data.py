"""Load legged-robot datasets into a padded batch with a validity mask, validating as it goes.

    batch = estimator.data.load("data/robot.h5")
    batch.acc.shape        # (B, T, 3); batch.mask (B, T) marks the valid steps
    batch.q.shape          # (B, T, J) joints; batch.contact (B, T, N) feet
    batch.meta["foot_names"], batch.meta["base_frame"], batch.meta["model_xml"]

The schema is :data:`toolkit.dataset.CHANNELS` (written out in DATASET.md). Every check raises
:class:`DatasetError` naming the file, the trajectory and the field, and what was expected:
missing channel, wrong shape, NaN/Inf, time not increasing, streams of different lengths,
quaternion not unit, truncated/unreadable file, unknown schema version, robot attributes missing.

Version-1 files (``mjx-biped-walk``: our biped, no ``base_frame`` attribute) are read as the
biped: base frame ``imu``, contact frames ``foot_L``/``foot_R`` (the file's ``left``/``right``
labels are kept as ``meta["foot_labels"]``).

A joint/contact stream slower than the IMU is put on the IMU's time grid by zero-order hold (the
last sample at or before each IMU time); ``joint_fresh`` marks the steps at which a new joint
sample arrived. A file without an orientation stream gives ``imu_quat`` NaN and
``meta["has_orientation"]`` False; absent truth channels are NaN.

Real robot logs: :mod:`estimator.importers` converts CSV logs through a column map and ROS 2
bags into this schema. The biped's fixed CSV layout (columns in :data:`CSV_COLUMNS`) is read by
:func:`import_csv`::

    python -m estimator.data import-csv logs/*.csv --out data/robot.h5
    python -m estimator.data check data/robot.h5
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Iterator, Sequence
from typing import Any, NamedTuple

import h5py
import numpy as np

from mjx_envs.biped import model as bm
from toolkit import dataset as schema

QUAT_TOL = 1e-3  # |‖q‖ − 1| allowed (float32 storage plus a logger's rounding)
BIPED_BASE_FRAME = "imu"  # the biped MJCF's IMU site (= base origin)


class DatasetError(ValueError):
  """A dataset that does not match the schema; the message names trajectory and field."""


class Batch(NamedTuple):
  """Padded arrays ``(B, T, ...)``; steps with ``mask`` False are padding.

  ``q``/``qd`` (B, T, J) rad, rad/s; ``contact``/``contact_force`` (B, T, N) 0/1, N;
  ``true_foot_pos`` (B, T, N, 3) m world; ``imu_quat``/``true_quat`` (B, T, 4) wxyz world<-body;
  ``gyro`` rad/s and ``acc`` m/s² (specific force) body frame; ``t`` (B, T) s.
  ``meta`` holds the file attributes plus ``foot_names`` (contact frames in the robot file),
  ``joint_names``, ``base_frame``, ``model_xml``, ``model_format`` ("mjcf" | "urdf"),
  ``has_truth``, ``has_orientation``, ``truth_channels``.
  """

  t: np.ndarray
  mask: np.ndarray
  imu_quat: np.ndarray
  gyro: np.ndarray
  acc: np.ndarray
  q: np.ndarray
  qd: np.ndarray
  joint_fresh: np.ndarray
  contact: np.ndarray
  contact_force: np.ndarray
  true_pos: np.ndarray
  true_vel: np.ndarray
  true_quat: np.ndarray
  true_foot_pos: np.ndarray
  lengths: np.ndarray
  names: list[str]
  meta: dict[str, Any]
  traj_attrs: list[dict[str, Any]]

  @property
  def has_truth(self) -> bool:
    return bool(self.meta.get("has_truth", True))

  @property
  def n_feet(self) -> int:
    return int(self.contact.shape[-1])


_FIELD = {  # Batch field <- schema channel
  "imu_quat": "imu/quat",
  "gyro": "imu/gyro",
  "acc": "imu/acc",
  "q": "joints/q",
  "qd": "joints/qd",
  "contact": "contact/flag",
  "contact_force": "contact/force",
  "true_pos": "truth/base_pos",
  "true_vel": "truth/base_vel",
  "true_quat": "truth/base_quat",
  "true_foot_pos": "truth/foot_pos",
}


def _attr(v):
  if isinstance(v, bytes):
    v = v.decode()
  if isinstance(v, str) and (v[:1] in "[{" or v == "null"):
    try:
      return json.loads(v)
    except ValueError:
      return v
  if isinstance(v, np.generic):
    return v.item()
  if isinstance(v, np.ndarray):
    return v.tolist()
  return v


def _open(path: str):
  if not os.path.exists(path):
    raise FileNotFoundError(f"{path}: no such dataset file")
  try:
    return h5py.File(path, "r")
  except OSError as e:
    raise DatasetError(f"{path}: not a readable HDF5 file (truncated or corrupt?): {e}") from None


def _check_header(path: str, f) -> dict[str, Any]:
  meta = {k: _attr(v) for k, v in f.attrs.items()}
  name, ver = meta.get("schema"), meta.get("schema_version")
  known = {schema.SCHEMA} | {s for s, _ in schema.LEGACY_SCHEMAS}
  if name not in known:
    raise DatasetError(f"{path}: attribute schema={name!r}, expected {schema.SCHEMA!r}")
  if not (name == schema.SCHEMA and ver == schema.SCHEMA_VERSION) and (name, ver) not in schema.LEGACY_SCHEMAS:
    raise DatasetError(
      f"{path}: schema_version={ver!r} is unknown; this reader knows version {schema.SCHEMA_VERSION}"
      f" (and {', '.join(f'{s} v{v}' for s, v in sorted(schema.LEGACY_SCHEMAS))})"
    )
  if "trajectories" not in f:
    raise DatasetError(f"{path}: no /trajectories group")
  return _robot_meta(path, meta)


def _robot_meta(path: str, meta: dict[str, Any]) -> dict[str, Any]:
  """Normalise the robot attributes: the biped's defaults for files that predate them."""
  legacy = (meta.get("schema"), meta.get("schema_version")) in schema.LEGACY_SCHEMAS
  if "base_frame" not in meta:
    if not (legacy or meta.get("model_hash") == bm.model_hash()):
      raise DatasetError(
        f"{path}: attribute 'base_frame' missing (the robot file's frame of the IMU/base, e.g. 'trunk')"
      )
    meta = {
      **meta,
      "base_frame": BIPED_BASE_FRAME,
      "foot_labels": meta.get("foot_names", ["left", "right"]),
      "foot_names": list(bm.FEET),
      "joint_names": meta.get("joint_names", list(bm.JOINTS)),
      "model_format": "mjcf",
    }
    if "model_xml" not in meta:
      with open(bm.ASSET) as fh:
        meta["model_xml"] = fh.read()
  for k in ("joint_names", "foot_names", "model_xml"):
    if k not in meta:
      raise DatasetError(f"{path}: attribute {k!r} missing (schema v{schema.SCHEMA_VERSION} embeds the robot)")
  if "model_format" not in meta:
    meta["model_format"] = schema.model_format(meta["model_xml"])
  return meta


def _sizes(meta) -> tuple[int, int]:
  return len(meta["joint_names"]), len(meta["foot_names"])


def _shape_text(s: tuple[int, ...]) -> str:
  return "(T," + "".join(f" {d}," for d in s)[:-1] + ")" if s else "(T,)"


def _read_traj(path: str, name: str, g, meta: dict[str, Any]) -> dict[str, np.ndarray]:
  """Read and validate one trajectory group; returns arrays by channel path."""
  where = f"{path}: trajectory {name!r}"
  legacy = (meta.get("schema"), meta.get("schema_version")) in schema.LEGACY_SCHEMAS
  nj, nf = _sizes(meta)
  has_truth = "truth" in g
  out = {}
  for c in schema.CHANNELS:
    if c.path.startswith("truth/") and not has_truth:
      continue
    s = schema.shape(c, nj, nf)
    if c.path not in g:
      if c.required or (legacy and not c.path.startswith("truth/")):
        raise DatasetError(f"{where}: missing channel {c.path!r} ({c.doc}, shape {_shape_text(s)} in {c.unit})")
      continue
    try:
      a = np.asarray(g[c.path][()], dtype=np.float64)
    except OSError as e:
      raise DatasetError(f"{where}: channel {c.path!r} unreadable (truncated file?): {e}") from None
    if a.ndim != 1 + len(s) or a.shape[1:] != s:
      raise DatasetError(f"{where}: channel {c.path!r} has shape {a.shape}, expected {_shape_text(s)}")
    if not np.all(np.isfinite(a)):
      bad = np.argwhere(~np.isfinite(a.reshape(a.shape[0], -1)))[0][0]
      raise DatasetError(f"{where}: channel {c.path!r} has NaN/Inf (first at sample {bad})")
    out[c.path] = a
  for tkey, stream in (("time", "imu"), ("joints/time", "joint")):
    t = out[tkey]
    if t.shape[0] < 1:
      raise DatasetError(f"{where}: channel {tkey!r} is empty")
    d = np.diff(t)
    if np.any(d <= 0):
      i = int(np.argmax(d <= 0))
      raise DatasetError(
        f"{where}: channel {tkey!r} not strictly increasing (sample {i + 1}: {t[i + 1]!r} after {t[i]!r})"
      )
    n = t.shape[0]
    for c in schema.CHANNELS:
      if c.stream == stream and c.path in out and out[c.path].shape[0] != n:
        raise DatasetError(
          f"{where}: channel {c.path!r} has {out[c.path].shape[0]} samples but "
          f"{tkey!r} has {n}; streams of one rate must have equal lengths"
        )
  for qk in ("imu/quat", "truth/base_quat"):
    if qk in out:
      err = np.abs(np.linalg.norm(out[qk], axis=-1) - 1.0)
      if np.any(err > QUAT_TOL):
        i = int(np.argmax(err > QUAT_TOL))
        raise DatasetError(
          f"{where}: channel {qk!r} is not a unit quaternion at sample {i} "
          f"(norm {np.linalg.norm(out[qk][i]):.6f}; expected 1 ± {QUAT_TOL})"
        )
  if out["joints/time"][0] > out["time"][0] + 1e-9:
    raise DatasetError(
      f"{where}: joints/time starts at {out['joints/time'][0]} after the IMU "
      f"stream's {out['time'][0]}; the joint stream must start no later"
    )
  return out


def trajectory_names(path: str) -> list[str]:
  with _open(path) as f:
    _check_header(path, f)
    return sorted(f["trajectories"].keys())


def load(path: str, names: Sequence[str] | None = None, dtype=np.float32, max_steps: int | None = None) -> Batch:
  """All (or the named) trajectories of ``path`` as one padded, validated :class:`Batch`."""
  with _open(path) as f:
    meta = _check_header(path, f)
    root = f["trajectories"]
    all_names = sorted(root.keys())
    if names is None:
      names = all_names
    else:
      unknown = [n for n in names if n not in root]
      if unknown:
        raise DatasetError(f"{path}: no trajectory named {unknown[0]!r} (have {len(all_names)}, e.g. {all_names[:3]})")
    if not names:
      raise DatasetError(f"{path}: no trajectories")
    trajs, attrs = [], []
    for n in names:
      try:
        g = root[n]
      except (KeyError, OSError) as e:
        raise DatasetError(f"{path}: trajectory {n!r} unreadable (truncated file?): {e}") from None
      trajs.append(_read_traj(path, n, g, meta))
      attrs.append({k: _attr(v) for k, v in g.attrs.items()})
  truth = [c for c in schema.TRUTH_CHANNELS if all(c in tr for tr in trajs)]
  meta = {
    **meta,
    "has_truth": "truth/base_pos" in truth,
    "truth_channels": truth,
    "has_orientation": all("imu/quat" in tr for tr in trajs),
    "path": path,
  }
  return _pad(trajs, list(names), meta, attrs, dtype, max_steps)


def _pad(trajs, names, meta, attrs, dtype, max_steps) -> Batch:
  nj, nf = _sizes(meta)
  lengths = np.array([tr["time"].shape[0] for tr in trajs])
  if max_steps is not None:
    lengths = np.minimum(lengths, max_steps)
  B, T = len(trajs), int(lengths.max())
  arr = {k: np.zeros((B, T, *schema.shape(schema.CHANNEL_BY_PATH[p], nj, nf)), dtype) for k, p in _FIELD.items()}
  t = np.zeros((B, T), np.float64)
  mask = np.zeros((B, T), bool)
  fresh = np.zeros((B, T), bool)
  for b, tr in enumerate(trajs):
    n = lengths[b]
    t[b, :n] = tr["time"][:n]
    # pad time past the end so it stays increasing (dt of the last step)
    step = tr["time"][1] - tr["time"][0] if tr["time"].shape[0] > 1 else float(meta.get("dt_s", 1e-3))
    t[b, n:] = tr["time"][n - 1] + step * np.arange(1, T - n + 1)
    mask[b, :n] = True
    # zero-order hold of the joint stream onto the IMU times
    idx = np.searchsorted(tr["joints/time"], tr["time"][:n] + 1e-9, side="right") - 1
    idx = np.clip(idx, 0, tr["joints/time"].shape[0] - 1)
    fresh[b, :n] = np.concatenate([[True], idx[1:] != idx[:-1]])
    for k, p in _FIELD.items():
      if p not in tr:  # optional channel absent: NaN, so that any use of it shows
        arr[k][b] = np.nan
        continue
      src = tr[p][idx] if schema.CHANNEL_BY_PATH[p].stream == "joint" else tr[p][:n]
      arr[k][b, :n] = src
      if n < T:
        arr[k][b, n:] = src[-1]  # hold the last value in the padding
  return Batch(t=t, mask=mask, joint_fresh=fresh, lengths=lengths, names=names, meta=meta, traj_attrs=attrs, **arr)


def iter_chunks(path: str, chunk_trajectories: int = 64, **kw) -> Iterator[Batch]:
  """Batches of at most ``chunk_trajectories`` trajectories, for files larger than memory."""
  names = trajectory_names(path)
  for i in range(0, len(names), chunk_trajectories):
    yield load(path, names[i : i + chunk_trajectories], **kw)


def biped_attrs() -> dict[str, Any]:
  """File attributes that describe our biped (robot file embedded)."""
  with open(bm.ASSET) as fh:
    xml = fh.read()
  return {
    "model_xml": xml,
    "model_format": "mjcf",
    "model_hash": bm.model_hash(),
    "base_frame": BIPED_BASE_FRAME,
    "joint_names": list(bm.JOINTS),
    "foot_names": list(bm.FEET),
  }


# ---- the biped's fixed CSV layout --------------------------------------------------------
CSV_COLUMNS = [
  *("t", "qw", "qx", "qy", "qz", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z"),
  *(f"q_{j}" for j in bm.JOINTS),
  *(f"qd_{j}" for j in bm.JOINTS),
  *("contact_L", "contact_R", "force_L", "force_R"),
]
CSV_TRUTH_COLUMNS = [
  *("px", "py", "pz", "vx", "vy", "vz", "true_qw", "true_qx", "true_qy", "true_qz"),
  *("foot_L_x", "foot_L_y", "foot_L_z", "foot_R_x", "foot_R_y", "foot_R_z"),
]


def read_csv(path: str) -> dict[str, np.ndarray]:
  """One biped trajectory from a CSV file with a header row naming :data:`CSV_COLUMNS`.

  Optional ground-truth columns (:data:`CSV_TRUTH_COLUMNS`) are used when all
  are present. Units: s, rad/s, m/s² (specific force, body frame), rad, N, m.
  Other robots' logs go through a column map (:mod:`estimator.importers`).
  """
  with open(path) as fh:
    header = fh.readline().strip().split(",")
  header = [h.strip() for h in header]
  missing = [c for c in CSV_COLUMNS if c not in header]
  if missing:
    raise DatasetError(f"{path}: missing CSV column(s) {missing}; expected the header to name {', '.join(CSV_COLUMNS)}")
  try:
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
  except ValueError as e:
    raise DatasetError(f"{path}: unreadable CSV values: {e}") from None
  if data.shape[1] != len(header):
    raise DatasetError(f"{path}: rows have {data.shape[1]} values but the header names {len(header)}")
  col = {h: data[:, i] for i, h in enumerate(header)}
  st = lambda names: np.stack([col[n] for n in names], axis=-1)
  out = {
    "time": col["t"],
    "imu/quat": st(["qw", "qx", "qy", "qz"]),
    "imu/gyro": st(["gyro_x", "gyro_y", "gyro_z"]),
    "imu/acc": st(["acc_x", "acc_y", "acc_z"]),
    "joints/time": col["t"],
    "joints/q": st([f"q_{j}" for j in bm.JOINTS]),
    "joints/qd": st([f"qd_{j}" for j in bm.JOINTS]),
    "contact/flag": st(["contact_L", "contact_R"]),
    "contact/force": st(["force_L", "force_R"]),
  }
  if all(c in col for c in CSV_TRUTH_COLUMNS):
    out["truth/base_pos"] = st(["px", "py", "pz"])
    out["truth/base_vel"] = st(["vx", "vy", "vz"])
    out["truth/base_quat"] = st(["true_qw", "true_qx", "true_qy", "true_qz"])
    out["truth/foot_pos"] = st(CSV_TRUTH_COLUMNS[10:]).reshape(-1, 2, 3)
  return out


def import_csv(paths: Sequence[str], out: str, attrs: dict[str, Any] | None = None) -> str:
  """Convert biped CSV trajectories to one HDF5 file in the schema; validates it after writing."""
  if not paths:
    raise DatasetError("import_csv: no CSV files given")
  trajs = {os.path.splitext(os.path.basename(p))[0]: read_csv(p) for p in paths}
  first = next(iter(trajs.values()))["time"]
  base = {
    **biped_attrs(),
    "source": "csv",
    "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
    "dt_s": float(np.median(np.diff(first))) if len(first) > 1 else 0.0,
    **(attrs or {}),
  }
  schema.write(out, base, trajs, {n: {"source_file": n} for n in trajs})
  try:
    load(out)  # validate what was written (raises DatasetError naming the CSV's trajectory)
  except DatasetError:
    os.remove(out)
    raise
  return out


def summary(path: str, b: Batch) -> str:
  dur = (b.lengths - 1) * float(b.meta.get("dt_s", np.nan))
  return (
    f"{path}: {len(b.names)} trajectories, {int(b.lengths.sum()):,} steps, "
    f"{dur.min():.2f}–{dur.max():.2f} s each, {len(b.meta['joint_names'])} joints, {b.n_feet} feet "
    f"({', '.join(b.meta['foot_names'])}), base frame {b.meta['base_frame']!r}, {b.meta['model_format']} "
    f"robot file, truth: {'yes' if b.has_truth else 'no'}, orientation stream: "
    f"{'yes' if b.meta['has_orientation'] else 'no'}, schema {b.meta['schema']} v{b.meta['schema_version']}"
  )


def main(argv: Sequence[str] | None = None) -> int:
  p = argparse.ArgumentParser(prog="python -m estimator.data", description=__doc__.split("\n\n")[0])
  sub = p.add_subparsers(dest="cmd", required=True)
  c = sub.add_parser("check", help="validate a dataset and print a summary")
  c.add_argument("path", help="HDF5 dataset")
  i = sub.add_parser("import-csv", help="convert biped CSV trajectories (one per file) to HDF5")
  i.add_argument("csv", nargs="+", help="CSV files with the columns of estimator.data.CSV_COLUMNS")
  i.add_argument("--out", required=True, help="HDF5 file to write (atomically)")
  a = p.parse_args(argv)
  try:
    if a.cmd == "import-csv":
      import_csv(a.csv, a.out)
      path = a.out
    else:
      path = a.path
    b = load(path)
  except (DatasetError, FileNotFoundError) as e:
    print(f"python -m estimator.data: error: {e}", file=sys.stderr)
    return 2
  print(summary(path, b))
  return 0


if __name__ == "__main__":
  sys.exit(main())
