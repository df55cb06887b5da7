"""Primitive layers with PyTorch-default initialisation and float32 normalisation.

The official model is PyTorch; its Conv3d / Linear default init (kaiming_uniform with
a = sqrt(5)) is kernel ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)), i.e.
variance_scaling(1/3, fan_in, uniform), and bias ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
We reproduce that distribution so training dynamics start from the same place.
Arrays are channels-last: volumes [B, X, Y, Z, C].
"""
from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

torch_kernel_init = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")


def torch_bias_init(fan_in: int):
  """Initializer U(-1/sqrt(fan_in), 1/sqrt(fan_in)), PyTorch's default for conv/linear bias."""
  bound = 1.0 / float(fan_in) ** 0.5

  def init(key, shape, dtype=jnp.float32):
    return jax.random.uniform(key, shape, dtype, -bound, bound)

  return init


class Dense(nn.Module):
  """Linear layer (also a 1x1x1 conv on channels-last volumes): [..., C_in] -> [..., features]."""
  features: int
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    return nn.Dense(self.features, dtype=self.dtype, param_dtype=jnp.float32,
                    kernel_init=torch_kernel_init,
                    bias_init=torch_bias_init(x.shape[-1]), name="linear")(x)


class Conv3d(nn.Module):
  """3D convolution with PyTorch's symmetric padding: [B, X, Y, Z, C_in] -> [B, X', Y', Z', features].

  padding = kernel // 2 on every side (as `nn.Conv3d(..., padding=k // 2)`), so a stride-s conv
  gives ceil(n / s) outputs for odd kernels.
  """
  features: int
  kernel: int = 3
  stride: int = 1
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    pad = self.kernel // 2
    fan_in = x.shape[-1] * self.kernel ** 3
    return nn.Conv(self.features, (self.kernel,) * 3, strides=(self.stride,) * 3,
                   padding=((pad, pad),) * 3, dtype=self.dtype, param_dtype=jnp.float32,
                   kernel_init=torch_kernel_init, bias_init=torch_bias_init(fan_in),
                   name="conv")(x)


class GroupNorm(nn.Module):
  """GroupNorm computed in float32 whatever the input dtype; returns `dtype`.

  x: [B, ..., C] with C divisible by num_groups. Statistics over (spatial..., C / groups).
  """
  num_groups: int = 8
  epsilon: float = 1e-5
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    y = nn.GroupNorm(num_groups=self.num_groups, epsilon=self.epsilon, dtype=jnp.float32,
                     param_dtype=jnp.float32, use_fast_variance=False,
                     name="norm")(x.astype(jnp.float32))
    return y.astype(self.dtype)


def upsample_nearest(x: jax.Array, factor: int = 2) -> jax.Array:
  """Nearest-neighbour upsampling of [B, X, Y, Z, C] to [B, fX, fY, fZ, C]."""
  for axis in (1, 2, 3):
    x = jnp.repeat(x, factor, axis=axis)
  return x
