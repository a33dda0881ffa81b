"""A real robot's log into the dataset schema, driven by a small column map (TOML or JSON).

    python -m estimator.importers csv examples/go1_columns.toml --data-dir ../shared/realdata/go1 \
        --out data/go1.h5

The map names each channel's columns, its unit, frame and sign, the joint order and the robot
file; ``examples/go1_columns.toml`` is a complete, commented one. Sections:

``name``                 trajectory name (default: the log file's stem)
``[log]``                ``file``; ``time = {column, unit}``; ``rate_hz`` of the output grid
                         (default: the log's median rate)
``[robot]``              ``file`` (URDF or MJCF), ``base_frame`` (the IMU's frame), ``feet``
                         (contact frames, in the order of the force columns), ``joints``
                         (robot-file joint names, in the order of the joint columns)
``[imu.gyro]``, ``[imu.acc]``, optional ``[imu.quat]``   ``columns``, ``unit``, ``frame``
                         (``"base"``: the base frame's axes), ``sign`` (per axis)
``[joints.q]``, optional ``[joints.qd]``   ``columns``, ``unit``, ``sign``, ``offset``
``[joints.differentiator]``  when there is no qd: ``method`` (savgol | central), ``window_s``, ``order``
``[contact.force]``      ``columns``, ``unit`` (N | count), ``scale`` (N per count, or ``"weight"``:
                         the mean summed force equals the robot's weight from the robot file)
``[contact]``            ``bias`` (``"auto"`` or numbers), ``on``/``off`` Schmitt thresholds in
                         the log's force unit after bias removal
``[truth]`` (optional)   ``file``, ``position = {columns, unit}``, ``quat = {columns, order}``,
                         and its time: ``time = {column, unit}``, or ``rate_hz`` + ``offset_s``,
                         or ``align = "gyro"`` (:mod:`estimator.importers.truth_align`)

A column is a header name or a 0-based index (for headers that repeat names). Paths are relative
to ``--data-dir`` (default: the map's folder). Every problem is a :class:`ImportError_` naming the
map field: a missing column, a unit that does not fit the data (degrees declared as radians
by range, raw counts declared as newtons by the robot's weight, g vs m/s²), NaN/Inf rows, time
going backwards, a frame or joint the robot file lacks, a joint count that does not match. The
output is written to a temporary path and renamed, then validated by :func:`estimator.data.load`;
nothing is left at ``--out`` when any check fails.

Conditioning (resampling, the joint-velocity differentiator, contact hysteresis) is in
:mod:`estimator.importers.signals`, which says why each choice.
"""

from __future__ import annotations

import json
import os
import sys
import time
from typing import Any, NamedTuple

import numpy as np

from estimator import data as D
from estimator.importers import robot_file, signals, truth_align
from estimator.importers.errors import MapError
from toolkit import dataset as schema

if sys.version_info >= (3, 11):
  import tomllib
else:
  import tomli as tomllib


_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_UNITS = {
  "angle": {"rad": 1.0, "deg": np.pi / 180},
  "rate": {"rad/s": 1.0, "deg/s": np.pi / 180},
  "acc": {"m/s^2": 1.0, "m/s2": 1.0, "g": robot_file.G_MPS2},
  "force": {"N": 1.0, "count": None},
  "length": {"m": 1.0, "mm": 1e-3, "cm": 1e-2},
}
GYRO_MAX_RAD_S = 35.0  # ~2000 deg/s, the top of common MEMS gyro ranges
FORCE_WEIGHT_RATIO = (0.2, 5.0)  # mean summed contact force / weight accepted as newtons


class Table(NamedTuple):
  """A log as columns: ``header`` (C,) names, ``data`` (R, C) float; ``source`` for messages."""

  header: list[str]
  data: np.ndarray
  source: str


def load_map(path: str) -> dict[str, Any]:
  if not os.path.exists(path):
    raise MapError(f"column map {path!r} does not exist")
  with open(path, "rb") as fh:
    try:
      return json.load(fh) if path.endswith(".json") else tomllib.load(fh)
    except (ValueError, tomllib.TOMLDecodeError) as e:
      raise MapError(f"column map {path!r}: not valid {'JSON' if path.endswith('.json') else 'TOML'}: {e}") from None


def read_csv_table(path: str, field: str) -> Table:
  if not os.path.exists(path):
    raise MapError(f"{field}: log file {path!r} does not exist")
  with open(path) as fh:
    header = [h.strip() for h in fh.readline().strip().split(",")]
  try:
    data = np.genfromtxt(path, delimiter=",", skip_header=1, ndmin=2, dtype=np.float64, invalid_raise=True)
  except ValueError as e:
    raise MapError(f"{field}: {path!r}: unreadable CSV values: {e}") from None
  if data.shape[1] != len(header):
    raise MapError(f"{field}: {path!r}: rows have {data.shape[1]} values but the header names {len(header)}")
  return Table(header, data, path)


