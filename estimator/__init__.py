"""Legged-robot state estimation: the report's IMU + leg-kinematics Kalman filter (§1.1-1.2) in JAX,
for any robot with N feet.

* :mod:`estimator.robot` - leg kinematics of any robot from MJCF/URDF (N feet), ``from_meta``;
* :mod:`estimator.filter` - parameters, measurement model, ``run_filter`` (jit(vmap(scan)));
* :mod:`estimator.attitude` - Mahony attitude from gyro + accelerometer, ``fill_orientation``;
* :mod:`estimator.kinematics` - the biped's reference chain and the report's DH tables;
* :mod:`estimator.smoother` - RTS smoother; :mod:`estimator.metrics` - errors, NEES/NIS, ATE/RPE, drift;
* :mod:`estimator.replay`, :mod:`estimator.tune`, :mod:`estimator.closed_loop` - entry points;
* :mod:`estimator.numpy_ref` - float64 NumPy oracle and synthetic data;
* :mod:`estimator.data` - datasets (padded batches with masks); :mod:`estimator.importers` - CSV
  logs through a column map, ROS 2 bags, truth alignment.
"""
