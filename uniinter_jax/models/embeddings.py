"""Time and text embeddings: sinusoidal timestep features + MLP, text projected and added.

  emb = MLP(sinusoid(t)) + Linear(text)      f32[B, time_dim]

as the official `TimestepEmbedder` + `text_proj`: sinusoid of width time_dim with
frequencies exp(-log(10000) * i / (time_dim / 2 - 1)), i = 0 .. time_dim / 2 - 1, laid out
[sin | cos]; MLP = Linear(time_dim, time_dim) - SiLU - Linear(time_dim, time_dim).
Embeddings are computed in float32 (they are tiny) whatever the compute dtype.
"""
from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from uniinter_jax.models.layers import Dense


def sinusoidal_embedding(t: jax.Array, dim: int) -> jax.Array:
  """Sinusoidal features of diffusion timesteps.

  Args:
    t: int[B] or f32[B], timesteps (in steps, 0 .. N - 1).
    dim: even embedding width >= 4.
  Returns:
    f32[B, dim] = [sin(t * w_i) | cos(t * w_i)], w_i = exp(-log(1e4) * i / (dim / 2 - 1)).
  """
  if dim % 2 or dim < 4:
    raise ValueError(f"sinusoidal_embedding: dim must be an even int >= 4, got {dim}")
  t = jnp.asarray(t)
  if t.ndim != 1:
    raise ValueError(f"sinusoidal_embedding: t must have shape [B], got {t.shape}")
  half = dim // 2
  freqs = jnp.exp(jnp.arange(half, dtype=jnp.float32) * (-math.log(10000.0) / (half - 1)))
  args = t.astype(jnp.float32)[:, None] * freqs[None, :]
  return jnp.concatenate([jnp.sin(args), jnp.cos(args)], axis=-1)


class TimeTextEmbedding(nn.Module):
  """emb = MLP(sinusoid(t)) + Linear(text).

  Attributes:
    time_dim: embedding width.
  Call args:
    t: int[B]; text: f32[B, D_text].
  Returns:
    f32[B, time_dim].
  """
  time_dim: int

  @nn.compact
  def __call__(self, t: jax.Array, text: jax.Array) -> jax.Array:
    h = sinusoidal_embedding(t, self.time_dim)
    h = Dense(self.time_dim, name="time_fc1")(h)
    h = Dense(self.time_dim, name="time_fc2")(nn.silu(h))
    return h + Dense(self.time_dim, name="text_proj")(text.astype(jnp.float32))
