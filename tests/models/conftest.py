"""Shared fixtures for the model tests: a micro config (8^3 grid, T = 2, K = 4) and inputs."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from uniinter_jax.models import ModelConfig, init_params

MICRO = ModelConfig(
    grid_shape=(8, 8, 8), num_frames=2, num_joints=4, widths=(8, 16), blocks_per_level=(1, 1),
    attention_levels=(1,), cond_widths=(8, 16, 16), time_dim=16, text_dim=8,
    regression_hidden=16)


def make_inputs(config: ModelConfig, batch: int, seed: int = 0):
  """Random (x_t, t, uiv, text) for `config`: heatmap or joint x_t, sparse one-hot UIV."""
  k = jax.random.split(jax.random.key(seed), 4)
  tk = (batch, config.num_frames, config.num_joints)
  x_shape = tk + (tuple(config.grid_shape) if config.representation == "heatmap" else (3,))
  x_t = jax.random.normal(k[0], x_shape)
  t = jax.random.randint(k[1], (batch,), 1, 1000)
  uiv = (jax.random.uniform(k[2], (batch, config.num_frames) + tuple(config.grid_shape) + (3,))
         < 0.1).astype(jnp.float32)
  text = jax.random.normal(k[3], (batch, config.text_dim))
  return x_t, t, uiv, text


@pytest.fixture(scope="session")
def micro():
  return MICRO


@pytest.fixture(scope="session")
def micro_variables():
  return init_params(MICRO, jax.random.key(0))
