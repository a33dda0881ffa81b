"""toolkit.cli: every annotation a config uses parses from the command line and round-trips config.json."""

from __future__ import annotations

import dataclasses
from typing import Optional

import pytest

from toolkit import cli


@dataclasses.dataclass(frozen=True)
class _Cfg:
  seconds: float | None = dataclasses.field(default=None, metadata={"help": "episode length, s"})
  old_style: Optional[int] = dataclasses.field(default=None, metadata={"help": "an Optional[int]"})  # noqa: UP045
  widths: tuple[int, ...] = dataclasses.field(default=(4, 4), metadata={"help": "layer widths"})
  weights: tuple[float, ...] | None = dataclasses.field(default=None, metadata={"help": "weights"})
  video: bool = dataclasses.field(default=True, metadata={"help": "render"})
  name: str = dataclasses.field(default="a", metadata={"help": "a name"})


def test_optional_fields_parse_to_their_inner_type():
  c = cli.parse(_Cfg, _Cfg(), ["--seconds", "1", "--old-style", "3", "--weights", "0.5,2"], prog="t", description="")
  assert c.seconds == 1.0 and isinstance(c.seconds, float)
  assert c.old_style == 3 and isinstance(c.old_style, int)
  assert c.weights == (0.5, 2.0)
  assert cli.parse(_Cfg, _Cfg(seconds=2.0), ["--seconds", "none"], prog="t", description="").seconds is None


def test_tuples_bools_and_strings():
  c = cli.parse(_Cfg, _Cfg(), ["--widths", "64x32", "--video", "false", "--name", "b"], prog="t", description="")
  assert (c.widths, c.video, c.name) == ((64, 32), False, "b")


def test_bad_values_name_the_flag(capsys):
  with pytest.raises(SystemExit):
    cli.parse(_Cfg, _Cfg(), ["--seconds", "soon"], prog="t", description="")
  assert "--seconds" in capsys.readouterr().err


def test_config_json_round_trip_restores_tuples():
  c = _Cfg(seconds=1.5, widths=(8, 8), weights=(1.0,))
  assert cli.from_dict(_Cfg, cli.to_dict(c)) == c
