from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_rotation, walking_sequence, yaw

from uniinter_jax import skeleton as sk


def test_tree_is_consistent():
  assert len(sk.JOINT_NAMES) == len(sk.PARENTS) == 22
  assert sk.PARENTS[0] == -1
  assert all(0 <= p < c for c, p in enumerate(sk.PARENTS) if c > 0)  # parents come first
  assert len(sk.BONES) == sk.NUM_BONES == 21
  assert sk.BONE_CHILDREN == tuple(range(1, 22))
  assert sk.JOINT_NAMES[sk.LEFT_WRIST] == "left_wrist" and sk.JOINT_NAMES[sk.RIGHT_FOOT] == "right_foot"
  assert sk.JOINT_NAMES[sk.LEFT_ANKLE] == "left_ankle" and sk.JOINT_NAMES[sk.HEAD] == "head"


def test_mirror_is_an_involution_swapping_sides():
  m = np.array(sk.MIRROR)
  np.testing.assert_array_equal(m[m], np.arange(22))
  for i, j in enumerate(m):
    a, b = sk.JOINT_NAMES[i], sk.JOINT_NAMES[j]
    if a.startswith("left_"):
      assert b == "right_" + a[5:]
    elif a.startswith("right_"):
      assert b == "left_" + a[6:]
    else:
      assert a == b
  # The official loaders' permutation.
  assert sk.MIRROR == (0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20)
  j = walking_sequence(3)
  np.testing.assert_array_equal(sk.mirror(sk.mirror(j)), j)
  np.testing.assert_array_equal(sk.mirror(j)[:, sk.LEFT_HIP], j[:, sk.RIGHT_HIP])


def test_rest_pose_has_human_proportions():
  rest = sk.rest_pose()
  assert rest.shape == (22, 3)
  assert abs(rest[list(sk.FEET), 1].min()) < 1e-6  # on the floor
  height = rest[sk.HEAD, 1] - rest[list(sk.FEET), 1].min()
  assert 1.4 < height < 1.8
  assert rest[sk.LEFT_HIP, 0] > 0 > rest[sk.RIGHT_HIP, 0]  # left side at +x
  assert rest[sk.LEFT_FOOT, 2] > rest[sk.LEFT_ANKLE, 2]  # toes point to +z (facing +z)


def test_bone_vectors_follow_the_paper_convention():
  j = walking_sequence(4)
  s = np.asarray(sk.bone_vectors(j))
  assert s.shape == (4, 21, 3)
  for n, (p, c) in enumerate(sk.BONES):
    np.testing.assert_allclose(s[:, n], j[:, p] - j[:, c], atol=1e-7)
  rest = sk.rest_pose()
  np.testing.assert_allclose(sk.bone_vectors(rest), -sk.REST_OFFSETS[1:], atol=1e-6)


def test_bone_lengths_invariant_to_rigid_motion():
  rng = np.random.default_rng(1)
  j = walking_sequence(5)
  R = random_rotation(rng)
  moved = j @ R.T + rng.normal(size=3)
  np.testing.assert_allclose(sk.bone_lengths(moved), sk.bone_lengths(j), rtol=1e-5, atol=1e-6)


def test_heading_rotates_with_the_body_and_ignores_translation():
  rng = np.random.default_rng(2)
  j = walking_sequence(5)
  d = np.asarray(sk.heading(j))
  np.testing.assert_allclose(np.linalg.norm(d), 1.0, rtol=1e-6)
  for theta in (0.3, 1.7, -2.9):
    R = yaw(theta)
    moved = j @ R.T + rng.normal(size=3)
    np.testing.assert_allclose(sk.heading(moved), R @ d, atol=1e-5)
  R = random_rotation(rng)
  np.testing.assert_allclose(sk.heading(j @ R.T), R @ d, atol=1e-5)


def test_heading_of_rest_pose_and_official_equivalence():
  rest = sk.rest_pose()
  d = np.asarray(sk.heading(rest, frame=None))
  assert d[2] < -0.95  # pelvis-plane normal points to -z for a body facing +z
  # The official code's (lhip - pelvis) x (rhip - pelvis), normalised, is the same vector.
  n = np.cross(rest[1] - rest[0], rest[2] - rest[0])
  np.testing.assert_allclose(d, n / np.linalg.norm(n), atol=1e-6)
  # It uses the requested frame.
  seq = np.stack([rest, rest @ yaw(np.pi / 2).T])
  np.testing.assert_allclose(sk.heading(seq, frame=1), yaw(np.pi / 2) @ d, atol=1e-6)


def test_heading_degenerate_hips_give_zero_not_nan():
  j = np.zeros((2, 22, 3), np.float32)
  out = sk.heading(j)
  np.testing.assert_array_equal(out, 0.0)
  g = jax.grad(lambda x: jnp.sum(sk.heading(x)))(jnp.asarray(j))
  assert np.all(np.isfinite(g))


def test_jit_and_vmap_agree():
  j = jnp.asarray(np.stack([walking_sequence(4, s) for s in range(3)]))
  np.testing.assert_allclose(jax.jit(sk.heading)(j), jax.vmap(sk.heading)(j), atol=1e-6)
  np.testing.assert_allclose(jax.jit(sk.bone_vectors)(j), sk.bone_vectors(j), atol=1e-7)


@pytest.mark.parametrize("bad", [np.zeros((4, 21, 3)), np.zeros((4, 22, 2)), np.zeros((3,))])
def test_bad_shapes_name_the_argument(bad):
  with pytest.raises(ValueError, match="joints"):
    sk.bone_vectors(bad)
  with pytest.raises(ValueError, match="joints"):
    sk.heading(bad)
