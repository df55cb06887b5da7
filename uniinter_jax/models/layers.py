"""Primitive layers with PyTorch-default initialisation and float32 normalisation.

The official model is PyTorch; its Conv3d / Linear default init (kaiming_uniform with
a = sqrt(5)) is kernel ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)), i.e.
variance_scaling(1/3, fan_in, uniform), and bias ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
We reproduce that distribution so training dynamics start from the same place.
Arrays are channels-last: volumes [B, X, Y, Z, C].
"""
from __future__ import annotations

import functools
import math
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

  impl: 'xla' (default, `lax.conv_general_dilated`) or 'matmul' (`conv3d_matmul`: the same
  convolution as one large matrix product, much faster on XLA's CPU backend). Both hold the
  same parameters ('conv/kernel' [k, k, k, C_in, C_out], 'conv/bias' [C_out]).
  """
  features: int
  kernel: int = 3
  stride: int = 1
  dtype: Any = jnp.float32
  impl: str = "xla"

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    pad = self.kernel // 2
    fan_in = x.shape[-1] * self.kernel ** 3
    if self.impl == "xla":
      return nn.Conv(self.features, (self.kernel,) * 3, strides=(self.stride,) * 3,
                     padding=((pad, pad),) * 3, dtype=self.dtype, param_dtype=jnp.float32,
                     kernel_init=torch_kernel_init, bias_init=torch_bias_init(fan_in),
                     name="conv")(x)
    if self.impl == "matmul":
      return _MatmulConv(self.features, self.kernel, self.stride, self.dtype, name="conv")(x)
    raise ValueError(f"Conv3d: impl must be one of {CONV_IMPLS}, got {self.impl!r}")


CONV_IMPLS = ("xla", "matmul")


class _MatmulConv(nn.Module):
  """The parameters of `nn.Conv` (same names, shapes, init) applied by `conv3d_matmul`."""
  features: int
  kernel: int
  stride: int
  dtype: Any

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    k, c_in = self.kernel, x.shape[-1]
    w = self.param("kernel", torch_kernel_init, (k, k, k, c_in, self.features), jnp.float32)
    b = self.param("bias", torch_bias_init(c_in * k ** 3), (self.features,), jnp.float32)
    y = conv3d_matmul(x.astype(self.dtype), w.astype(self.dtype), self.stride)
    return y + b.astype(self.dtype)


def conv3d_matmul(x: jax.Array, w: jax.Array, stride: int = 1) -> jax.Array:
  """3-D convolution (padding kernel // 2 per side, no bias) as one matrix product.

  Two equivalent formulations; the one with the smaller intermediate is used:
    im2col      (C_in * N_out <= C_out * N_in): gather the k^3 shifted (strided) windows of the
                padded input into [B, X', Y', Z', k^3 C_in] and multiply by w [k^3 C_in, C_out];
    shift-sum   otherwise: multiply the input by all k^3 taps at once, [B, X, Y, Z, C_in] @
                [C_in, k^3 C_out], then add the k^3 shifted (strided) slices of the padded
                product.
  Both are dense matmuls plus fused pads / slices (the gather and scatter have hand-written
  transposes), so forward and backward run as GEMMs instead of XLA CPU's direct convolution.

  Args:
    x: [B, X, Y, Z, C_in].
    w: [k, k, k, C_in, C_out], k odd.
    stride: 1 or more (same on every axis).
  Returns:
    [B, X', Y', Z', C_out], X' = (X - 1) // stride + 1, in the dtype of x.
  """
  if x.ndim != 5 or w.ndim != 5 or w.shape[3] != x.shape[-1] or len(set(w.shape[:3])) != 1:
    raise ValueError(f"conv3d_matmul: expected x [B, X, Y, Z, C_in] and w [k, k, k, C_in, C_out], "
                     f"got x {x.shape}, w {w.shape}")
  k, c_in, c_out = w.shape[0], w.shape[3], w.shape[4]
  if k % 2 == 0 or stride < 1:
    raise ValueError(f"conv3d_matmul: expected an odd kernel and stride >= 1, got k={k}, stride={stride}")
  pad = k // 2
  spatial = x.shape[1:4]
  out_shape = tuple((n + 2 * pad - k) // stride + 1 for n in spatial)
  geometry = (k, stride, spatial, out_shape)
  if c_in * math.prod(out_shape) <= c_out * math.prod(spatial):
    return _dot(_im2col(x, geometry), w.reshape(k ** 3 * c_in, c_out))
  w_all = jnp.transpose(w.reshape(k ** 3, c_in, c_out), (1, 0, 2)).reshape(c_in, k ** 3 * c_out)
  y = _dot(x, w_all).reshape(x.shape[:4] + (k ** 3, c_out))
  return _shift_sum(y, geometry)


_WEIGHT_GRAD_ROWS = 16384


@jax.custom_vjp
def _dot(x: jax.Array, w: jax.Array) -> jax.Array:
  """x [..., K] @ w [K, N], whose weight gradient x^T g is summed over blocks of rows.

  XLA's CPU backend makes a transposed copy of both operands of x^T g (for a 48^3 volume,
  hundreds of MB each); a scan over blocks of at most `_WEIGHT_GRAD_ROWS` rows only ever
  transposes one block. Same product, float-rounding-level differences in dW.
  """
  return jnp.dot(x, w)


def _dot_fwd(x, w):
  return jnp.dot(x, w), (x, w)


def _dot_bwd(res, g):
  x, w = res
  dx = jnp.dot(g, w.T)
  x2, g2 = x.reshape(-1, x.shape[-1]), g.reshape(-1, g.shape[-1])
  rows = x2.shape[0]
  block = max(d for d in range(1, min(rows, _WEIGHT_GRAD_ROWS) + 1) if rows % d == 0)
  if block == rows or block < 256:
    return dx, jnp.dot(x2.T, g2)

  def body(acc, i):
    xb = jax.lax.dynamic_slice_in_dim(x2, i * block, block)
    gb = jax.lax.dynamic_slice_in_dim(g2, i * block, block)
    return acc + jnp.dot(xb.T, gb), None

  dw, _ = jax.lax.scan(body, jnp.zeros(w.shape, jnp.promote_types(x.dtype, g.dtype)),
                       jnp.arange(rows // block))
  return dx, dw.astype(w.dtype)


_dot.defvjp(_dot_fwd, _dot_bwd)


def _taps(k: int):
  return [(i, j, l) for i in range(k) for j in range(k) for l in range(k)]


def _window(a: jax.Array, tap, geometry) -> jax.Array:
  """What kernel tap `tap` reads of unpadded a [B, X, Y, Z, ...]: a[o + s j - pad] (0 outside)."""
  k, stride, spatial, out_shape = geometry
  pad = k // 2
  zero = jnp.zeros((), a.dtype)
  rest = ((0, 0, 0),) * (a.ndim - 4)
  ap = jax.lax.pad(a, zero, ((0, 0, 0),) + ((pad, pad, 0),) * 3 + rest)
  return jax.lax.slice(ap, (0,) + tuple(tap) + (0,) * (a.ndim - 4),
                       (a.shape[0],) + tuple(o + stride * (n - 1) + 1 for o, n in zip(tap, out_shape))
                       + a.shape[4:], (1,) + (stride,) * 3 + (1,) * (a.ndim - 4))


def _window_adjoint(g: jax.Array, tap, geometry) -> jax.Array:
  """Transpose of `_window`: g [B, X', Y', Z', ...] -> [B, X, Y, Z, ...] (one lax.pad)."""
  k, stride, spatial, out_shape = geometry
  pad = k // 2
  config = [(0, 0, 0)]
  for o, n_in, n_out in zip(tap, spatial, out_shape):
    lo = o - pad
    config.append((lo, n_in - lo - (n_out - 1) * stride - 1, stride - 1))
  config += [(0, 0, 0)] * (g.ndim - 4)
  return jax.lax.pad(g, jnp.zeros((), g.dtype), config)


# Both ops are linear; their hand-written transposes keep XLA from holding one padded
# full-size buffer per kernel tap in the backward pass (what autodiff of pad + slice gives).
@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def _im2col(x: jax.Array, geometry) -> jax.Array:
  """[B, X, Y, Z, C] -> [B, X', Y', Z', k^3 C] (tap-major columns)."""
  return jnp.concatenate([_window(x, tap, geometry) for tap in _taps(geometry[0])], axis=-1)


def _im2col_fwd(x, geometry):
  return _im2col(x, geometry), None


def _im2col_bwd(geometry, _, g):
  c = g.shape[-1] // geometry[0] ** 3
  g = g.reshape(g.shape[:4] + (geometry[0] ** 3, c))
  parts = [_window_adjoint(g[..., index, :], tap, geometry) for index, tap in enumerate(_taps(geometry[0]))]
  return (functools.reduce(jnp.add, parts),)


_im2col.defvjp(_im2col_fwd, _im2col_bwd)


@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def _shift_sum(y: jax.Array, geometry) -> jax.Array:
  """[B, X, Y, Z, k^3, C] -> [B, X', Y', Z', C]: sum over taps of tap's window of y[..., tap, :]."""
  parts = [_window(y[..., index, :], tap, geometry) for index, tap in enumerate(_taps(geometry[0]))]
  return functools.reduce(jnp.add, parts)


def _shift_sum_fwd(y, geometry):
  return _shift_sum(y, geometry), None


def _shift_sum_bwd(geometry, _, g):
  return (jnp.stack([_window_adjoint(g, tap, geometry) for tap in _taps(geometry[0])], axis=4),)


_shift_sum.defvjp(_shift_sum_fwd, _shift_sum_bwd)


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
