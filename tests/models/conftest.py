"""Fixtures for the model tests (the micro config lives in models_helpers.py)."""
from __future__ import annotations

import jax
import pytest

from models_helpers import MICRO
from uniinter_jax.models import init_params


@pytest.fixture(scope="session")
def micro_variables():
  return init_params(MICRO, jax.random.key(0))