def get(m: dict, dotted: str, default=KeyError):
  cur = m
  for k in dotted.split("."):
    if not isinstance(cur, dict) or k not in cur:
      if default is KeyError:
        raise MapError(f"column map: field {dotted!r} is required")
      return default
    cur = cur[k]
  return cur


def column(table: Table, spec, field: str) -> np.ndarray:
  """One column (R,) by header name or 0-based index; NaN/Inf rows are an error naming it."""
  if isinstance(spec, int) and not isinstance(spec, bool):
    if not 0 <= spec < len(table.header):
      raise MapError(f"{field}: column index {spec} is outside the {len(table.header)} columns of {table.source}")
    i = spec
  else:
    hits = [i for i, h in enumerate(table.header) if h == spec]
    if not hits:
      raise MapError(f"{field}: column {spec!r} is not in {table.source} (header: {', '.join(table.header)})")
    if len(hits) > 1:
      raise MapError(f"{field}: column {spec!r} appears {len(hits)} times in {table.source}; name it by index {hits}")
    i = hits[0]
  a = table.data[:, i]
  bad = ~np.isfinite(a)
  if np.any(bad):
    r = int(np.argmax(bad))
    raise MapError(
      f"{field}: column {spec!r} has NaN/Inf at data row {r} (file line {r + 2}) of {table.source}; "
      "remove or repair those rows"
    )
  return a


def columns(table: Table, spec: dict, field: str, n: int | None = None) -> np.ndarray:
  """(R, k) from ``spec['columns']`` with ``sign`` (scalar or per column) and ``offset`` applied."""
  cols = spec.get("columns")
  if not isinstance(cols, list) or not cols:
    raise MapError(f"{field}.columns: expected a list of column names or indices")
  if n is not None and len(cols) != n:
    raise MapError(f"{field}.columns: {len(cols)} columns given, expected {n}")
  a = np.stack([column(table, c, f"{field}.columns[{i}]") for i, c in enumerate(cols)], -1)
  sign = np.asarray(spec.get("sign", 1.0), np.float64)
  if sign.ndim and sign.shape[0] != len(cols):
    raise MapError(f"{field}.sign: {sign.shape[0]} values for {len(cols)} columns")
  if np.any(np.abs(np.abs(sign) - 1) > 0):
    raise MapError(f"{field}.sign: expected +1/-1 values, got {sign.tolist()}")
  return a * sign + np.asarray(spec.get("offset", 0.0), np.float64)


def _unit(spec: dict, kind: str, field: str) -> tuple[str, float | None]:
  u = spec.get("unit")
  if u not in _UNITS[kind]:
    raise MapError(f"{field}.unit = {u!r}: expected one of {list(_UNITS[kind])}")
  return u, _UNITS[kind][u]


def _frame(spec: dict, field: str) -> None:
  if spec.get("frame", "base") != "base":
    raise MapError(
      f"{field}.frame = {spec['frame']!r}: only 'base' (the robot file's base_frame axes) is supported; "
      "rotate the axes with sign or name the IMU's own frame as robot.base_frame"
    )


def _check_angle_range(q: np.ndarray, unit: str, field: str) -> None:
  m = float(np.max(np.abs(q)))
  if unit == "rad" and m > 2 * np.pi + 0.5:
    raise MapError(f"{field}.unit = 'rad' but |values| reach {m:.1f}: beyond 2π, these look like degrees")
  if unit == "deg" and m < np.pi + 0.05:
    raise MapError(f"{field}.unit = 'deg' but |values| stay within {m:.2f} (≤ π): these look like radians")


def _weight_ratio(force_n: np.ndarray, mass_kg: float) -> float:
  return float(np.mean(force_n.sum(-1)) / (mass_kg * robot_file.G_MPS2))


