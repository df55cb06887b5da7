"""The Unified Interactive Volume (UIV): per-frame semantic occupancy grids.

Channels (the official code's order): 0 = other human, 1 = object, 2 = scene.
The subject's own body is never part of its condition.

Occupancy protocol (the official code's, reproduced exactly):
- points only: a point marks the voxel `round((p - min_bound) / voxel_size)`
  (numpy rounding, half to even);
- points outside the grid are dropped: the UIV only covers the grid's volume
  (this is the protocol, not an error; NaN points are rejected when called
  eagerly and, under `jit` where no error can be raised, are dropped like
  out-of-grid points);
- one type per voxel: a voxel hit by several entity types keeps the one with
  the highest priority, scene > object > human (the official loaders write
  humans, then objects, then the scene, and later writes overwrite).
  `exclusive=False` gives a multi-hot volume instead (a deviation, off by default).
"""
from __future__ import annotations

from typing import Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np

from uniinter_jax import _validate
from uniinter_jax.grid import Grid

HUMAN, OBJECT, SCENE = 0, 1, 2
NUM_CHANNELS = 3
CHANNEL_NAMES = ("human", "object", "scene")

ArrayOrList = Union[jax.Array, np.ndarray, Sequence]


def _check_points_finite(name, points, mask):
  if _validate.is_concrete(points) and (mask is None or _validate.is_concrete(mask)):
    arr = np.asarray(points)
    if mask is not None:
      arr = arr[np.broadcast_to(np.asarray(mask, bool), arr.shape[:-1])]
    _validate.check_finite(name, arr)


def voxelize(points: jax.Array, grid: Grid, mask: jax.Array | None = None, *,
             dtype=jnp.float32) -> jax.Array:
  """Occupancy of a padded point set.

  Args:
    points: f32[..., N, 3] world metres in the grid frame; leading dims (e.g.
      frames) give one volume each.
    grid: the voxel grid.
    mask: optional bool[..., N]; False marks padding.
  Returns:
    f32[..., X, Y, Z] with 1 where at least one valid point falls, else 0.
    Out-of-grid points are dropped (the official protocol).
  """
  if not isinstance(grid, Grid):
    raise ValueError(f"grid: expected a uniinter_jax.Grid, got {type(grid).__name__}")
  _validate.check_rank_tail("points", points, (None, 3))
  points = jnp.asarray(points)
  lead = points.shape[:-2]
  if mask is not None:
    mask = _validate.check_mask("mask", mask, points.shape[:-1])
  _check_points_finite("points", points, mask)
  index, inside = grid.voxel_index(points)
  if mask is not None:
    inside = inside & mask
  X, Y, Z = grid.shape
  flat = (index[..., 0] * Y + index[..., 1]) * Z + index[..., 2]
  num_lead = int(np.prod(lead)) if lead else 1
  offset = (jnp.arange(num_lead, dtype=jnp.int32) * grid.num_voxels).reshape(lead + (1,)) if lead else 0
  total = num_lead * grid.num_voxels
  flat = jnp.where(inside, flat + offset, total)  # `total` is out of range: dropped
  occ = jnp.zeros((total,), dtype).at[flat.reshape(-1)].set(1, mode="drop")
  return occ.reshape(lead + grid.shape)


