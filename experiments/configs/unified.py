"""Training config for the unified task: `--config=experiments/configs/unified.py:tiny|small|paper`."""
from __future__ import annotations

from experiments.configs import base


def get_config(scale: str = "paper"):
  return base.get_config("unified", scale)
