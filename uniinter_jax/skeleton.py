"""The SMPL 22-joint skeleton: names, kinematic tree, bones, named joints.

Frame: y up, metres; an SMPL body in its rest pose faces +z with its left side
at +x. Joint order is SMPL's (the first 22 joints of SMPL / SMPL-X), as used by
HumanML3D, OMOMO, TRUMANS and the official Uni-Inter code.

Bones follow the paper (Eq. L_sk): the n-th bone vector is
`s_n = j_parent(n) - j_child(n)`, one per non-root joint, in joint order
(bone n - 1 ends at joint n). The official code uses the opposite sign
(child - parent); every loss on bones is invariant to that sign.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from uniinter_jax import _validate

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee",
    "spine2", "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot",
    "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)
NUM_JOINTS: int = len(JOINT_NAMES)
JOINT_INDEX: dict[str, int] = {n: i for i, n in enumerate(JOINT_NAMES)}

# Parent of each joint; -1 for the root (pelvis).
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)

# The 21 bones as (parent, child) pairs; bone n - 1 ends at joint n.
BONES: tuple[tuple[int, int], ...] = tuple((PARENTS[c], c) for c in range(1, NUM_JOINTS))
NUM_BONES: int = len(BONES)
BONE_PARENTS: tuple[int, ...] = tuple(p for p, _ in BONES)
BONE_CHILDREN: tuple[int, ...] = tuple(c for _, c in BONES)

# Named indices.
PELVIS = 0
LEFT_HIP, RIGHT_HIP = 1, 2
SPINE1, SPINE2, SPINE3 = 3, 6, 9
LEFT_KNEE, RIGHT_KNEE = 4, 5
LEFT_ANKLE, RIGHT_ANKLE = 7, 8
LEFT_FOOT, RIGHT_FOOT = 10, 11  # the toe joints of the peers' foot-sliding metric
LEFT_TOE, RIGHT_TOE = LEFT_FOOT, RIGHT_FOOT
NECK, HEAD = 12, 15
LEFT_COLLAR, RIGHT_COLLAR = 13, 14
LEFT_SHOULDER, RIGHT_SHOULDER = 16, 17
LEFT_ELBOW, RIGHT_ELBOW = 18, 19
LEFT_WRIST, RIGHT_WRIST = 20, 21
HIPS = (LEFT_HIP, RIGHT_HIP)
ANKLES = (LEFT_ANKLE, RIGHT_ANKLE)
FEET = (LEFT_FOOT, RIGHT_FOOT)
TOES = FEET
WRISTS = (LEFT_WRIST, RIGHT_WRIST)
HANDS = WRISTS  # the 22-joint skeleton has no finger joints: wrists stand for hands

# Left/right mirror permutation: joints[MIRROR] swaps every left joint with its
# right counterpart (an involution). Equal to the official code's `mirror_flip`.
MIRROR: tuple[int, ...] = tuple(
    JOINT_INDEX[n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")]
    for n in JOINT_NAMES)

# Rest-pose offsets of each joint from its parent (metres, y up, facing +z),
# close to the SMPL neutral body's joint positions; the root's offset is zero.
REST_OFFSETS: np.ndarray = np.array([
    [0.0, 0.0, 0.0],
    [0.0695, -0.0914, -0.0068], [-0.0677, -0.0905, -0.0043], [-0.0025, 0.1089, -0.0267],
    [0.0343, -0.3752, -0.0045], [-0.0383, -0.3826, -0.0089], [0.0055, 0.1352, 0.0011],
    [-0.0136, -0.3980, -0.0437], [0.0158, -0.3984, -0.0423], [0.0015, 0.0529, 0.0254],
    [0.0264, -0.0558, 0.1193], [-0.0254, -0.0481, 0.1233], [-0.0028, 0.2139, -0.0429],
    [0.0788, 0.1217, -0.0341], [-0.0818, 0.1188, -0.0386], [0.0052, 0.0650, 0.0513],
    [0.0910, 0.0305, -0.0089], [-0.0960, 0.0326, -0.0091], [0.2596, -0.0128, -0.0275],
    [-0.2537, -0.0134, -0.0215], [0.2493, 0.0090, -0.0012], [-0.2553, 0.0078, -0.0056],
], dtype=np.float32)


def rest_pose(pelvis_height: float | None = None) -> np.ndarray:
  """Rest-pose (T-pose) joint positions f32[22, 3] in metres.

  Args:
    pelvis_height: height of the pelvis above the floor y = 0; by default the
      height at which the lower of the two toe joints touches the floor.
  """
  joints = np.zeros((NUM_JOINTS, 3), np.float32)
  for j in range(1, NUM_JOINTS):
    joints[j] = joints[PARENTS[j]] + REST_OFFSETS[j]
  if pelvis_height is None:
    pelvis_height = -float(joints[list(FEET), 1].min())
  joints[:, 1] += pelvis_height
  return joints


def _check_joints(name: str, joints) -> None:
  _validate.check_rank_tail(name, joints, (NUM_JOINTS, 3))


def bone_vectors(joints: jax.Array) -> jax.Array:
  """Bone vectors `s_n = j_parent(n) - j_child(n)` (the paper's convention).

  Args:
    joints: f32[..., 22, 3] joint positions (any unit, any leading dims).
  Returns:
    f32[..., 21, 3]; row n - 1 is the bone ending at joint n.
  """
  _check_joints("joints", joints)
  joints = jnp.asarray(joints)
  return joints[..., BONE_PARENTS, :] - joints[..., BONE_CHILDREN, :]


def bone_lengths(joints: jax.Array) -> jax.Array:
  """Bone lengths f32[..., 21] of `joints` f32[..., 22, 3] (same unit)."""
  return jnp.linalg.norm(bone_vectors(joints), axis=-1)


def safe_normalize(v: jax.Array, eps: float = 1e-8) -> jax.Array:
  """v / |v| along the last axis, 0 for a zero vector, with finite gradients."""
  sq = jnp.sum(v * v, axis=-1, keepdims=True)
  safe = jnp.where(sq > eps * eps, sq, 1.0)
  return jnp.where(sq > eps * eps, v * jax.lax.rsqrt(safe), 0.0)


def heading(joints: jax.Array, frame: int = 0) -> jax.Array:
  """First-frame orientation d0 of the paper: normalised(s_lhip) x normalised(s_rhip).

  `s_lhip = pelvis - left_hip` and `s_rhip = pelvis - right_hip` (the paper's
  bone convention; the official code's `(lhip - pelvis) x (rhip - pelvis)` is
  the same vector). The result is normalised to unit length (zero when the hip
  bones are parallel). For an SMPL body facing +z, y up, d0 points to -z: it is
  the pelvis plane's normal, a direction to supervise, not a facing vector.

  Args:
    joints: f32[..., T, 22, 3] (or f32[..., 22, 3] with `frame=None`).
    frame: which frame to take; None when `joints` has no frame axis.
  Returns:
    f32[..., 3] unit vector.
  """
  _check_joints("joints", joints)
  joints = jnp.asarray(joints)
  if frame is not None:
    if joints.ndim < 3:
      raise ValueError(f"joints: expected shape [..., T, 22, 3] when frame={frame}, got {joints.shape}")
    joints = joints[..., frame, :, :]
  s_l = safe_normalize(joints[..., PELVIS, :] - joints[..., LEFT_HIP, :])
  s_r = safe_normalize(joints[..., PELVIS, :] - joints[..., RIGHT_HIP, :])
  return safe_normalize(jnp.cross(s_l, s_r))


def left_right_axis(joints) -> np.ndarray:
  """The body's left-pointing axis f64[..., 3] of joints f[..., 22, 3] (numpy): (left hip -
  right hip) + (left shoulder - right shoulder), HumanML3D's rule; its floor normal
  cross(axis, +y) is the facing direction (an SMPL rest body: left at +x, facing +z)."""
  j = np.asarray(joints, np.float64)
  return (j[..., LEFT_HIP, :] - j[..., RIGHT_HIP, :]) + (j[..., LEFT_SHOULDER, :] - j[..., RIGHT_SHOULDER, :])


def mirror(joints: jax.Array) -> jax.Array:
  """Swaps left and right joint labels: joints f32[..., 22, C] -> same shape.

  Only the labels are permuted; no coordinate is negated (the official loaders
  use exactly this permutation for data whose left/right labels are swapped).
  """
  _validate.check_rank_tail("joints", joints, (NUM_JOINTS, None))
  return jnp.asarray(joints)[..., MIRROR, :]