def _rotation_matrices(rotation: jax.Array) -> jax.Array:
  rotation = jnp.asarray(rotation)
  if rotation.shape[-2:] == (3, 3):
    return rotation
  if rotation.shape[-1] == 4:  # unit quaternion (w, x, y, z)
    q = rotation / jnp.linalg.norm(rotation, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
  raise ValueError(
      f"rotation: expected f32[T, 3, 3] matrices or f32[T, 4] quaternions (w, x, y, z), got {rotation.shape}")


def pose_points(rest_points: jax.Array, rotation: jax.Array, translation: jax.Array,
                scale: jax.Array | float | None = None) -> jax.Array:
  """Rigid (optionally scaled) object motion: p_t = scale_t * R_t @ p + trans_t.

  This is the OMOMO / FullBodyManipulation convention (obj_scale, obj_rot_mat,
  obj_trans applied to the rest-pose mesh vertices).

  Args:
    rest_points: f32[N, 3] rest-pose points (metres).
    rotation: f32[T, 3, 3] rotation matrices or f32[T, 4] quaternions (w, x, y, z).
    translation: f32[T, 3] metres.
    scale: None, a scalar, or f32[T].
  Returns:
    f32[T, N, 3] posed points.
  """
  _validate.check_rank_tail("rest_points", rest_points, (None, 3), rank=2)
  rot = _rotation_matrices(rotation)
  if rot.ndim != 3:
    raise ValueError(f"rotation: expected f32[T, 3, 3] or f32[T, 4], got {jnp.shape(rotation)}")
  T = rot.shape[0]
  _validate.check_rank_tail("translation", translation, (3,), rank=2)
  if np.shape(translation)[0] != T:
    raise ValueError(f"translation: expected shape ({T}, 3) to match rotation, got {np.shape(translation)}")
  posed = jnp.einsum("tij,nj->tni", rot, jnp.asarray(rest_points))
  if scale is not None:
    scale = jnp.asarray(scale, posed.dtype)
    if scale.ndim == 0:
      posed = posed * scale
    elif scale.shape == (T,):
      posed = posed * scale[:, None, None]
    else:
      raise ValueError(f"scale: expected a scalar or shape ({T},), got {scale.shape}")
  return posed + jnp.asarray(translation, posed.dtype)[:, None, :]


def _as_list(name, value, mask):
  """Normalises an entity argument (array or sequence of arrays) and its masks."""
  if value is None:
    if mask is not None:
      raise ValueError(f"{name}_mask: given without {name}")
    return [], []
  if isinstance(value, (list, tuple)):
    values = list(value)
    if mask is None:
      masks = [None] * len(values)
    elif isinstance(mask, (list, tuple)):
      masks = list(mask)
    else:
      raise ValueError(f"{name}_mask: expected a sequence of {len(values)} masks (or None) to match {name}")
    if len(masks) != len(values):
      raise ValueError(f"{name}_mask: expected {len(values)} masks to match {name}, got {len(masks)}")
  else:
    values, masks = [value], [mask]
  return values, masks


def _entity_occupancy(name, values, masks, grid, num_frames, allow_static, dtype):
  """bool occupancy [T or 1, X, Y, Z] of one channel, or None without entities."""
  per_frame, static = [], []
  for i, (pts, m) in enumerate(zip(values, masks)):
    label = f"{name}[{i}]" if len(values) > 1 else name
    shape = np.shape(pts)
    if len(shape) == 3 and shape[-1] == 3:
      if shape[0] != num_frames:
        raise ValueError(f"{label}: expected {num_frames} frames (shape ({num_frames}, N, 3)), got {shape}")
      per_frame.append((label, pts, m))
    elif len(shape) == 2 and shape[-1] == 3 and allow_static:
      static.append((label, pts, m))
    else:
      want = "(T, N, 3) per frame or (N, 3) static" if allow_static else "(T, N, 3)"
      raise ValueError(f"{label}: expected shape {want}, got {shape}")
  occ = None
  for label, pts, m in per_frame:
    if m is not None:
      m = _validate.check_mask(f"{label} mask", m, np.shape(pts)[:-1])
    _check_points_finite(label, pts, m)
    o = voxelize(pts, grid, m, dtype=dtype) > 0
    occ = o if occ is None else occ | o
  for label, pts, m in static:
    if m is not None:
      m = _validate.check_mask(f"{label} mask", m, np.shape(pts)[:-1])
    _check_points_finite(label, pts, m)
    o = (voxelize(pts, grid, m, dtype=dtype) > 0)[None]
    occ = o if occ is None else occ | o
  return occ


def build_uiv(grid: Grid, human: ArrayOrList | None = None, object: ArrayOrList | None = None,  # noqa: A002
              scene: ArrayOrList | None = None, *, human_mask=None, object_mask=None, scene_mask=None,
              num_frames: int | None = None, exclusive: bool = True, dtype=jnp.float32) -> jax.Array:
  """Composes interacting entities into a UIV.

  Each entity argument is one array or a sequence of arrays (several entities
  of one type, e.g. two objects, for compound interactions), each with an
  optional bool mask of its leading shape marking valid points:
  - human: f32[T, N, 3] body points of other humans per frame;
  - object: f32[T, N, 3] object points per frame (see `pose_points`);
  - scene: f32[N, 3] static scene points (broadcast to every frame) or
    f32[T, N, 3] dynamic scene points.
  All in metres in the grid frame.

  Args:
    grid: the voxel grid.
    num_frames: T; required only when no per-frame entity is given.
    exclusive: one type per voxel, scene over object over human (the official
      rule); False keeps every type (multi-hot).
  Returns:
    f32[T, X, Y, Z, 3] one-hot (or multi-hot) occupancy; channels human, object, scene.
  """
  if not isinstance(grid, Grid):
    raise ValueError(f"grid: expected a uniinter_jax.Grid, got {type(grid).__name__}")
  entities = {}
  for name, value, mask in (("human", human, human_mask), ("object", object, object_mask),
                            ("scene", scene, scene_mask)):
    entities[name] = _as_list(name, value, mask)
  frames = set()
  for name, (values, _) in entities.items():
    for v in values:
      s = np.shape(v)
      if len(s) == 3:
        frames.add(s[0])
  if num_frames is None:
    if not frames:
      raise ValueError("num_frames: required when no per-frame entity (f32[T, N, 3]) is given")
    if len(frames) > 1:
      raise ValueError(f"human/object/scene: per-frame entities disagree on the number of frames: {sorted(frames)}")
    num_frames = frames.pop()
  elif int(num_frames) < 1:
    raise ValueError(f"num_frames: expected >= 1, got {num_frames}")
  num_frames = int(num_frames)
  occ = {}
  for name in CHANNEL_NAMES:
    values, masks = entities[name]
    occ[name] = _entity_occupancy(name, values, masks, grid, num_frames, name == "scene", dtype)
  full = (num_frames,) + grid.shape
  zero = jnp.zeros((1,) + grid.shape, bool)
  h = occ["human"] if occ["human"] is not None else zero
  o = occ["object"] if occ["object"] is not None else zero
  s = occ["scene"] if occ["scene"] is not None else zero
  if exclusive:
    o = o & ~s
    h = h & ~s & ~o
  channels = [jnp.broadcast_to(c, full) for c in (h, o, s)]
  return jnp.stack(channels, axis=-1).astype(dtype)
