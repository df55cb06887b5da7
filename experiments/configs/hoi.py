"""Training config for the hoi task: `--config=experiments/configs/hoi.py:tiny|small|paper`."""
from __future__ import annotations

from experiments.configs import base


def get_config(scale: str = "paper"):
  return base.get_config("hoi", scale)
