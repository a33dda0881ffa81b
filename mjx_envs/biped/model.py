"""The point-foot biped's MuJoCo model and the facts other modules rely on.

Layout (fixed, relied on by the controller, the recorder and the estimator):

* ``qpos = [base xyz (3), base quat wxyz (4), q (6)]``, ``qvel = [base linear
  velocity in the world (3), base angular velocity in the *body* frame (3),
  q̇ (6)]`` (MuJoCo's free-joint convention);
* joints and actuators in the order of :data:`JOINTS`:
  ``abad_L, hip_L, knee_L, abad_R, hip_R, knee_R`` (left = +y);
* sites ``imu`` (base origin, the IMU frame = the base frame), ``foot_L``,
  ``foot_R`` (foot sphere centres);
* sensors ``imu_quat`` (world←body, wxyz), ``imu_gyro`` (rad/s, body),
  ``imu_acc`` (specific force, m/s², body), ``touch_L``/``touch_R`` (N).
"""

from __future__ import annotations

import hashlib
import os

import mujoco
import numpy as np

ASSET = os.path.join(os.path.dirname(__file__), "assets", "biped.xml")
JOINTS = ("abad_L", "hip_L", "knee_L", "abad_R", "hip_R", "knee_R")
FEET = ("foot_L", "foot_R")
FOOT_RADIUS_M = 0.03
# Base height with every joint at 0 and both feet on the floor.
STAND_HEIGHT_M = 0.6276
TORQUE_LIMIT_NM = 80.0
PHYSICS_DT_S = 0.001
MASS_KG = 14.96
# The report's foot-height constant (eq. 17), from its URDF; ours is the
# foot radius (the foot site is the sphere centre). Kept for comparison.
REPORT_FOOT_HEIGHT_M = 0.037062


def load_model(friction: float | None = None, xml_path: str = ASSET) -> mujoco.MjModel:
  """The MjModel; ``friction`` (sliding coefficient) overrides the floor's and feet's."""
  m = mujoco.MjModel.from_xml_path(xml_path)
  if friction is not None:
    if not 0.0 < float(friction) <= 5.0:
      raise ValueError(f"friction={friction}: expected a sliding friction coefficient in (0, 5]")
    m.geom_friction[:, 0] = float(friction)
  return m


def model_hash(xml_path: str = ASSET) -> str:
  """sha256 of the MJCF text (recorded in datasets so estimates can be tied to a model)."""
  with open(xml_path, "rb") as f:
    return hashlib.sha256(f.read()).hexdigest()


def stand_qpos(height: float = STAND_HEIGHT_M) -> np.ndarray:
  q = np.zeros(13)
  q[2] = height
  q[3] = 1.0
  return q


def ids(m: mujoco.MjModel):
  """Site, geom and sensor ids/addresses by name (a small dict of ints)."""
  out = {
    "imu": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "imu"),
    "foot_site": [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f) for f in FEET],
    "foot_geom": [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f) for f in FEET],
    "floor": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor"),
  }
  for s in ("imu_quat", "imu_gyro", "imu_acc", "touch_L", "touch_R"):
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, s)
    out[s] = (int(m.sensor_adr[i]), int(m.sensor_adr[i] + m.sensor_dim[i]))
  return out
