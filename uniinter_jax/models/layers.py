"""Primitive layers with PyTorch-default initialisation and float32 normalisation.

The official model is PyTorch; its Conv3d / Linear default init (kaiming_uniform with
a = sqrt(5)) is kernel ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)), i.e.
variance_scaling(1/3, fan_in, uniform), and bias ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
That distribution is reproduced so training dynamics start from the same place.
Arrays are channels-last: volumes [B, X, Y, Z, C].
"""
from __future__ import annotations

import contextlib
import functools
import math
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from uniinter_jax.models.config import CONV_IMPLS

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

  Call args:
    x: [B, X, Y, Z, C_in].
    norm: optional `GroupNormAffine` of a GroupNorm to apply to x first (conv(GN(x))), e.g.
      from `GroupNorm(...)(x, affine_only=True)`. With impl='matmul' and a shift-sum conv the
      normalisation is folded into the matrix product (`group_norm_dot`) and the normalised
      volume never exists; otherwise GN(x) is computed as `GroupNorm` would.
    bias: False leaves the bias out of the output (the parameter still exists, so the
      parameter tree is the same); impl='matmul' only. For callers that only use the output
      up to a per-channel constant.
  """
  features: int
  kernel: int = 3
  stride: int = 1
  dtype: Any = jnp.float32
  impl: str = "xla"

  @nn.compact
  def __call__(self, x: jax.Array, norm: GroupNormAffine | None = None, bias: bool = True) -> jax.Array:
    pad = self.kernel // 2
    fan_in = x.shape[-1] * self.kernel ** 3
    if not bias and self.impl != "matmul":
      raise ValueError(f"Conv3d: bias=False needs impl='matmul', got impl={self.impl!r}")
    if norm is not None and self.impl != "matmul":
      x = group_norm(x, norm).astype(self.dtype)
    if self.impl == "xla":
      return nn.Conv(self.features, (self.kernel,) * 3, strides=(self.stride,) * 3,
                     padding=((pad, pad),) * 3, dtype=self.dtype, param_dtype=jnp.float32,
                     kernel_init=torch_kernel_init, bias_init=torch_bias_init(fan_in),
                     name="conv")(x)
    if self.impl == "matmul":
      return _MatmulConv(self.features, self.kernel, self.stride, self.dtype, name="conv")(x, norm, bias)
    raise ValueError(f"Conv3d: impl must be one of {CONV_IMPLS}, got {self.impl!r}")


class _MatmulConv(nn.Module):
  """The parameters of `nn.Conv` (same names, shapes, init) applied by `conv3d_matmul`."""
  features: int
  kernel: int
  stride: int
  dtype: Any

  @nn.compact
  def __call__(self, x: jax.Array, norm: GroupNormAffine | None = None, bias: bool = True) -> jax.Array:
    k, c_in = self.kernel, x.shape[-1]
    w = self.param("kernel", torch_kernel_init, (k, k, k, c_in, self.features), jnp.float32)
    b = self.param("bias", torch_bias_init(c_in * k ** 3), (self.features,), jnp.float32)
    y = conv3d_matmul(x.astype(self.dtype), w.astype(self.dtype), self.stride, norm=norm)
    return y + b.astype(self.dtype) if bias else y


def conv3d_matmul(x: jax.Array, w: jax.Array, stride: int = 1,
                  norm: GroupNormAffine | None = None) -> jax.Array:
  """3-D convolution (padding kernel // 2 per side, no bias) as one matrix product.

  Two equivalent formulations; the one with the smaller intermediate is used:
    im2col      (C_in * N_out <= C_out * N_in): gather the k^3 shifted (strided) windows of the
                padded input into [B, X', Y', Z', k^3 C_in] and multiply by w [k^3 C_in, C_out];
    shift-sum   otherwise: multiply the input by all k^3 taps at once, [B, X, Y, Z, C_in] @
                [C_in, k^3 C_out], then add the k^3 shifted (strided) slices of the padded
                product.
  Both are dense matmuls plus a loop over the k^3 taps (one dynamic slice per tap; the gather
  and scatter have hand-written transposes, loops too), so forward and backward run as GEMMs
  instead of XLA CPU's direct convolution, and the compiled program holds one kernel per
  loop, not one per tap (a 5^3 kernel would otherwise be 125 kernels per use).
  Neither keeps its k^3-wide intermediate for the backward pass: the im2col columns are
  rebuilt slab by slab for the weight gradient (`_im2col_dot`), and the shift-sum is summed
  in a loop whose output is stored (`_shift_sum`), so only x (and the output) stay alive.

  Args:
    x: [B, X, Y, Z, C_in].
    w: [k, k, k, C_in, C_out], k odd.
    stride: 1 or more (same on every axis).
    norm: optional GroupNormAffine: convolve GN(x) instead of x. In the shift-sum form GN is
      folded into the product (`group_norm_dot`: x @ (a * w) + c @ w with GN's per-sample,
      per-channel scale a and offset c), so neither GN(x) nor, in the backward pass, the
      gradient of GN(x) is materialised; in the im2col form GN(x) is computed first.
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
    if norm is not None:
      x = group_norm(x, norm).astype(x.dtype)
    return _im2col_dot(x, w.reshape(k ** 3 * c_in, c_out), geometry)
  w_all = jnp.transpose(w.reshape(k ** 3, c_in, c_out), (1, 0, 2)).reshape(c_in, k ** 3 * c_out)
  if norm is not None:
    y = group_norm_dot(x, norm, w_all)
  else:
    y = _dot(x, w_all)
  y = y.reshape(x.shape[:4] + (k ** 3, c_out))
  return _shift_sum(y, geometry)


_WEIGHT_GRAD_ROWS = 16384
_SMALL_COLUMNS_BYTES = 16 * 2 ** 20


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
  dw = _rows_t_dot(x.reshape(-1, x.shape[-1]), g.reshape(-1, g.shape[-1]))
  return dx, dw.astype(w.dtype)


def _rows_t_dot(x2: jax.Array, g2: jax.Array, dtype=None) -> jax.Array:
  """x2^T g2 for x2 [R, K], g2 [R, N], summed over blocks of rows (see `_dot`); -> [K, N]."""
  dtype = dtype or jnp.promote_types(x2.dtype, g2.dtype)
  rows = x2.shape[0]
  block = max(d for d in range(1, min(rows, _WEIGHT_GRAD_ROWS) + 1) if rows % d == 0)
  if block == rows or block < 256:
    return jnp.dot(x2.T, g2, preferred_element_type=dtype)

  def body(acc, i):
    xb = jax.lax.dynamic_slice_in_dim(x2, i * block, block)
    gb = jax.lax.dynamic_slice_in_dim(g2, i * block, block)
    return acc + jnp.dot(xb.T, gb, preferred_element_type=dtype), None

  out, _ = jax.lax.scan(body, jnp.zeros((x2.shape[1], g2.shape[1]), dtype), jnp.arange(rows // block))
  return out


_dot.defvjp(_dot_fwd, _dot_bwd)


def _tap(t, k: int):
  """Offsets (i, j, l) of kernel tap t (tap-major: t = (i k + j) k + l), t a traced loop counter."""
  return t // (k * k), (t // k) % k, t % k


def _columns_loop(xp: jax.Array, k: int, stride: int, out_shape) -> jax.Array:
  """Columns [B, *out_shape, k^3 C] (tap-major) of xp [B, X, Y, Z, C], padded on all three axes.

  One lax.fori_loop over the k^3 taps, each writing its (strided) window into its place in
  the columns: one kernel for every tap instead of k^3 distinct pad / slice kernels plus the
  concatenation (which is most of what XLA:CPU compiles for the convolutions).
  """
  b, c = xp.shape[0], xp.shape[-1]
  span = tuple(stride * (n - 1) + 1 for n in out_shape)
  cols = jnp.zeros((b,) + tuple(out_shape) + (k ** 3, c), xp.dtype)

  def body(t, cols):
    i, j, l = _tap(t, k)
    win = jax.lax.dynamic_slice(xp, (0, i, j, l, 0), (b,) + span + (c,))
    if stride > 1:
      win = jax.lax.slice(win, (0,) * 5, win.shape, (1, stride, stride, stride, 1))
    return jax.lax.dynamic_update_slice(cols, win[..., None, :], (0, 0, 0, 0, t, 0))

  cols = jax.lax.fori_loop(0, k ** 3, body, cols)
  return cols.reshape(cols.shape[:4] + (k ** 3 * c,))


def _adjoint_source(g: jax.Array, geometry) -> jax.Array:
  """g [B, X', Y', Z', ...] zero-interleaved (stride) and padded so that the transpose of tap
  (i, j, l)'s window is its window of the unpadded input's size at offset 2 pad - (i, j, l)."""
  k, stride, spatial, out_shape = geometry
  pad = k // 2
  config = [(0, 0, 0)]
  for n_in, n_out in zip(spatial, out_shape):
    config.append((pad, pad + n_in - stride * (n_out - 1) - 1, stride - 1))
  config += [(0, 0, 0)] * (g.ndim - 4)
  return jax.lax.pad(g, jnp.zeros((), g.dtype), config)


def _adjoint_window(gbig: jax.Array, t, geometry) -> jax.Array:
  """The transpose of tap t's window (what the tap read of the unpadded input, 0 outside):
  gbig = `_adjoint_source(g)` -> [B, X, Y, Z, ...], g's values at the input positions the tap
  read them from, 0 elsewhere."""
  k, stride, spatial, out_shape = geometry
  pad = k // 2
  i, j, l = _tap(t, k)
  start = (0, 2 * pad - i, 2 * pad - j, 2 * pad - l) + (0,) * (gbig.ndim - 4)
  return jax.lax.dynamic_slice(gbig, start, (gbig.shape[0],) + tuple(spatial) + gbig.shape[4:])


# Both ops are linear; their hand-written transposes (loops over the taps, like the forward
# ones) keep XLA from holding one padded full-size buffer per kernel tap in the backward pass
# (what autodiff of pad + slice gives).
@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def _im2col(x: jax.Array, geometry) -> jax.Array:
  """[B, X, Y, Z, C] -> [B, X', Y', Z', k^3 C] (tap-major columns)."""
  k, stride, spatial, out_shape = geometry
  pad = k // 2
  xp = jax.lax.pad(x, jnp.zeros((), x.dtype), ((0, 0, 0),) + ((pad, pad, 0),) * 3 + ((0, 0, 0),))
  return _columns_loop(xp, k, stride, out_shape)


def _im2col_fwd(x, geometry):
  return _im2col(x, geometry), None


def _im2col_bwd(geometry, _, g):
  k, spatial = geometry[0], geometry[2]
  c = g.shape[-1] // k ** 3
  g = g.reshape(g.shape[:4] + (k ** 3, c))

  def body(t, acc):
    gt = jax.lax.dynamic_index_in_dim(g, t, axis=4, keepdims=False)
    return acc + _adjoint_window(_adjoint_source(gt, geometry), t, geometry)

  return (jax.lax.fori_loop(0, k ** 3, body, jnp.zeros((g.shape[0],) + tuple(spatial) + (c,), g.dtype)),)


_im2col.defvjp(_im2col_fwd, _im2col_bwd)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _im2col_dot(x: jax.Array, w: jax.Array, geometry) -> jax.Array:
  """`_im2col(x) @ w` (x [B, X, Y, Z, C], w [k^3 C, D]) whose backward pass rebuilds the columns.

  Only x (k^3 times smaller than the columns) is kept for the backward pass. Where the columns
  exceed `_SMALL_COLUMNS_BYTES`, the forward product runs by slabs of output planes (a
  lax.fori_loop), and the weight gradient cols^T g is summed over the same slabs, each slab's
  columns rebuilt from x inside a lax.scan (`_im2col_t_dot`): the full column matrix never
  exists.
  """
  k, stride, spatial, out_shape = geometry
  if _columns_fit(x, geometry):
    return jnp.dot(_im2col(x, geometry), w)
  # By slabs of output planes (`_slabs`), each slab's columns built from its input planes and
  # multiplied at once, written into the output in place: the column matrix never exists
  # whole, and the product is stored, so XLA does not fuse the output's consumers (e.g. a
  # softmax's reductions) into the GEMM.
  planes, xp, span, slab_out = _slabs(x, geometry)
  out = jnp.zeros((x.shape[0],) + tuple(out_shape) + (w.shape[-1],), jnp.promote_types(x.dtype, w.dtype))

  def body(i, out):
    xs = jax.lax.dynamic_slice_in_dim(xp, i * planes * stride, span, axis=1)
    return jax.lax.dynamic_update_slice_in_dim(out, jnp.dot(_slab_columns(xs, k, stride, slab_out), w),
                                               i * planes, axis=1)

  return jax.lax.fori_loop(0, out_shape[0] // planes, body, out)


def _columns_fit(x: jax.Array, geometry) -> bool:
  """Whether x's whole im2col matrix is small enough (`_SMALL_COLUMNS_BYTES`) to build at once."""
  k, stride, spatial, out_shape = geometry
  return (out_shape[0] == 1 or
          x.shape[0] * math.prod(out_shape) * k ** 3 * x.shape[-1] * x.dtype.itemsize <= _SMALL_COLUMNS_BYTES)


def _slabs(x: jax.Array, geometry):
  """(planes, x padded along X, span, slab output shape) of the slab loops: a slab is the largest
  proper divisor of X' output planes whose B * planes * Y' * Z' rows stay within
  `_WEIGHT_GRAD_ROWS`; it reads `span` padded input planes."""
  k, stride, spatial, out_shape = geometry
  pad = k // 2
  plane = x.shape[0] * out_shape[1] * out_shape[2]
  planes = max(d for d in range(1, out_shape[0] + 1)
               if out_shape[0] % d == 0 and (d == 1 or (d * plane <= _WEIGHT_GRAD_ROWS and d < out_shape[0])))
  xp = jax.lax.pad(x, jnp.zeros((), x.dtype), ((0, 0, 0), (pad, pad, 0)) + ((0, 0, 0),) * 3)  # X only
  return planes, xp, stride * (planes - 1) + k, (planes,) + tuple(out_shape[1:])


def _im2col_dot_fwd(x, w, geometry):
  return _im2col_dot(x, w, geometry), (x, w)


def _im2col_dot_bwd(geometry, res, g):
  x, w = res
  dx = _im2col_bwd(geometry, None, jnp.dot(g, w.T))[0]
  return dx, _im2col_t_dot(x, g, geometry).astype(w.dtype)


_im2col_dot.defvjp(_im2col_dot_fwd, _im2col_dot_bwd)


def _im2col_t_dot(x: jax.Array, g: jax.Array, geometry) -> jax.Array:
  """_im2col(x)^T g, [k^3 C, D], for g [B, X', Y', Z', D], summed over slabs of output planes.

  A slab is the largest proper divisor of X' whose B * planes * Y' * Z' rows stay within
  `_WEIGHT_GRAD_ROWS`; its columns come from the slab's (padded) input planes. Columns of
  at most `_SMALL_COLUMNS_BYTES` are rebuilt whole (XLA then shares them with the forward's).
  """
  k, stride, spatial, out_shape = geometry
  c = x.shape[-1]
  acc_dtype = jnp.promote_types(x.dtype, g.dtype)
  if _columns_fit(x, geometry):
    cols = _im2col(x, geometry)
    return jnp.dot(cols.reshape(-1, cols.shape[-1]).T, g.reshape(-1, g.shape[-1]), preferred_element_type=acc_dtype)
  planes, xp, span, slab_out = _slabs(x, geometry)

  def body(acc, i):
    # the padded input planes that output planes [i * planes, (i + 1) * planes) read
    xs = jax.lax.dynamic_slice_in_dim(xp, i * planes * stride, span, axis=1)
    cols = _slab_columns(xs, k, stride, slab_out)
    gs = jax.lax.dynamic_slice_in_dim(g, i * planes, planes, axis=1)
    return acc + jnp.dot(cols.reshape(-1, cols.shape[-1]).T, gs.reshape(-1, gs.shape[-1]),
                         preferred_element_type=acc_dtype), None

  acc, _ = jax.lax.scan(body, jnp.zeros((k ** 3 * c, g.shape[-1]), acc_dtype),
                        jnp.arange(out_shape[0] // planes))
  return acc


def _slab_columns(xs: jax.Array, k: int, stride: int, out_shape) -> jax.Array:
  """Columns [B, *out_shape, k^3 C] (tap-major) of a slab xs [B, span, Y, Z, C] already padded
  along X (span = stride (out_shape[0] - 1) + k); Y and Z are padded here."""
  pad = k // 2
  zero = jnp.zeros((), xs.dtype)
  xp = jax.lax.pad(xs, zero, ((0, 0, 0), (0, 0, 0)) + ((pad, pad, 0),) * 2 + ((0, 0, 0),))
  return _columns_loop(xp, k, stride, out_shape)


_LOOPED_TAPS = False


@contextlib.contextmanager
def looped_taps():
  """A context in which the convolutions traced sum their k^3 taps in the loop form when
  undifferentiated too (the form the training step always uses): the reference that
  `experiments.benchmark sampler --reference=looped-taps` times. The sums are the same to the bit
  (the same order); a whole program's output to float rounding, as XLA may fuse their consumers
  differently (the paper_w16 sample's joints within 7.7e-7 m). It applies to what is traced
  inside it; a program traced before keeps its form."""
  global _LOOPED_TAPS
  previous, _LOOPED_TAPS = _LOOPED_TAPS, True
  try:
    yield
  finally:
    _LOOPED_TAPS = previous


@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def _shift_sum(y: jax.Array, geometry) -> jax.Array:
  """[B, X, Y, Z, k^3, C] -> [B, X', Y', Z', C]: sum over taps of tap's window of y[..., tap, :].

  Undifferentiated (the sampler's path) the k^3 windows are summed in one fusion that reads y
  once, its sum stored by an optimization barrier (so no consumer repeats the k^3 slices): a
  tiny recipe sample 1.05x faster than with the loop (docs/benchmarks.md).
  Under differentiation the forward is `_shift_sum_loop` (one loop body to compile), so the
  training step's program is the loop's; both sum the taps in the same order (the same bits).
  """
  if _LOOPED_TAPS:
    return _shift_sum_loop(y, geometry)
  k, stride, spatial, out_shape = geometry
  yp, spans = _shift_sum_source(y, geometry)
  acc = None
  for t in range(k ** 3):
    i, j, l = _tap(t, k)
    part = jax.lax.slice(yp, (0, i, j, l, t, 0), (y.shape[0], i + spans[0], j + spans[1], l + spans[2], t + 1,
                                                  y.shape[-1]), (1, stride, stride, stride, 1, 1))[:, :, :, :, 0, :]
    acc = part if acc is None else acc + part
  return jax.lax.optimization_barrier(acc)


def _shift_sum_source(y: jax.Array, geometry):
  """(y padded on X, Y, Z, the spans of the output's windows) of the shift-sum."""
  k, stride, spatial, out_shape = geometry
  pad = k // 2
  yp = jax.lax.pad(y, jnp.zeros((), y.dtype), ((0, 0, 0),) + ((pad, pad, 0),) * 3 + ((0, 0, 0),) * 2)
  return yp, tuple(stride * (n - 1) + 1 for n in out_shape)


def _shift_sum_loop(y: jax.Array, geometry) -> jax.Array:
  """`_shift_sum` in a lax.fori_loop over the k^3 taps, so the sum is stored: as one fusion,
  XLA's CPU backend would fold the k^3 slices into every consumer and keep all of y (k^3
  times the output) alive until the backward pass; and one loop body is one kernel to
  compile, where k^3 static slices are k^3."""
  k, stride, spatial, out_shape = geometry
  yp, spans = _shift_sum_source(y, geometry)

  def body(t, acc):
    i, j, l = _tap(t, k)
    part = jax.lax.dynamic_slice(yp, (0, i, j, l, t, 0), (y.shape[0],) + spans + (1, y.shape[-1]))
    if stride > 1:
      part = jax.lax.slice(part, (0,) * 6, part.shape, (1, stride, stride, stride, 1, 1))
    return acc + part[:, :, :, :, 0, :]

  return jax.lax.fori_loop(0, k ** 3, body, jnp.zeros((y.shape[0],) + tuple(out_shape) + (y.shape[-1],), y.dtype))


def _shift_sum_fwd(y, geometry):
  return _shift_sum_loop(y, geometry), None


def _shift_sum_bwd(geometry, _, g):
  k, spatial = geometry[0], geometry[2]
  gbig = _adjoint_source(g, geometry)

  def body(t, out):
    return jax.lax.dynamic_update_slice(out, _adjoint_window(gbig, t, geometry)[..., None, :], (0, 0, 0, 0, t, 0))

  return (jax.lax.fori_loop(0, k ** 3, body, jnp.zeros((g.shape[0],) + tuple(spatial) + (k ** 3, g.shape[-1]), g.dtype)),)


_shift_sum.defvjp(_shift_sum_fwd, _shift_sum_bwd)


class GroupNormAffine(NamedTuple):
  """A GroupNorm's parameters and settings, for `group_norm` / `conv3d_matmul(norm=...)`.

  scale, bias: f32[C]; num_groups: G (C % G == 0); eps: added to the variance.
  """
  scale: jax.Array
  bias: jax.Array
  num_groups: int
  eps: float


class _GroupNormParams(nn.Module):
  """The 'scale' and 'bias' parameters of `nn.GroupNorm` (same names, shapes, init)."""
  features: int

  @nn.compact
  def __call__(self):
    return (self.param("scale", nn.initializers.ones, (self.features,), jnp.float32),
            self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32))


class GroupNorm(nn.Module):
  """GroupNorm computed in float32 whatever the input dtype; returns `dtype`.

  x: [B, ..., C] with C divisible by num_groups. Statistics over (spatial..., C / groups).
  With `affine_only=True` nothing is computed: the call returns the layer's GroupNormAffine
  (same parameters, 'norm/scale' and 'norm/bias'), for a following op that applies it itself
  (`Conv3d(...)(x, norm=...)`).
  """
  num_groups: int = 8
  epsilon: float = 1e-5
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array, affine_only: bool = False):
    if affine_only:
      _check_groups("GroupNorm", x, self.num_groups)
      scale, bias = _GroupNormParams(x.shape[-1], name="norm")()
      return GroupNormAffine(scale, bias, self.num_groups, self.epsilon)
    y = nn.GroupNorm(num_groups=self.num_groups, epsilon=self.epsilon, dtype=jnp.float32,
                     param_dtype=jnp.float32, use_fast_variance=False,
                     name="norm")(x.astype(jnp.float32))
    return y.astype(self.dtype)


def _check_groups(name: str, x: jax.Array, num_groups: int) -> None:
  if x.ndim < 2 or num_groups < 1 or x.shape[-1] % num_groups:
    raise ValueError(f"{name}: expected x [B, ..., C] with C divisible by num_groups = {num_groups}, "
                     f"got shape {x.shape}")


def _group_stats(x: jax.Array, num_groups: int, eps: float):
  """Per-sample, per-group mean and 1 / sqrt(var + eps) of x [B, ..., C], float32 [B, G] each.

  Two-pass variance (mean of squared deviations), as `nn.GroupNorm(use_fast_variance=False)`.
  """
  b, c = x.shape[0], x.shape[-1]
  xg = x.astype(_stat_dtype(x)).reshape(b, -1, num_groups, c // num_groups)
  mean = jnp.mean(xg, axis=(1, 3))
  var = jnp.mean(jnp.square(xg - mean[:, None, :, None]), axis=(1, 3))
  return mean, jax.lax.rsqrt(var + eps)


def _stat_dtype(x: jax.Array):
  """float32, or float64 for float64 inputs."""
  return jnp.promote_types(x.dtype, jnp.float32)


def _per_channel(v: jax.Array, c: int) -> jax.Array:
  """[B, G] -> [B, C]: each group's value repeated over its C / G channels."""
  return jnp.repeat(v, c // v.shape[-1], axis=-1)


def group_norm(x: jax.Array, norm: GroupNormAffine) -> jax.Array:
  """GroupNorm of x [B, ..., C] with `norm`'s parameters, float32 [B, ..., C] (as `GroupNorm`)."""
  _check_groups("group_norm", x, norm.num_groups)
  b, c = x.shape[0], x.shape[-1]
  mean, rstd = _group_stats(x, norm.num_groups, norm.eps)
  bshape = (b,) + (1,) * (x.ndim - 2) + (c,)
  mul = _per_channel(rstd, c).reshape(bshape) * norm.scale
  return (x.astype(mean.dtype) - _per_channel(mean, c).reshape(bshape)) * mul + norm.bias


def group_norm_dot(x: jax.Array, norm: GroupNormAffine, w: jax.Array) -> jax.Array:
  """GN(x) @ w without materialising GN(x), nor its gradient when x needs none.

  GroupNorm is, per sample b and channel i, the affine map a_bi x + c_bi (a = scale / std of
  i's group, c = bias - mean a), so GN(x) @ w = x @ (a_b * w) + c_b @ w: one batched matrix
  product with per-sample rescaled weights. The backward pass needs only M_b = x_b^T dY_b
  (summed over row blocks, as `_dot`) and s_b = sum of dY_b's rows:
    dw = sum_b a_b * M_b + c_b s_b^T,   da_b = sum_j w * M_b,   dc_b = w s_b,
  from which dscale and dbias follow; dx (the full GroupNorm backward of dY w^T) is computed
  only if x is differentiated (XLA drops it otherwise). The statistics are float32 whatever the
  dtype. Rounding differs from GN-then-product by about eps32 * |mean| / std of a group.

  Args:
    x: [B, ..., C] (float32 or bfloat16: the product's dtype).
    norm: GroupNormAffine with C channels.
    w: [C, D].
  Returns:
    [B, ..., D] in x.dtype.
  """
  _check_groups("group_norm_dot", x, norm.num_groups)
  if w.ndim != 2 or w.shape[0] != x.shape[-1] or norm.scale.shape != (x.shape[-1],):
    raise ValueError(f"group_norm_dot: expected x [B, ..., C], w [C, D], scale [C], got x {x.shape}, "
                     f"w {w.shape}, scale {norm.scale.shape}")
  return _gn_dot(x, norm.scale, norm.bias, w, norm.num_groups, float(norm.eps))


def _gn_fold(scale, bias, mean, rstd, c):
  a = _per_channel(rstd, c) * scale
  return a, bias - _per_channel(mean, c) * a


@functools.partial(jax.custom_vjp, nondiff_argnums=(4, 5))
def _gn_dot(x, scale, bias, w, num_groups, eps):
  return _gn_dot_fwd(x, scale, bias, w, num_groups, eps)[0]


def _gn_dot_fwd(x, scale, bias, w, num_groups, eps):
  b, c, d = x.shape[0], x.shape[-1], w.shape[1]
  mean, rstd = _group_stats(x, num_groups, eps)
  a, off = _gn_fold(scale, bias, mean, rstd, c)
  w32 = w.astype(mean.dtype)
  wa = (a[:, :, None] * w32[None]).astype(w.dtype)
  y = jnp.einsum("bnc,bcd->bnd", x.reshape(b, -1, c), wa)
  y = y + jnp.dot(off, w32).astype(y.dtype)[:, None, :]
  return y.reshape(x.shape[:-1] + (d,)), (x, scale, bias, w, mean, rstd)


def _gn_dot_bwd(num_groups, eps, res, g):
  x, scale, bias, w, mean, rstd = res
  b, c, d = x.shape[0], x.shape[-1], w.shape[1]
  x2, g2 = x.reshape(b, -1, c), g.reshape(b, -1, d)
  f32 = mean.dtype
  m = jax.vmap(lambda xb, gb: _rows_t_dot(xb, gb, f32))(x2, g2)          # [B, C, D]
  s = jnp.sum(g2.astype(f32), axis=1)                                    # [B, D]
  a, off = _gn_fold(scale, bias, mean, rstd, c)
  w32 = w.astype(f32)
  dw = jnp.sum(a[:, :, None] * m + off[:, :, None] * s[:, None, :], axis=0)
  da = jnp.sum(w32[None] * m, axis=-1)                                   # [B, C]
  doff = jnp.dot(s, w32.T)                                               # [B, C]
  mean_c, rstd_c = _per_channel(mean, c), _per_channel(rstd, c)
  dscale = jnp.sum(da * rstd_c - doff * mean_c * rstd_c, axis=0)
  dbias = jnp.sum(doff, axis=0)
  # dx: GroupNorm's backward of dh = dY w^T (dead code unless x is differentiated).
  dh = jnp.einsum("bnd,cd->bnc", g2, w).astype(f32) * scale
  xhat = (x2.astype(f32) - mean_c[:, None]) * rstd_c[:, None]
  grouped = (b, -1, num_groups, c // num_groups)
  m1 = jnp.mean(dh.reshape(grouped), axis=(1, 3))
  m2 = jnp.mean((dh * xhat).reshape(grouped), axis=(1, 3))
  dx = rstd_c[:, None] * (dh - _per_channel(m1, c)[:, None] - xhat * _per_channel(m2, c)[:, None])
  return dx.reshape(x.shape).astype(x.dtype), dscale, dbias, dw.astype(w.dtype)


_gn_dot.defvjp(_gn_dot_fwd, _gn_dot_bwd)


def upsample_nearest(x: jax.Array, factor: int = 2) -> jax.Array:
  """Nearest-neighbour upsampling of [B, X, Y, Z, C] to [B, fX, fY, fZ, C]."""
  for axis in (1, 2, 3):
    x = jnp.repeat(x, factor, axis=axis)
  return x
