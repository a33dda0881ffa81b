"""What an importer checks in a robot file (URDF or MJCF) before writing a log against it.

Names only, read from the XML itself (so a URDF whose ``package://`` meshes are not on this
machine is no obstacle): the frames a map may name as base or contact frames (URDF links; MJCF
bodies and sites) and the movable joints, so that a wrong name is reported against the map's
field; and the total mass as MuJoCo compiles it (:func:`estimator.robot.load_model`), for scaling
raw force counts by the robot's weight. The kinematics proper are :mod:`estimator.robot`'s.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from typing import NamedTuple

import numpy as np

from estimator import robot
from estimator.importers.errors import MapError
from toolkit import dataset as schema

G_MPS2 = 9.81


class RobotFile(NamedTuple):
  path: str
  text: str
  format: str  # "urdf" | "mjcf"
  frames: tuple[str, ...]
  joints: tuple[str, ...]  # movable joints, file order
  mass_kg: float


def read(path: str, field: str = "robot.file") -> RobotFile:
  """Parse ``path``; errors name ``field``."""
  if not os.path.exists(path):
    raise MapError(f"{field}: robot file {path!r} does not exist")
  with open(path) as fh:
    text = fh.read()
  try:
    fmt = schema.model_format(text)
    root = ET.fromstring(text)
  except (ValueError, ET.ParseError) as e:
    raise MapError(f"{field}: {path!r} is not a URDF or MJCF file: {e}") from None
  if fmt == "urdf":
    frames = tuple(e.get("name") for e in root.findall("link"))
    joints = tuple(e.get("name") for e in root.findall("joint") if e.get("type") not in (None, "fixed", "floating"))
  else:
    wb = root.find("worldbody")
    frames = tuple(
      e.get("name") for e in (wb.iter() if wb is not None else []) if e.tag in ("body", "site") and e.get("name")
    )
    joints = tuple(
      e.get("name")
      for e in (wb.iter("joint") if wb is not None else [])
      if e.get("type", "hinge") in ("hinge", "slide")
    )
  try:
    mass = float(np.sum(robot.load_model(text, fmt).body_mass))
  except ValueError as e:
    raise MapError(f"{field}: MuJoCo cannot compile {path!r}: {e}") from None
  return RobotFile(path, text, fmt, frames, joints, mass)


def check_frame(rf: RobotFile, name: str, field: str) -> None:
  if name not in rf.frames:
    kind = "link" if rf.format == "urdf" else "body or site"
    near = [f for f in rf.frames if name.lower().split("_")[0] in f.lower()][:6] or list(rf.frames[:6])
    raise MapError(f"{field} = {name!r}: no {kind} of that name in {os.path.basename(rf.path)} (e.g. {near})")