def convert(m: dict, table: Table, rf: robot_file.RobotFile, truth: Table | None = None, name: str = "log"):
  """(trajectory channels, file attrs, trajectory attrs) of one log table under the map ``m``."""
  feet = get(m, "robot.feet")
  joints = get(m, "robot.joints")
  base = get(m, "robot.base_frame")
  robot_file.check_frame(rf, base, "robot.base_frame")
  for i, f in enumerate(feet):
    robot_file.check_frame(rf, f, f"robot.feet[{i}]")
  missing = [j for j in joints if j not in rf.joints]
  if missing:
    raise MapError(
      f"robot.joints: {missing[:3]} not movable joints of {os.path.basename(rf.path)} (it has {len(rf.joints)}: "
      f"{list(rf.joints[:6])}...)"
    )
  if len(joints) != len(rf.joints):
    raise MapError(
      f"robot.joints: {len(joints)} joints named but {os.path.basename(rf.path)} has {len(rf.joints)} movable joints"
    )
  # time: duplicates dropped, backwards an error, then a uniform grid
  tspec = get(m, "log.time")
  tu = tspec.get("unit", "s")
  if tu not in _TIME_UNITS:
    raise MapError(f"log.time.unit = {tu!r}: expected one of {list(_TIME_UNITS)}")
  t_raw = column(table, tspec.get("column"), "log.time.column") * _TIME_UNITS[tu]
  try:
    keep = signals.repair_time(t_raw, f"log.time (column {tspec.get('column')!r})")
  except signals.SignalError as e:
    raise MapError(str(e)) from None
  table = table._replace(data=table.data[keep])
  t_raw = t_raw[keep]
  if t_raw.shape[0] < 3:
    raise MapError(f"log.time: {t_raw.shape[0]} distinct time stamps; need at least 3")
  grid, dt = signals.uniform_grid(t_raw, get(m, "log.rate_hz", None))
  on_grid = lambda a: signals.interp(t_raw, a, grid)

  gspec, aspec = get(m, "imu.gyro"), get(m, "imu.acc")
  _frame(gspec, "imu.gyro")
  _frame(aspec, "imu.acc")
  _, gs = _unit(gspec, "rate", "imu.gyro")
  gyro = columns(table, gspec, "imu.gyro", 3) * gs
  if np.max(np.abs(gyro)) > GYRO_MAX_RAD_S:
    raise MapError(
      f"imu.gyro.unit = {gspec['unit']!r} but |ω| reaches {np.max(np.abs(gyro)):.0f} rad/s (> {GYRO_MAX_RAD_S}): "
      "these look like deg/s"
    )
  au, as_ = _unit(aspec, "acc", "imu.acc")
  acc = columns(table, aspec, "imu.acc", 3) * as_
  g_med = float(np.median(np.linalg.norm(acc, axis=-1)))
  if not 0.5 * robot_file.G_MPS2 < g_med < 1.5 * robot_file.G_MPS2:
    hint = "g" if 0.5 < g_med / as_ < 1.5 and au != "g" else "m/s^2"
    raise MapError(
      f"imu.acc.unit = {au!r} but the median |specific force| is {g_med:.2f} m/s² (expected ≈ 9.81 with gravity "
      f"in it): the values look like {hint!r}"
    )
  out = {"time": grid, "imu/gyro": on_grid(gyro), "imu/acc": on_grid(acc)}
  qspec = get(m, "imu.quat", None)
  if qspec is not None:
    order = qspec.get("order", "wxyz")
    if sorted(order) != sorted("wxyz"):
      raise MapError(f"imu.quat.order = {order!r}: expected a permutation of 'wxyz'")
    qa = columns(table, qspec, "imu.quat", 4)[:, [order.index(c) for c in "wxyz"]]
    nrm = np.linalg.norm(qa, axis=-1)
    if np.any(np.abs(nrm - 1) > 1e-2):
      raise MapError(f"imu.quat: not unit quaternions (norm {nrm.min():.3f}-{nrm.max():.3f})")
    out["imu/quat"] = signals.slerp(t_raw, qa / nrm[:, None], grid)

  jq = get(m, "joints.q")
  qu, qs = _unit(jq, "angle", "joints.q")
  if len(jq.get("columns", [])) != len(joints):
    raise MapError(
      f"joints.q.columns: {len(jq.get('columns', []))} columns but robot.joints names {len(joints)} joints"
    )
  q_raw = columns(table, jq, "joints.q", len(joints))
  _check_angle_range(q_raw, qu, "joints.q")
  q = on_grid(q_raw * qs)
  jqd = get(m, "joints.qd", None)
  attrs_extra: dict[str, Any] = {}
  if jqd is not None:
    _, qds = _unit(jqd, "rate", "joints.qd")
    qd = on_grid(columns(table, jqd, "joints.qd", len(joints)) * qds)
    attrs_extra["joint_velocity_source"] = "log"
  else:
    dspec = get(m, "joints.differentiator", {})
    meth, win, order = dspec.get("method", "savgol"), float(dspec.get("window_s", 0.03)), int(dspec.get("order", 2))
    try:
      qd = signals.differentiate(q, dt, meth, win, order)
    except signals.SignalError as e:
      raise MapError(f"joints.differentiator: {e}") from None
    attrs_extra["joint_velocity_source"] = f"{meth} derivative of joints/q (window {win} s, order {order})"
  out.update({"joints/time": grid, "joints/q": q, "joints/qd": qd})

  fspec = get(m, "contact.force")
  fu, _ = _unit(fspec, "force", "contact.force")
  if len(fspec.get("columns", [])) != len(feet):
    raise MapError(f"contact.force.columns: {len(fspec.get('columns', []))} columns but robot.feet names {len(feet)}")
  f_raw = on_grid(columns(table, fspec, "contact.force", len(feet)))
  try:
    bias = signals.force_bias(f_raw, get(m, "contact.bias", "auto"))
    f_log = f_raw - bias
    flag = signals.schmitt(f_log, float(get(m, "contact.on")), float(get(m, "contact.off")))
  except signals.SignalError as e:
    raise MapError(f"contact: {e}") from None
  scale = fspec.get("scale", 1.0 if fu == "N" else None)
  if fu == "count":
    if scale is None:
      raise MapError("contact.force.scale: required for unit 'count' (N per count, or 'weight')")
    if scale == "weight":
      scale = 1.0 / _weight_ratio(np.maximum(f_log, 0.0), rf.mass_kg)
  elif scale != 1.0:
    raise MapError(f"contact.force.scale = {scale!r}: only for unit 'count'")
  force = np.maximum(f_log, 0.0) * float(scale)  # a normal force pushes
  ratio = _weight_ratio(force, rf.mass_kg)
  if np.isfinite(ratio) and not FORCE_WEIGHT_RATIO[0] < ratio < FORCE_WEIGHT_RATIO[1]:
    raise MapError(
      f"contact.force.unit = {fu!r} (scale {scale}) gives a mean summed force of {ratio:.1f}× the robot's weight "
      f"({rf.mass_kg:.1f} kg in {os.path.basename(rf.path)}): these look like raw sensor counts; declare "
      "unit = 'count' with a scale (N per count, or 'weight')"
    )
  out.update({"contact/flag": flag, "contact/force": force})
  attrs_extra.update(
    contact_bias=bias.tolist(),
    contact_thresholds={"on": float(m["contact"]["on"]), "off": float(m["contact"]["off"]), "unit": fu},
    contact_scale_n_per_unit=float(scale),
  )

  if truth is not None:
    out, tattrs = _truth(m, truth, out)
    attrs_extra.update(tattrs)
  attrs = {
    "source": "csv",
    "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
    "model_xml": rf.text,
    "model_format": rf.format,
    "model_file": os.path.basename(rf.path),
    "base_frame": base,
    "foot_names": list(feet),
    "joint_names": list(joints),
    "dt_s": dt,
    "imu_rate_hz": 1.0 / dt,
    "joint_rate_hz": 1.0 / dt,
    "column_map": m,
    "truth_world_aligned": False,
  }
  return out, attrs, {"source_file": os.path.basename(table.source), "log_t0_s": float(t_raw[0]), **attrs_extra}


