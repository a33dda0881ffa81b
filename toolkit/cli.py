"""A frozen dataclass config parsed into a CLI whose ``--help`` is its documentation.

Every field carries ``metadata={"help": ...}`` (meaning and unit). Per-env
tuned defaults are applied *before* parsing, so ``--help`` shows the values
a run with that ``--env`` would use. Values are validated before anything is
compiled.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from collections.abc import Sequence
from typing import Any, TypeVar

C = TypeVar("C")


def _parse_bool(s: str) -> bool:
  v = s.strip().lower()
  if v in ("1", "true", "yes", "on"):
    return True
  if v in ("0", "false", "no", "off"):
    return False
  raise argparse.ArgumentTypeError(f"expected true/false, got {s!r}")


def _parse_ints(s: str):
  try:
    return tuple(int(v) for v in s.replace("x", ",").split(",") if v.strip())
  except ValueError as e:
    raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}") from e


def _parse_floats(s: str):
  try:
    return tuple(float(v) for v in s.split(",") if v.strip())
  except ValueError as e:
    raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}") from e


def _arg_type(tp):
  origin = typing.get_origin(tp)
  args = typing.get_args(tp)
  if origin in (typing.Union, types.UnionType) and type(None) in args:  # X | None, Optional[X]
    inner = next(a for a in args if a is not type(None))
    base = _arg_type(inner)
    return lambda s: None if s.strip().lower() in ("none", "") else base(s)
  if tp is bool:
    return _parse_bool
  if origin is tuple:
    # Tuple[int, ...] (layer widths, "64,64" or "64x64") or Tuple[float, ...] (weights)
    return _parse_floats if args and args[0] is float else _parse_ints
  if tp in (int, float, str):
    return tp
  return str


def build_parser(cls: type[C], defaults: C, prog: str, description: str) -> argparse.ArgumentParser:
  p = argparse.ArgumentParser(
    prog=prog, description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter
  )
  hints = typing.get_type_hints(cls)
  for f in dataclasses.fields(cls):
    flag = "--" + f.name.replace("_", "-")
    default = getattr(defaults, f.name)
    shown = ",".join(map(str, default)) if isinstance(default, tuple) else default
    p.add_argument(
      flag,
      dest=f.name,
      type=_arg_type(hints[f.name]),
      default=default,
      metavar=f.metadata.get("metavar", f.name.upper()),
      help=f"{f.metadata.get('help', '')} [default: {shown}]".replace("%", "%%"),
    )
  return p


def parse(cls: type[C], defaults: C, argv: Sequence[str] | None, prog: str, description: str) -> C:
  p = build_parser(cls, defaults, prog, description)
  # Suppress argparse's own "(default: ...)" since the help text has it.
  p.formatter_class = argparse.HelpFormatter
  ns = p.parse_args(argv)
  return dataclasses.replace(defaults, **vars(ns))


def to_dict(cfg: Any) -> dict[str, Any]:
  return json.loads(json.dumps(dataclasses.asdict(cfg)))


def from_dict(cls: type[C], d: dict[str, Any]) -> C:
  """Rebuild a config from ``config.json``.

  Unknown keys are errors; a key missing from an older run's file (a field
  added since) takes the field's current default; a missing key without a
  default is an error.
  """
  fields = {f.name: f for f in dataclasses.fields(cls)}
  unknown = sorted(set(d) - set(fields))
  missing = sorted(
    k
    for k in set(fields) - set(d)
    if fields[k].default is dataclasses.MISSING and fields[k].default_factory is dataclasses.MISSING
  )
  if unknown or missing:
    raise ValueError(f"config does not match {cls.__name__}: unknown keys {unknown}, missing keys {missing}")
  hints = typing.get_type_hints(cls)
  kw = {}
  for k, v in d.items():
    tp = hints[k]
    if typing.get_origin(tp) in (typing.Union, types.UnionType):  # tuple[...] | None is a tuple too
      tp = next((a for a in typing.get_args(tp) if a is not type(None)), tp)
    if typing.get_origin(tp) is tuple and v is not None:
      v = tuple(v)
    kw[k] = v
  return cls(**kw)
