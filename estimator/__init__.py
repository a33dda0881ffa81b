"""Biped state estimation: the report's IMU + leg-kinematics Kalman filter (§1.1-1.2) in JAX.

* :mod:`estimator.filter` - parameters, measurement model, ``run_filter`` (jit(vmap(scan)));
* :mod:`estimator.kinematics` - leg kinematics from the MJCF, the report's DH tables;
* :mod:`estimator.smoother` - RTS smoother; :mod:`estimator.metrics` - errors, NEES/NIS;
* :mod:`estimator.replay`, :mod:`estimator.tune`, :mod:`estimator.closed_loop` - entry points;
* :mod:`estimator.numpy_ref` - float64 NumPy oracle and synthetic data;
* :mod:`estimator.data` - datasets (padded batches with masks).
"""
