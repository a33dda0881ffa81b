"""Real robots' logs into the dataset schema (:mod:`toolkit.dataset`), validated on the way out.

- :mod:`estimator.importers.column_map` — a CSV log through a column map (TOML or JSON).
- :mod:`estimator.importers.rosbag` — a ROS 2 bag or MCAP file through the same kind of map.
- :mod:`estimator.importers.truth_align` — rate and start of a ground truth without time stamps.
- :mod:`estimator.importers.signals` — time-stamp repair, resampling, differentiation, contact.
- :mod:`estimator.importers.robot_file` — names and mass read from a URDF/MJCF.

Command line: ``python -m estimator.importers {csv,bag,align-truth} --help``.
"""
