"""Point-foot biped (3 joints per leg) in MJX: model, sensors, walking controller, recorder."""

from mjx_envs import _mjx  # noqa: F401  (silences MJX's warp message first)
from mjx_envs.biped.model import (
  ASSET,
  FEET,
  FOOT_RADIUS_M,
  JOINTS,
  PHYSICS_DT_S,
  STAND_HEIGHT_M,
  TORQUE_LIMIT_NM,
  load_model,
  model_hash,
  stand_qpos,
)

__all__ = [
  "ASSET",
  "FEET",
  "FOOT_RADIUS_M",
  "JOINTS",
  "PHYSICS_DT_S",
  "STAND_HEIGHT_M",
  "TORQUE_LIMIT_NM",
  "load_model",
  "model_hash",
  "stand_qpos",
]
