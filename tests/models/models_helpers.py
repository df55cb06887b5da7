"""Model-test helpers (imported as `models_helpers`): a micro config (8^3, T = 2, K = 4) and inputs."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from uniinter_jax.models import ModelConfig

MICRO = ModelConfig(
    grid_shape=(8, 8, 8), num_frames=2, num_joints=4, widths=(8, 16), blocks_per_level=(1, 1),
    attention_levels=(1,), cond_widths=(8, 16, 16), time_dim=16, text_dim=8,
    regression_hidden=16)


def make_inputs(config: ModelConfig, batch: int, seed: int = 0):
  """Random (x_t, t, uiv, text) for `config`: heatmap or joint x_t, sparse one-hot UIV.

  Drawn with numpy (XLA on CPU compiles differently shaped jax.random calls slowly)."""
  rng = np.random.default_rng(seed)
  tk = (batch, config.num_frames, config.num_joints)
  x_shape = tk + (tuple(config.grid_shape) if config.representation == "heatmap" else (3,))
  x_t = jnp.asarray(rng.standard_normal(x_shape), jnp.float32)
  t = jnp.asarray(rng.integers(1, 1000, (batch,)), jnp.int32)
  uiv_shape = (batch, config.num_frames) + tuple(config.grid_shape) + (3,)
  uiv = jnp.asarray(rng.random(uiv_shape) < 0.1, jnp.float32)
  text = jnp.asarray(rng.standard_normal((batch, config.text_dim)), jnp.float32)
  return x_t, t, uiv, text
