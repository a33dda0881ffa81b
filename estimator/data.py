"""Load biped datasets into a padded batch with a validity mask, validating as it goes.

    batch = estimator.data.load("data/biped_walk.h5")
    batch.acc.shape        # (B, T, 3); batch.mask (B, T) marks the valid steps

The schema is :data:`mjx_envs.biped.dataset.CHANNELS` (written out in
DATASET.md). Every check raises :class:`DatasetError` naming the file, the
trajectory and the field, and what was expected: missing channel, wrong
shape, NaN/Inf, time not increasing, streams of different lengths,
quaternion not unit, truncated/unreadable file, unknown schema version.

A joint/contact stream slower than the IMU is put on the IMU's time grid by
zero-order hold (the last sample at or before each IMU time);
``joint_fresh`` marks the steps at which a new joint sample arrived.

Real robot logs: :func:`import_csv` converts one CSV file per trajectory
(columns in :data:`CSV_COLUMNS`) into the same HDF5 schema, so they load
and validate exactly like simulated data::

    python -m estimator.data import-csv logs/*.csv --out data/robot.h5
    python -m estimator.data check data/robot.h5
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterator, Sequence
from typing import Any, NamedTuple

import numpy as np

from mjx_envs.biped import dataset as schema

QUAT_TOL = 1e-3  # |‖q‖ − 1| allowed (float32 storage plus a logger's rounding)


class DatasetError(ValueError):
  """A dataset that does not match the schema; the message names trajectory and field."""


class Batch(NamedTuple):
  """Padded arrays ``(B, T, ...)``; steps with ``mask`` False are padding."""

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
  import h5py

  if not os.path.exists(path):
    raise FileNotFoundError(f"{path}: no such dataset file")
  try:
    return h5py.File(path, "r")
  except OSError as e:
    raise DatasetError(f"{path}: not a readable HDF5 file (truncated or corrupt?): {e}") from None


def _check_header(path: str, f) -> dict[str, Any]:
  meta = {k: _attr(v) for k, v in f.attrs.items()}
  if meta.get("schema") != schema.SCHEMA:
    raise DatasetError(f"{path}: attribute schema={meta.get('schema')!r}, expected {schema.SCHEMA!r}")
  ver = meta.get("schema_version")
  if ver != schema.SCHEMA_VERSION:
    raise DatasetError(f"{path}: schema_version={ver!r} is unknown; this reader knows version {schema.SCHEMA_VERSION}")
  if "trajectories" not in f:
    raise DatasetError(f"{path}: no /trajectories group")
  return meta


def _read_traj(path: str, name: str, g) -> dict[str, np.ndarray]:
  """Read and validate one trajectory group; returns arrays by channel path."""
  where = f"{path}: trajectory {name!r}"
  has_truth = "truth" in g
  out = {}
  for c in schema.CHANNELS:
    if c.path.startswith("truth/") and not has_truth:
      continue
    if c.path not in g:
      raise DatasetError(
        f"{where}: missing channel {c.path!r} ({c.doc}, shape (T, {', '.join(map(str, c.shape))}) in {c.unit})".replace(
          "(T, )", "(T,)"
        )
      )
    try:
      a = np.asarray(g[c.path][()], dtype=np.float64)
    except OSError as e:
      raise DatasetError(f"{where}: channel {c.path!r} unreadable (truncated file?): {e}") from None
    if a.ndim != 1 + len(c.shape) or a.shape[1:] != c.shape:
      raise DatasetError(
        f"{where}: channel {c.path!r} has shape {a.shape}, expected "
        f"(T,{''.join(f' {s},' for s in c.shape)[:-1] if c.shape else ''})"
      )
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
      trajs.append(_read_traj(path, n, g))
      attrs.append({k: _attr(v) for k, v in g.attrs.items()})
  has_truth = all("truth/base_pos" in tr for tr in trajs)
  meta = {**meta, "has_truth": has_truth, "path": path}
  return _pad(trajs, list(names), meta, attrs, dtype, max_steps)


def _pad(trajs, names, meta, attrs, dtype, max_steps) -> Batch:
  lengths = np.array([tr["time"].shape[0] for tr in trajs])
  if max_steps is not None:
    lengths = np.minimum(lengths, max_steps)
  B, T = len(trajs), int(lengths.max())
  arr = {k: np.zeros((B, T) + schema.CHANNEL_BY_PATH[p].shape, dtype) for k, p in _FIELD.items()}
  arr["imu_quat"][..., 0] = 1.0
  arr["true_quat"][..., 0] = 1.0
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
      if p not in tr:
        arr[k][b] = np.nan if p.startswith("truth/") else 0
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


# ---- CSV import ----------------------------------------------------------------------
def _csv_columns() -> list[str]:
  from mjx_envs.biped import model as bm

  cols = ["t", "qw", "qx", "qy", "qz", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z"]
  cols += [f"q_{j}" for j in bm.JOINTS] + [f"qd_{j}" for j in bm.JOINTS]
  cols += ["contact_L", "contact_R", "force_L", "force_R"]
  return cols


CSV_COLUMNS = _csv_columns()
CSV_TRUTH_COLUMNS = [
  "px",
  "py",
  "pz",
  "vx",
  "vy",
  "vz",
  "true_qw",
  "true_qx",
  "true_qy",
  "true_qz",
  "foot_L_x",
  "foot_L_y",
  "foot_L_z",
  "foot_R_x",
  "foot_R_y",
  "foot_R_z",
]


def read_csv(path: str) -> dict[str, np.ndarray]:
  """One trajectory from a CSV file with a header row naming :data:`CSV_COLUMNS`.

  Optional ground-truth columns (:data:`CSV_TRUTH_COLUMNS`) are used when all
  are present. Units: s, rad/s, m/s² (specific force, body frame), rad, N, m.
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
  from mjx_envs.biped import model as bm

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
  """Convert CSV trajectories to one HDF5 file in the schema; validates it after writing."""
  import h5py

  if not paths:
    raise DatasetError("import_csv: no CSV files given")
  trajs = [(os.path.splitext(os.path.basename(p))[0], read_csv(p)) for p in paths]
  base = {
    "source": "csv",
    "created": __import__("time").strftime("%Y-%m-%dT%H:%M:%S"),
    "dt_s": float(np.median(np.diff(trajs[0][1]["time"]))) if len(trajs[0][1]["time"]) > 1 else 0.0,
    **(attrs or {}),
  }
  with schema.Writer(out, base) as w:
    for name, tr in trajs:
      w.create(name, {"source_file": name})
      if "truth/base_pos" not in tr:
        del w.root[name]["truth"]
      w.append(name, tr)
  with h5py.File(out, "r"):
    pass
  load(out)  # validate what was written (raises DatasetError naming the CSV's trajectory)
  return out


def main(argv: Sequence[str] | None = None) -> int:
  import argparse

  p = argparse.ArgumentParser(prog="python -m estimator.data", description=__doc__.split("\n\n")[0])
  sub = p.add_subparsers(dest="cmd", required=True)
  c = sub.add_parser("check", help="validate a dataset and print a summary")
  c.add_argument("path")
  i = sub.add_parser("import-csv", help="convert CSV trajectories (one per file) to HDF5")
  i.add_argument("csv", nargs="+")
  i.add_argument("--out", required=True)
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
  dur = (b.lengths - 1) * float(b.meta.get("dt_s", np.nan))
  print(
    f"{path}: {len(b.names)} trajectories, {int(b.lengths.sum()):,} steps, "
    f"{dur.min():.2f}–{dur.max():.2f} s each, truth: {'yes' if b.has_truth else 'no'}, "
    f"schema v{b.meta['schema_version']}"
  )
  return 0


if __name__ == "__main__":
  sys.exit(main())