def _truth(m: dict, truth: Table, out: dict):
  """Ground truth on the log grid (the grid cropped to the truth's span)."""
  pspec = get(m, "truth.position")
  _, ps = _unit(pspec, "length", "truth.position")
  pos = columns(truth, pspec, "truth.position", 3) * ps
  qspec = get(m, "truth.quat", None)
  quat = None
  if qspec is not None:
    order = qspec.get("order", "wxyz")
    quat = columns(truth, qspec, "truth.quat", 4)[:, [order.index(c) for c in "wxyz"]]
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
  grid = out["time"]
  info: dict[str, Any] = {}
  if "time" in m["truth"]:
    ts = m["truth"]["time"]
    tt = column(truth, ts.get("column"), "truth.time.column") * _TIME_UNITS[ts.get("unit", "s")]
    keep = signals.repair_time(tt, "truth.time")
    tt, pos = tt[keep], pos[keep]
    quat = None if quat is None else quat[keep]
    info["source"] = "time stamps"
  elif m["truth"].get("align") == "gyro":
    if quat is None:
      raise MapError("truth.align = 'gyro' needs truth.quat (the yaw rate comes from the orientation)")
    fit = truth_align.estimate(grid, out["imu/gyro"], quat, **m["truth"].get("align_options", {}))
    tt = fit.t0_s + np.arange(pos.shape[0]) / fit.rate_hz
    info = {"source": "estimated by gyro yaw-rate correlation", **fit._asdict()}
  elif "rate_hz" in m["truth"]:
    rate, off = float(m["truth"]["rate_hz"]), float(m["truth"].get("offset_s", 0.0))
    tt = grid[0] + off + np.arange(pos.shape[0]) / rate
    info = {"source": "rate_hz + offset_s from the map", "rate_hz": rate, "offset_s": off}
  else:
    raise MapError("truth: give its time (truth.time), truth.rate_hz + truth.offset_s, or truth.align = 'gyro'")
  inside = (grid >= tt[0]) & (grid <= tt[-1])
  if inside.sum() < 0.5 * grid.shape[0]:
    raise MapError(
      f"truth: it covers {tt[0]:.2f}-{tt[-1]:.2f} s, less than half the log ({grid[0]:.2f}-{grid[-1]:.2f} s)"
    )
  out = {k: v[inside] for k, v in out.items()}
  g = out["time"]
  out["truth/base_pos"] = signals.interp(tt, pos, g)
  rate = 1.0 / float(np.median(np.diff(tt)))
  vel = signals.differentiate(pos, 1.0 / rate, "savgol", window_s=7.0 / rate, order=2)
  out["truth/base_vel"] = signals.interp(tt, vel, g)
  if quat is not None:
    out["truth/base_quat"] = signals.slerp(tt, quat, g)
  info["truth_base_vel"] = "Savitzky-Golay derivative (7 samples, order 2) of the truth positions"
  info["cropped_to_s"] = [float(g[0]), float(g[-1])]
  return out, {"truth_alignment": info}


