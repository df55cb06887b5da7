"""U-Net building blocks (channels-last volumes [B, X, Y, Z, C]), as the official UNet4D.

  ResBlock      GN - Conv3 - SiLU - FiLM(emb) - FiLM(cond, spatial) - GN - Conv3 - SiLU
                + shortcut (1x1 projection when the width changes). With conv_impl='matmul'
                each GN is applied by the conv that follows it (`Conv3d(x, norm=...)`).
  AttentionBlock  x + Proj(MHA(GN(x))): full self-attention over the X*Y*Z voxels, no
                positional encoding, scale 1/sqrt(head_dim).
  Downsample    3^3 conv, stride 2, padding 1.
  Upsample      nearest x2, then 3^3 conv.

Every block computes in `dtype` (float32 or bfloat16) with float32 params and float32
GroupNorm statistics.
"""
from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from uniinter_jax.models.attention import attention
from uniinter_jax.models.layers import Conv3d, Dense, GroupNorm, upsample_nearest


class ResBlock(nn.Module):
  """Residual block with time/text FiLM and spatial condition FiLM.

  Attributes:
    features: output width C_out.
    num_groups, norm_eps: GroupNorm settings.
    dropout: rate applied after the FiLMs when not `deterministic` (official: 0).
    deterministic: True disables dropout.
    dtype: compute dtype.
    conv_impl: 'xla' or 'matmul' (see `layers.Conv3d`).
  Call args:
    x: [B, X, Y, Z, C_in]; emb: f32[B, E] (time + text embedding);
    cond: [B, X, Y, Z, C_cond] condition feature at this resolution, or None.
  Returns:
    [B, X, Y, Z, C_out] in `dtype`.
  """
  features: int
  num_groups: int = 8
  norm_eps: float = 1e-5
  dropout: float = 0.0
  deterministic: bool = True
  dtype: Any = jnp.float32
  conv_impl: str = "xla"

  @nn.compact
  def __call__(self, x: jax.Array, emb: jax.Array, cond: jax.Array | None) -> jax.Array:
    c = self.features
    h = self._norm_conv(x, "norm1", "conv1")
    scale, shift = jnp.split(Dense(2 * c, dtype=self.dtype, name="time_film")(emb), 2, axis=-1)
    h = h * (1 + scale[:, None, None, None, :]) + shift[:, None, None, None, :]
    if cond is not None:
      if cond.shape[:4] != h.shape[:4]:
        raise ValueError(f"ResBlock: cond must have shape {h.shape[:4]} + (C,), got {cond.shape}")
      cscale, cshift = jnp.split(Dense(2 * c, dtype=self.dtype, name="cond_film")(cond), 2, axis=-1)
      h = h * (1 + cscale) + cshift
    if self.dropout > 0:
      h = nn.Dropout(self.dropout, deterministic=self.deterministic)(h)
    h = self._norm_conv(h, "norm2", "conv2")
    skip = x.astype(self.dtype) if x.shape[-1] == c else Dense(c, dtype=self.dtype, name="shortcut")(x)
    return h + skip

  def _norm_conv(self, x: jax.Array, norm_name: str, conv_name: str) -> jax.Array:
    """SiLU(Conv3(GN(x))). With conv_impl='matmul' the conv applies the GroupNorm itself
    (folded into its matrix product where it can, see `layers.conv3d_matmul`); same
    parameters either way."""
    conv = Conv3d(self.features, 3, dtype=self.dtype, impl=self.conv_impl, name=conv_name)
    norm = GroupNorm(self.num_groups, self.norm_eps, self.dtype, name=norm_name)
    if self.conv_impl == "matmul":
      return nn.silu(conv(x, norm=norm(x, affine_only=True)))
    return nn.silu(conv(norm(x)))


class AttentionBlock(nn.Module):
  """Multi-head self-attention over all voxels of a volume, with a residual connection.

  Attributes:
    num_heads: heads H (official: 1); C must divide by H.
    impl, chunk_size, key_chunk_size: see `uniinter_jax.models.attention.attention`.
    num_groups, norm_eps, dtype: as ResBlock.
  Call args:
    x: [B, X, Y, Z, C].
  Returns:
    [B, X, Y, Z, C] in `dtype`.
  """
  num_heads: int = 1
  impl: str = "auto"
  chunk_size: int = 1024
  num_groups: int = 8
  norm_eps: float = 1e-5
  dtype: Any = jnp.float32
  key_chunk_size: int = 1024

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    b, sx, sy, sz, c = x.shape
    if c % self.num_heads:
      raise ValueError(f"AttentionBlock: width {c} not divisible by num_heads {self.num_heads}")
    h = GroupNorm(self.num_groups, self.norm_eps, self.dtype, name="norm")(x)
    qkv = Dense(3 * c, dtype=self.dtype, name="qkv")(h).reshape(b, sx * sy * sz, 3, self.num_heads,
                                                                c // self.num_heads)
    q, k, v = qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2]
    out = attention(q, k, v, impl=self.impl, chunk_size=self.chunk_size, key_chunk_size=self.key_chunk_size)
    out = Dense(c, dtype=self.dtype, name="proj")(out.reshape(b, sx, sy, sz, c))
    return x.astype(self.dtype) + out


class Downsample(nn.Module):
  """Stride-2 3^3 conv: [B, X, Y, Z, C] -> [B, ceil(X/2), ceil(Y/2), ceil(Z/2), C]."""
  dtype: Any = jnp.float32
  conv_impl: str = "xla"

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    return Conv3d(x.shape[-1], 3, stride=2, dtype=self.dtype, impl=self.conv_impl, name="down")(x)


class Upsample(nn.Module):
  """Nearest x2 then 3^3 conv: [B, X, Y, Z, C] -> [B, 2X, 2Y, 2Z, C]."""
  dtype: Any = jnp.float32
  conv_impl: str = "xla"

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    return Conv3d(x.shape[-1], 3, dtype=self.dtype, impl=self.conv_impl, name="up")(upsample_nearest(x, 2))
