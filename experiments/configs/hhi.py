"""Training config for the hhi task: `--config=experiments/configs/hhi.py:tiny|small|paper`."""
from __future__ import annotations

from experiments.configs import base


def get_config(scale: str = "paper"):
  return base.get_config("hhi", scale)