def import_log(
  map_path: str, out: str, data_dir: str | None = None, log: str | None = None, split: int = 1, name: str | None = None
) -> str:
  """Import one log (CSV) under the column map ``map_path`` into ``out`` (HDF5, atomic, validated).

  ``split`` > 1 cuts the log into that many consecutive trajectories (``<name>_part<k>``), e.g. to
  tune on one part and score on another."""
  m = load_map(map_path)
  root = data_dir or os.path.dirname(os.path.abspath(map_path))
  path = lambda p: p if os.path.isabs(p) else os.path.join(root, p)
  rf = robot_file.read(path(get(m, "robot.file")))
  log_path = log or path(get(m, "log.file"))
  table = read_csv_table(log_path, "log.file")
  truth = read_csv_table(path(m["truth"]["file"]), "truth.file") if "truth" in m else None
  nm = name or m.get("name") or os.path.splitext(os.path.basename(log_path))[0]
  tr, attrs, tattrs = convert(m, table, rf, truth, nm)
  trajs, tat = split_trajectory(tr, nm, split, tattrs)
  write_validated(out, attrs, trajs, tat)
  return out


def split_trajectory(tr: dict, name: str, split: int, tattrs: dict):
  if split <= 1:
    return {name: tr}, {name: tattrs}
  T = tr["time"].shape[0]
  cuts = np.linspace(0, T, split + 1).astype(int)
  trajs = {f"{name}_part{k}": {p: a[cuts[k] : cuts[k + 1]] for p, a in tr.items()} for k in range(split)}
  return trajs, {n: {**tattrs, "part": k, "parts": split} for k, n in enumerate(trajs)}


def write_validated(out: str, attrs: dict, trajs: dict, traj_attrs: dict) -> None:
  """Write atomically, then validate; a file that fails validation is removed."""
  schema.write(out, attrs, trajs, traj_attrs)
  try:
    D.load(out)
  except D.DatasetError:
    os.remove(out)
    raise


def align_truth(map_path: str, data_dir: str | None = None) -> dict:
  """The truth alignment the importer would use, for the map's quaternion order and for the other
  common order (a quick check of which one the truth file really uses)."""
  m = load_map(map_path)
  root = data_dir or os.path.dirname(os.path.abspath(map_path))
  path = lambda p: p if os.path.isabs(p) else os.path.join(root, p)
  rf = robot_file.read(path(get(m, "robot.file")))
  tr, _, _ = convert(
    {k: v for k, v in m.items() if k != "truth"}, read_csv_table(path(get(m, "log.file")), "log.file"), rf
  )
  truth = read_csv_table(path(get(m, "truth.file")), "truth.file")
  qspec = get(m, "truth.quat")
  raw = columns(truth, qspec, "truth.quat", 4)
  out = {}
  declared = qspec.get("order", "wxyz")
  for order in dict.fromkeys([declared, "xyzw" if declared == "wxyz" else "wxyz"]):
    q = raw[:, [order.index(c) for c in "wxyz"]]
    fit = truth_align.estimate(tr["time"], tr["imu/gyro"], q / np.linalg.norm(q, axis=-1, keepdims=True))
    out[f"order {order}{' (declared)' if order == declared else ''}"] = fit._asdict()
  return out
