"""The built-in body surrogate used when no SMPL / SMPL-X model file is given.

Points on capsules around the 21 bones of the SMPL-22 skeleton (the same
surrogate the synthetic benchmark uses for the other human, `body_points`);
every point has a fixed bone, position along it and angle around it, so the
cloud moves rigidly with the bones. Host-side numpy (it draws random
assignments from `seed`).
"""
from __future__ import annotations

import numpy as np

from uniinter_jax import _validate
from uniinter_jax import skeleton as sk


# Capsule radius (metres) of each bone (bone n - 1 ends at joint n).
BONE_RADIUS = np.array([
    0.09, 0.09, 0.11,  # pelvis -> hips, spine1
    0.075, 0.075, 0.11,  # thighs, spine2
    0.055, 0.055, 0.12,  # shins, spine3
    0.045, 0.045, 0.06,  # feet, neck
    0.06, 0.06, 0.10,  # collars, head
    0.05, 0.05, 0.045, 0.045, 0.035, 0.035,  # upper arms (collar->shoulder), upper arms, forearms
])


def body_points(joints: np.ndarray, num_points: int, rng: np.random.Generator) -> np.ndarray:
  """Points on capsules around the bones: a human-body surrogate.

  Every point has a fixed bone, position along it and angle around it, so the
  cloud moves rigidly with the bones (the angle is measured in a frame built
  from the bone and the body's hip axis).

  Args:
    joints: f[T, 22, 3] joint positions, metres.
    num_points: N.
    rng: numpy Generator (consumed for the per-point assignment).
  Returns:
    f32[T, N, 3] metres.
  """
  j = np.asarray(joints, np.float64)
  par = np.asarray(sk.BONE_PARENTS)
  chi = np.asarray(sk.BONE_CHILDREN)
  a, b = j[:, par], j[:, chi]  # [T, 21, 3]
  length = np.linalg.norm(b[0] - a[0], axis=-1) + 1e-3
  area = BONE_RADIUS * (length + BONE_RADIUS)
  bone = rng.choice(len(par), size=num_points, p=area / area.sum())
  r = BONE_RADIUS[bone]
  t = rng.uniform(-0.5, 0.5, num_points) * r / length[bone] + rng.uniform(0.0, 1.0, num_points)
  theta = rng.uniform(0.0, 2.0 * np.pi, num_points)
  head = bone == (sk.HEAD - 1)
  t[head] = rng.uniform(0.6, 1.6, head.sum())  # the head capsule reaches above the head joint
  # each bone's frame (u along it, e1 and e2 around it) per frame, then gathered per point: the
  # same values as forming them per point, at 21 bones' cost instead of N points'
  d = b - a  # [T, 21, 3]
  u = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
  lat = j[:, sk.LEFT_HIP] - j[:, sk.RIGHT_HIP]
  lat /= np.linalg.norm(lat, axis=-1, keepdims=True)
  up = np.array([0.0, 1.0, 0.0])
  fwd = np.cross(lat, up)
  e1 = np.cross(u, lat[:, None])
  alt = np.cross(u, fwd[:, None])
  n1 = np.linalg.norm(e1, axis=-1, keepdims=True)
  e1 = np.where(n1 > 0.2, e1, alt)
  e1 /= np.maximum(np.linalg.norm(e1, axis=-1, keepdims=True), 1e-9)
  e2 = np.cross(u, e1)
  pts = a[:, bone] + t[None, :, None] * d[:, bone] + r[None, :, None] * (
      np.cos(theta)[None, :, None] * e1[:, bone] + np.sin(theta)[None, :, None] * e2[:, bone])
  return pts.astype(np.float32)


def surrogate_points(joints: np.ndarray, num_points: int, seed: int = 0) -> np.ndarray:
  """Capsule-surrogate body surface points that follow `joints`.

  Args:
    joints: f[T, 22, 3] joint positions in metres (y up), SMPL-22 order.
    num_points: N >= 1, points per frame.
    seed: the per-point assignment (bone, position, angle) is a pure function
      of it; the same seed gives corresponding points across calls.
  Returns:
    f32[T, N, 3] metres.
  Raises:
    ValueError naming the argument for a wrong shape or a bad `num_points`.
  """
  _validate.check_rank_tail("joints", joints, (sk.NUM_JOINTS, 3), rank=3)
  _validate.check_finite("joints", joints)
  if int(num_points) != num_points or num_points < 1:
    raise ValueError(f"num_points: expected an integer >= 1, got {num_points!r}")
  return body_points(np.asarray(joints), int(num_points), np.random.default_rng(seed))
