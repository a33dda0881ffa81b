"""``python -m train.pilco``: the command line of the model-based swing-up."""

from __future__ import annotations

from train import common
from train.pilco.config import PILCOConfig, defaults_for
from train.pilco.report import train_pilco

DESCRIPTION = "Model-based double swing-up: ``python -m train.pilco --env double_cartpole_swingup``."


def main(argv=None) -> int:

  cfg = common.parse_cli(PILCOConfig, defaults_for, argv, prog="python -m train.pilco", description=DESCRIPTION)
  train_pilco(cfg)
  return 0
