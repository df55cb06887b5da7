"""Shared test fixtures: small grids and skeleton motion."""
from __future__ import annotations

import jax
import numpy as np
import pytest

from uniinter_jax import Grid, skeleton


@pytest.fixture
def x64():
  """Runs the test with 64-bit floats enabled (for `check_grads`)."""
  with jax.enable_x64(True):
    yield


@pytest.fixture
def small_grid() -> Grid:
  """A 16^3 grid spanning the paper's physical extent (0.3, 0.15, 0.3 m voxels)."""
  return Grid.like_paper(16)
