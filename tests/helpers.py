"""Test helpers: rotations and skeleton motion (imported as `helpers`)."""
from __future__ import annotations

import numpy as np

from uniinter_jax import skeleton


def random_rotation(rng: np.random.Generator) -> np.ndarray:
  q = rng.normal(size=4)
  q /= np.linalg.norm(q)
  w, x, y, z = q
  return np.array([
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ])


def yaw(theta: float) -> np.ndarray:
  """Rotation about +y by `theta` radians (the official augmentation's matrix)."""
  c, s = np.cos(theta), np.sin(theta)
  return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def walking_sequence(num_frames: int = 8, seed: int = 0) -> np.ndarray:
  """f32[T, 22, 3]: the rest pose translated along a path with small joint jitter,
  expressed in its grid frame (first-frame pelvis at the origin)."""
  rng = np.random.default_rng(seed)
  rest = skeleton.rest_pose()
  t = np.arange(num_frames)[:, None, None]
  path = np.concatenate([0.03 * t, 0.0 * t, 0.02 * t], -1)
  seq = rest[None] + path + 0.01 * rng.normal(size=(num_frames, 22, 3))
  return (seq - seq[0, 0]).astype(np.float32)
