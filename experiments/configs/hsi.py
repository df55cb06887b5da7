"""Training config for the hsi task: `--config=experiments/configs/hsi.py:tiny|small|paper`."""
from __future__ import annotations

from experiments.configs import base


def get_config(scale: str = "paper"):
  return base.get_config("hsi", scale)
