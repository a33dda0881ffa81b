"""Biped state estimation (IMU + leg-kinematics Kalman filter). Filled by a later issue."""
