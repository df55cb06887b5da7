"""Joint-wise spatial distributions over the grid: Gaussian targets and decoding.

The paper models each joint k at frame t as a distribution P_t^k over the
voxels; the ground truth is an isotropic Gaussian at the joint, sigma = 3 in
voxel units (the official convention: 0.3 m along x and z, 0.15 m along y on
the paper grid), normalised to sum 1 per (t, k). A joint position is decoded
as the expectation E_P[u] (sub-voxel precise, differentiable).

Memory: an isotropic Gaussian on a lattice factorises into three 1-D factors,
P(i, j, l) = f_x(i) f_y(j) f_z(l). `gaussian_factors` returns them; the dense
volume is their outer product, so no coordinate grid is ever materialised and
under `jit` the product fuses into whatever consumes it. Decoding only needs
the three marginals, reductions that fuse likewise.

Border bias: the grid truncates a Gaussian near its faces, which pulls the
decoded expectation inwards. For sigma = 3 the bias is below 0.01 voxel for
joints at least 3 sigma (9 voxels) from every face; see docs/architecture.md
for the measured curve.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from uniinter_jax import _validate
from uniinter_jax.grid import Grid


def _check_grid(grid):
  if not isinstance(grid, Grid):
    raise ValueError(f"grid: expected a uniinter_jax.Grid, got {type(grid).__name__}")


def _sigma_triple(sigma):
  if isinstance(sigma, (tuple, list)):
    if len(sigma) != 3:
      raise ValueError(f"sigma: expected a scalar or 3 values (voxels), got {sigma!r}")
    for s in sigma:
      _validate.check_positive("sigma", s)
    return tuple(sigma)
  _validate.check_positive("sigma", sigma)
  return (sigma,) * 3


def gaussian_factors(joints: jax.Array, grid: Grid, sigma=3.0, *, eps: float = 0.0
                     ) -> tuple[jax.Array, jax.Array, jax.Array]:
  """The separable 1-D factors of the Gaussian heatmap targets.

  Args:
    joints: f32[..., 3] joint positions, world metres in the grid frame.
    grid: the voxel grid.
    sigma: standard deviation in voxels (scalar or per axis (x, y, z)).
    eps: 0 (default): each factor is an exact softmax, so the volume sums to 1
      and stays finite for joints far outside the grid. eps > 0: the official
      formula exp(-d^2 / (2 sigma^2)) / (sum + eps) (official: eps = 1e-8),
      which fades to 0 for joints far outside.
  Returns:
    (f_x f32[..., X], f_y f32[..., Y], f_z f32[..., Z]) whose outer product
    f_x(i) f_y(j) f_z(l) is the heatmap.
  """
  _check_grid(grid)
  _validate.check_rank_tail("joints", joints, (3,))
  _validate.check_finite("joints", joints)
  sig = _sigma_triple(sigma)
  if eps < 0:
    raise ValueError(f"eps: expected >= 0, got {eps}")
  joints = jnp.asarray(joints)
  if not jnp.issubdtype(joints.dtype, jnp.floating):
    joints = joints.astype(jnp.float32)
  coords = grid.world_to_voxel(joints)
  logits = []
  for axis, n in enumerate(grid.shape):
    d = jnp.arange(n, dtype=coords.dtype) - coords[..., axis, None]
    logits.append(-(d * d) / (2.0 * sig[axis] ** 2))
  if eps == 0:
    return tuple(jax.nn.softmax(l, axis=-1) for l in logits)
  gx, gy, gz = (jnp.exp(l) for l in logits)
  norm = jnp.sum(gx, -1) * jnp.sum(gy, -1) * jnp.sum(gz, -1) + eps
  return gx / norm[..., None], gy, gz


def outer3(fx: jax.Array, fy: jax.Array, fz: jax.Array) -> jax.Array:
  """Dense volume f32[..., X, Y, Z] of three 1-D factors f32[..., X], [..., Y], [..., Z]."""
  return fx[..., :, None, None] * fy[..., None, :, None] * fz[..., None, None, :]


def outer3_folded(fx: jax.Array, fy: jax.Array, fz: jax.Array) -> jax.Array:
  """Dense volumes in the denoiser's channels-last ("folded") layout.

  fx f32[B, T, K, X], fy [B, T, K, Y], fz [B, T, K, Z] -> f32[B, X, Y, Z, T * K] with
  channel t * K + k (`models.unet.fold_motion(outer3(fx, fy, fz))`, without a transpose).
  """
  gx, gy, gz = folded_factors(fx, fy, fz)
  return gx * gy * gz


def folded_factors(fx: jax.Array, fy: jax.Array, fz: jax.Array):
  """The factors of `outer3_folded` as broadcastable arrays: (f32[B, X, 1, 1, T*K],
  [B, 1, Y, 1, T*K], [B, 1, 1, Z, T*K]), whose product is the dense folded volume."""
  b, t, k = fx.shape[:3]
  gx, gy, gz = (f.reshape(b, t * k, f.shape[-1]).swapaxes(1, 2) for f in (fx, fy, fz))
  return gx[:, :, None, None, :], gy[:, None, :, None, :], gz[:, None, None, :, :]


def gaussian_heatmap(joints: jax.Array, grid: Grid, sigma=3.0, *, eps: float = 0.0) -> jax.Array:
  """Normalised Gaussian heatmap targets.

  Args:
    joints: f32[T, K, 3] (any leading dims) world metres in the grid frame.
    grid: the voxel grid.
    sigma: standard deviation in voxels (official: 3).
    eps: see `gaussian_factors` (0: exact normalisation; official: 1e-8).
  Returns:
    f32[T, K, X, Y, Z], each (t, k) volume summing to 1 (eps = 0).
  """
  return outer3(*gaussian_factors(joints, grid, sigma, eps=eps))


def valid_mask(joints: jax.Array, grid: Grid) -> jax.Array:
  """bool[T, K]: joints whose continuous voxel coordinates lie in [0, shape - 1].

  The official rule for which targets count in the losses.
  joints: f32[T, K, 3] (any leading dims) world metres in the grid frame.
  """
  _check_grid(grid)
  _validate.check_rank_tail("joints", joints, (3,))
  return grid.contains(joints)


def marginals(heatmap: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
  """The three axis marginals of heatmap f32[..., X, Y, Z]: f32[..., X], [..., Y], [..., Z]."""
  return (jnp.sum(heatmap, axis=(-2, -1)), jnp.sum(heatmap, axis=(-3, -1)),
          jnp.sum(heatmap, axis=(-3, -2)))


def expected_voxel(heatmap: jax.Array, *, normalize: bool = True) -> jax.Array:
  """Expected continuous voxel coordinates E_P[u] of heatmap f32[..., X, Y, Z] -> f32[..., 3].

  normalize: divide by the total mass (exact expectation for any positive
  volume); False is the official code's plain weighted sum, equal for volumes
  that already sum to 1.
  """
  _validate.check_rank_tail("heatmap", heatmap, (None, None, None))
  heatmap = jnp.asarray(heatmap)
  out = []
  for m in marginals(heatmap):
    idx = jnp.arange(m.shape[-1], dtype=m.dtype)
    e = jnp.sum(m * idx, axis=-1)
    if normalize:
      e = e / jnp.sum(m, axis=-1)
    out.append(e)
  return jnp.stack(out, axis=-1)


def decode(heatmap: jax.Array, grid: Grid, *, normalize: bool = True) -> jax.Array:
  """Joint positions as the expectation over each distribution (soft-argmax).

  Args:
    heatmap: f32[T, K, X, Y, Z] (any leading dims) non-negative volumes,
      typically summing to 1 per (t, k).
    grid: the voxel grid.
    normalize: see `expected_voxel`.
  Returns:
    f32[T, K, 3] world metres in the grid frame.
  """
  _check_grid(grid)
  _validate.check_rank_tail("heatmap", heatmap, grid.shape)
  return grid.voxel_to_world(expected_voxel(heatmap, normalize=normalize))


def expected_voxel_channels_last(volume: jax.Array, *, normalize: bool = True) -> jax.Array:
  """`expected_voxel` of volumes stored channels-last: f32[..., X, Y, Z, C] -> f32[..., C, 3].

  Channel c of `volume[..., c]` is one distribution over the voxels (e.g. the Denoiser's
  folded layout, C = T * K with c = t * K + k). Computed as one matrix product over the
  voxels, [X*Y*Z, 4] coordinates-and-ones against the [X*Y*Z, C] volume at full float32
  precision: one pass over the volume, no transpose to [..., C, X, Y, Z] (on the paper grid,
  C = 880, about 0.2 s against 0.5 s for the transpose and `expected_voxel` on XLA:CPU).
  Equal to `expected_voxel(moveaxis(volume, -1, -4))` to float rounding.
  """
  _validate.check_rank_tail("volume", volume, (None, None, None, None))
  volume = jnp.asarray(volume)
  *lead, sx, sy, sz, c = volume.shape
  dtype = jnp.promote_types(volume.dtype, jnp.float32)
  n = sx * sy * sz
  i = jax.lax.iota(jnp.int32, n)
  coords = jnp.stack([i // (sy * sz), (i // sz) % sy, i % sz, jnp.ones_like(i)], axis=1).astype(dtype)
  flat = volume.astype(dtype).reshape(tuple(lead) + (n, c))
  r = jnp.einsum("nw,...nc->...cw", coords, flat, precision=jax.lax.Precision.HIGHEST)
  return r[..., :3] / r[..., 3:] if normalize else r[..., :3]


def decode_channels_last(volume: jax.Array, grid: Grid, *, normalize: bool = True) -> jax.Array:
  """`decode` of channels-last volumes: f32[..., X, Y, Z, C] -> f32[..., C, 3] world metres in
  the grid frame (`expected_voxel_channels_last`, then `grid.voxel_to_world`)."""
  _check_grid(grid)
  _validate.check_rank_tail("volume", volume, tuple(grid.shape) + (None,))
  return grid.voxel_to_world(expected_voxel_channels_last(volume, normalize=normalize))


def softmax_volume(logits: jax.Array) -> jax.Array:
  """Softmax over the last three (voxel) axes of f32[..., X, Y, Z] (computed in float32)."""
  _validate.check_rank_tail("logits", logits, (None, None, None))
  logits = jnp.asarray(logits)
  x = logits.astype(jnp.promote_types(logits.dtype, jnp.float32))
  lse = jax.nn.logsumexp(x, axis=(-3, -2, -1), keepdims=True)
  return jnp.exp(x - lse)


def decode_logits(logits: jax.Array, grid: Grid) -> jax.Array:
  """Softmax over the voxels per (t, k), then `decode`.

  logits: f32[T, K, X, Y, Z] (any leading dims) -> f32[T, K, 3] world metres.
  """
  _check_grid(grid)
  _validate.check_rank_tail("logits", logits, grid.shape)
  return decode(softmax_volume(logits), grid, normalize=False)
