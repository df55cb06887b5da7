"""Condition pyramid: the UIV -> one feature map per U-Net resolution (official `Conditioner`).

  uiv f32[B, T, X, Y, Z, 3] -> channels-last [B, X, Y, Z, 3T] (channel index c * T + t, the
  official `permute(0, 5, 1, 2, 3, 4).view(B, 3T, ...)` order)
  level 0:   Conv3(3T -> w0) - GN - SiLU - Conv1(w0 -> w0)                  at grid
  level i>0: Conv_k(w_{i-1} -> w_i, stride 2, padding k//2) - GN - SiLU      at grid / 2^i
  returns [c_0, ..., c_L], c_i: [B, *level_shapes[i], cond_widths[i]].
"""
from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from uniinter_jax.models.layers import Conv3d, Dense, GroupNorm


def fold_uiv(uiv: jax.Array) -> jax.Array:
  """f32[B, T, X, Y, Z, C] -> f32[B, X, Y, Z, C * T] (channel c * T + t, official order)."""
  b, t, sx, sy, sz, c = uiv.shape
  return jnp.transpose(uiv, (0, 2, 3, 4, 5, 1)).reshape(b, sx, sy, sz, c * t)


class ConditionPyramid(nn.Module):
  """Multi-scale UIV encoder.

  Attributes:
    widths: cond_widths, L + 1 entries.
    kernel: kernel of the stride-2 convs (official 5).
    num_groups, norm_eps, dtype: as the U-Net blocks.
    conv_impl: 'xla' or 'matmul' (see `layers.Conv3d`).
  Call args:
    uiv: f32[B, T, X, Y, Z, 3] one-hot occupancy (other human, object, scene).
  Returns:
    list of L + 1 arrays, [B, X_i, Y_i, Z_i, widths[i]] in `dtype`.
  """
  widths: tuple[int, ...]
  kernel: int = 5
  num_groups: int = 8
  norm_eps: float = 1e-5
  dtype: Any = jnp.float32
  conv_impl: str = "xla"

  @nn.compact
  def __call__(self, uiv: jax.Array) -> list[jax.Array]:
    x = fold_uiv(uiv).astype(self.dtype)
    h = Conv3d(self.widths[0], 3, dtype=self.dtype, impl=self.conv_impl, name="stem_conv")(x)
    h = nn.silu(GroupNorm(self.num_groups, self.norm_eps, self.dtype, name="stem_norm")(h))
    h = Dense(self.widths[0], dtype=self.dtype, name="stem_proj")(h)
    features = [h]
    for i, width in enumerate(self.widths[1:], start=1):
      h = Conv3d(width, self.kernel, stride=2, dtype=self.dtype, impl=self.conv_impl,
                 name=f"down{i}_conv")(h)
      h = nn.silu(GroupNorm(self.num_groups, self.norm_eps, self.dtype, name=f"down{i}_norm")(h))
      features.append(h)
    return features
