"""Import real robots' logs into the dataset schema.

python -m estimator.importers csv MAP.toml [--data-dir DIR] [--log FILE] --out OUT.h5 [--split N]
python -m estimator.importers bag MAP.toml --bag BAG --out OUT.h5
python -m estimator.importers align-truth MAP.toml [--data-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from estimator import data as D
from estimator.importers import column_map, signals


def _parser() -> argparse.ArgumentParser:
  p = argparse.ArgumentParser(prog="python -m estimator.importers", description=__doc__.split("\n\n")[0])
  sub = p.add_subparsers(dest="cmd", required=True)
  for name, hlp in (
    ("csv", "a CSV log through a column map"),
    ("bag", "a ROS 2 bag / MCAP through a column map with a [bag] section"),
    ("align-truth", "estimate a time-stamp-free truth's rate and start against the gyro; print them"),
  ):
    s = sub.add_parser(name, help=hlp)
    s.add_argument("map", help="column map (TOML or JSON; see estimator.importers.column_map)")
    s.add_argument("--data-dir", default=None, help="folder the map's relative paths start from [default: the map's]")
    if name != "align-truth":
      s.add_argument("--out", required=True, help="HDF5 file to write (atomic: temp file + rename, then validated)")
      s.add_argument("--split", type=int, default=1, help="cut the log into N consecutive trajectories [default: 1]")
      s.add_argument("--name", default=None, help="trajectory name [default: the map's name, else the log's stem]")
    if name == "csv":
      s.add_argument("--log", default=None, help="log file instead of the map's log.file")
    if name == "bag":
      s.add_argument("--bag", required=True, help="ROS 2 bag folder or .mcap file")
  return p


def main(argv: Sequence[str] | None = None) -> int:
  a = _parser().parse_args(argv)
  try:
    if a.cmd == "csv":
      column_map.import_log(a.map, a.out, a.data_dir, a.log, a.split, a.name)
    elif a.cmd == "bag":
      # rosbags is an optional dependency (the "ros" extra): CSV imports must not need it
      try:
        from estimator.importers import rosbag
      except ImportError as e:
        print(f"python -m estimator.importers bag: needs rosbags (pip install -e '.[ros]'): {e}", file=sys.stderr)
        return 2
      rosbag.import_bag(a.map, a.bag, a.out, a.data_dir, a.split, a.name)
    else:
      fit = column_map.align_truth(a.map, a.data_dir)
      print(json.dumps(fit, indent=1))
      return 0
    b = D.load(a.out)
  except (column_map.MapError, signals.SignalError, D.DatasetError, ValueError, FileNotFoundError) as e:
    print(f"python -m estimator.importers: error: {e}", file=sys.stderr)
    return 2
  print(D.summary(a.out, b))
  if "truth_alignment" in b.traj_attrs[0]:
    print("truth alignment:", json.dumps(b.traj_attrs[0]["truth_alignment"]))
  return 0


if __name__ == "__main__":
  sys.exit(main())
