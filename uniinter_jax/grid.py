"""The voxel grid of the Unified Interactive Volume and its coordinate maps.

Conventions (those of the official Uni-Inter code):
- y is up; arrays are ordered (X, Y, Z) and the UIV is (T, X, Y, Z, C).
- Voxel index i along an axis sits at `min_bound + i * voxel_size` (its centre).
- `world_to_voxel` gives continuous voxel coordinates `(p - min_bound) / voxel_size`;
  occupancy uses `round` of them (half to even, as numpy's `round`).
- A sequence is expressed in its grid frame: world coordinates minus the
  subject's first-frame pelvis, so that pelvis sits at index `shape // 2`
  ((24, 24, 24) for the paper grid).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from uniinter_jax import _validate


def _triple(name: str, value, kind) -> tuple:
  try:
    t = tuple(kind(v) for v in np.asarray(value, dtype=np.float64 if kind is float else np.int64).reshape(-1))
  except (TypeError, ValueError) as e:
    raise ValueError(f"{name}: expected 3 numbers, got {value!r}") from e
  if len(t) != 3:
    raise ValueError(f"{name}: expected 3 numbers, got {len(t)}: {value!r}")
  return t


@dataclasses.dataclass(frozen=True)
class Grid:
  """An axis-aligned voxel grid; frozen and hashable (a valid static jit argument).

  Attributes:
    shape: (X, Y, Z) number of voxels per axis.
    voxel_size: (3,) voxel edge lengths in metres.
    min_bound: (3,) world position (metres, grid frame) of voxel (0, 0, 0)'s centre.
  """
  shape: tuple[int, int, int]
  voxel_size: tuple[float, float, float]
  min_bound: tuple[float, float, float]

  def __post_init__(self):
    shape = _triple("shape", self.shape, int)
    voxel_size = _triple("voxel_size", self.voxel_size, float)
    min_bound = _triple("min_bound", self.min_bound, float)
    if any(s < 1 for s in shape):
      raise ValueError(f"shape: expected 3 positive sizes, got {shape}")
    if any(not np.isfinite(v) or v <= 0 for v in voxel_size):
      raise ValueError(f"voxel_size: expected 3 finite sizes > 0 (metres), got {voxel_size}")
    if any(not np.isfinite(v) for v in min_bound):
      raise ValueError(f"min_bound: expected 3 finite numbers (metres), got {min_bound}")
    object.__setattr__(self, "shape", shape)
    object.__setattr__(self, "voxel_size", voxel_size)
    object.__setattr__(self, "min_bound", min_bound)

  # -- constructors ---------------------------------------------------------
  @classmethod
  def centered(cls, shape=(48, 48, 48), voxel_size=(0.10, 0.05, 0.10)) -> "Grid":
    """A grid whose index `shape // 2` is the origin: min_bound = -(shape / 2) * voxel_size."""
    shape = _triple("shape", shape, int)
    voxel_size = _triple("voxel_size", voxel_size, float)
    # Rounded to 12 decimals so the paper's bound reads -2.4, not -2.4000000000000004.
    return cls(shape, voxel_size, tuple(round(-(s / 2.0) * v, 12) for s, v in zip(shape, voxel_size)))

  @classmethod
  def paper(cls) -> "Grid":
    """The paper's grid: 48^3, voxels (0.10, 0.05, 0.10) m, min_bound (-2.4, -1.2, -2.4) m.

    It spans 4.8 m x 2.4 m x 4.8 m (x, y up, z) around the subject's first-frame pelvis.
    """
    return cls.centered((48, 48, 48), (0.10, 0.05, 0.10))

  @classmethod
  def like_paper(cls, size: int) -> "Grid":
    """A `size`^3 grid spanning the paper's physical extent (for tiny/small models).

    Voxels are the paper's 4.8 x 2.4 x 4.8 m extent over `size` (rounded to 12 decimals,
    so `like_paper(48) == paper()`); the origin sits at index `size // 2` (`centered`).
    """
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
      raise ValueError(f"size: expected a positive integer, got {size!r}")
    extent = cls.paper().extent
    return cls.centered((int(size),) * 3, tuple(round(e / int(size), 12) for e in extent))

  # -- properties -----------------------------------------------------------
  @property
  def num_voxels(self) -> int:
    return int(np.prod(self.shape))

  @property
  def extent(self) -> tuple[float, float, float]:
    """Physical size (metres) covered by the voxels: shape * voxel_size."""
    return tuple(s * v for s, v in zip(self.shape, self.voxel_size))

  def voxel_size_array(self, dtype=jnp.float32) -> jax.Array:
    return jnp.asarray(self.voxel_size, dtype)

  def min_bound_array(self, dtype=jnp.float32) -> jax.Array:
    return jnp.asarray(self.min_bound, dtype)

  def shape_array(self, dtype=jnp.float32) -> jax.Array:
    return jnp.asarray(self.shape, dtype)

  # -- coordinate maps --------------------------------------------------------
  def world_to_voxel(self, points: jax.Array) -> jax.Array:
    """Continuous voxel coordinates of world points: f32[..., 3] metres -> f32[..., 3] voxels."""
    _validate.check_rank_tail("points", points, (3,))
    points = jnp.asarray(points)
    dtype = points.dtype if jnp.issubdtype(points.dtype, jnp.floating) else jnp.float32
    return (points - self.min_bound_array(dtype)) / self.voxel_size_array(dtype)

  def voxel_to_world(self, coords: jax.Array) -> jax.Array:
    """World points of continuous voxel coordinates: f32[..., 3] voxels -> f32[..., 3] metres."""
    _validate.check_rank_tail("coords", coords, (3,))
    coords = jnp.asarray(coords)
    dtype = coords.dtype if jnp.issubdtype(coords.dtype, jnp.floating) else jnp.float32
    return coords * self.voxel_size_array(dtype) + self.min_bound_array(dtype)

  def contains(self, points: jax.Array) -> jax.Array:
    """bool[...]: world points f32[..., 3] whose voxel coordinates lie in [0, shape - 1].

    This is the official validity rule for joint targets (continuous
    coordinates, all three inside [0, 47] for the paper grid).
    """
    c = self.world_to_voxel(points)
    upper = self.shape_array(c.dtype) - 1
    return jnp.all((c >= 0) & (c <= upper), axis=-1)

  def voxel_index(self, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Nearest voxel of each point (the occupancy rule).

    Args:
      points: f32[..., 3] world metres.
    Returns:
      (index int32[..., 3], inside bool[...]): index = round((p - min_bound) /
      voxel_size) (half to even), inside = 0 <= index < shape on every axis and
      the point is finite. Indices of points outside are meaningless.
    """
    c = self.world_to_voxel(points)
    finite = jnp.all(jnp.isfinite(c), axis=-1)
    r = jnp.round(jnp.where(jnp.isfinite(c), c, -1.0))
    upper = self.shape_array(r.dtype)
    inside = finite & jnp.all((r >= 0) & (r < upper), axis=-1)
    return jnp.where(inside[..., None], r, 0).astype(jnp.int32), inside


def sequence_origin(joints: jax.Array, pelvis: int = 0) -> jax.Array:
  """The grid frame's origin for a sequence: the subject's first-frame pelvis.

  Args:
    joints: f32[T, K, 3] subject joints, world metres.
    pelvis: index of the root joint.
  Returns:
    f32[3]; subtract it from every entity (`to_grid_frame`) so the pelvis sits
    at index `shape // 2` of a centered grid (the official code's frame).
  """
  _validate.check_rank_tail("joints", joints, (None, None, 3), rank=3)
  return jnp.asarray(joints)[0, pelvis, :]


def to_grid_frame(points: jax.Array, origin: jax.Array) -> jax.Array:
  """points f32[..., 3] world metres -> grid frame (points - origin), f32[..., 3]."""
  _validate.check_rank_tail("points", points, (3,))
  _validate.check_rank_tail("origin", origin, (3,), rank=1)
  return jnp.asarray(points) - jnp.asarray(origin)
