from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_rotation

from uniinter_jax import Grid, uiv


def reference_voxelize(points, grid, mask=None):
  """Brute force, one point at a time, in the same float32 arithmetic."""
  X, Y, Z = grid.shape
  out = np.zeros((X, Y, Z), np.float32)
  vs = np.asarray(grid.voxel_size, np.float32)
  mb = np.asarray(grid.min_bound, np.float32)
  for n, p in enumerate(np.asarray(points, np.float32)):
    if mask is not None and not mask[n]:
      continue
    idx = np.round((p - mb) / vs).astype(np.int64)  # numpy: half to even
    if np.all(idx >= 0) and np.all(idx < np.array(grid.shape)):
      out[tuple(idx)] = 1.0
  return out


class VoxelizeTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_matches_brute_force_on_random_points(self):
    grid = Grid.like_paper(16)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-3.0, 3.0, size=(500, 3)).astype(np.float32)  # many fall outside
    mask = rng.uniform(size=500) > 0.2
    f = self.variant(lambda p, m: uiv.voxelize(p, grid, m))
    got = np.asarray(f(pts, mask))
    np.testing.assert_array_equal(got, reference_voxelize(pts, grid, mask))
    assert 0 < got.sum() < 500
    outside = ~np.asarray(grid.voxel_index(pts)[1])
    assert outside.sum() > 50  # the test exercises dropping

  @chex.variants(with_jit=True, without_jit=True)
  def test_cell_borders_round_half_to_even(self):
    # Power-of-two voxels make the borders exact in float32.
    grid = Grid((8, 8, 8), (0.25, 0.5, 0.125), (-1.0, -2.0, -0.5))
    vs, mb = np.array(grid.voxel_size), np.array(grid.min_bound)
    ii = np.array([[0, 0, 0], [1, 2, 3], [6, 6, 6], [7, 7, 7], [-1, 0, 0], [7, 0, 0]])
    pts = (mb + (ii + 0.5) * vs).astype(np.float32)  # exactly on a border
    got = np.asarray(self.variant(lambda p: uiv.voxelize(p, grid))(pts))
    np.testing.assert_array_equal(got, reference_voxelize(pts, grid))
    assert got[0, 0, 0] == 1 and got[2, 2, 4] == 1 and got[6, 6, 6] == 1
    # 0.5 -> 0, 1.5 -> 2, 2.5 -> 2, 3.5 -> 4, 6.5 -> 6 (half to even); -0.5 -> 0 is inside,
    # 7.5 -> 8 is outside: three distinct voxels in all.
    assert got.sum() == 3

  def test_leading_dims_give_one_volume_each(self):
    grid = Grid.like_paper(8)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-2, 2, size=(3, 4, 50, 3)).astype(np.float32)
    got = np.asarray(uiv.voxelize(pts, grid))
    assert got.shape == (3, 4, 8, 8, 8)
    for a in range(3):
      for b in range(4):
        np.testing.assert_array_equal(got[a, b], reference_voxelize(pts[a, b], grid))
    np.testing.assert_array_equal(jax.vmap(lambda p: uiv.voxelize(p, grid))(pts[0]), got[0])

  def test_bad_input(self):
    grid = Grid.like_paper(8)
    with self.assertRaisesRegex(ValueError, "points"):
      uiv.voxelize(np.zeros((10, 2)), grid)
    with self.assertRaisesRegex(ValueError, "mask"):
      uiv.voxelize(np.zeros((10, 3)), grid, np.ones(9, bool))
    bad = np.zeros((10, 3), np.float32)
    bad[3, 1] = np.nan
    with self.assertRaisesRegex(ValueError, "points.*NaN"):
      uiv.voxelize(bad, grid)
    # A NaN in padding is fine: masked points are never read.
    uiv.voxelize(bad, grid, np.arange(10) != 3)
    with self.assertRaisesRegex(ValueError, "grid"):
      uiv.voxelize(np.zeros((10, 3)), (8, 8, 8))


def test_pose_points_matches_numpy_and_quaternions():
  rng = np.random.default_rng(0)
  rest = rng.normal(size=(20, 3)).astype(np.float32)
  R = np.stack([random_rotation(rng) for _ in range(5)]).astype(np.float32)
  tr = rng.normal(size=(5, 3)).astype(np.float32)
  sc = rng.uniform(0.5, 2, size=5).astype(np.float32)
  got = uiv.pose_points(rest, R, tr, sc)
  want = sc[:, None, None] * np.einsum("tij,nj->tni", R, rest) + tr[:, None]
  np.testing.assert_allclose(got, want, atol=1e-5)
  # Quaternion (w, x, y, z) of a rotation about z by 90 degrees.
  q = np.tile([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], (5, 1)).astype(np.float32)
  out = uiv.pose_points(np.array([[1.0, 0, 0]], np.float32), q, np.zeros((5, 3), np.float32))
  np.testing.assert_allclose(out[:, 0], np.tile([0, 1, 0], (5, 1)), atol=1e-6)
  with pytest.raises(ValueError, match="translation"):
    uiv.pose_points(rest, R, tr[:4])
  with pytest.raises(ValueError, match="rotation"):
    uiv.pose_points(rest, np.zeros((5, 3)), tr)
  with pytest.raises(ValueError, match="scale"):
    uiv.pose_points(rest, R, tr, np.ones(4))


class BuildUIVTest(chex.TestCase):

  def setUp(self):
    super().setUp()
    # Unit voxels, origin at voxel 0: a point (i, j, k) marks voxel (i, j, k).
    self.grid = Grid((6, 6, 6), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0))

  def test_priority_scene_over_object_over_human(self):
    T = 2
    human = np.array([[[1, 1, 1], [2, 2, 2], [3, 3, 3]]] * T, np.float32)
    obj = np.array([[[2, 2, 2], [3, 3, 3], [4, 4, 4]]] * T, np.float32)
    scene = np.array([[3, 3, 3], [5, 5, 5]], np.float32)
    v = np.asarray(uiv.build_uiv(self.grid, human=human, object=obj, scene=scene))
    assert v.shape == (T, 6, 6, 6, 3)
    np.testing.assert_array_equal(v[:, 1, 1, 1], [[1, 0, 0]] * T)
    np.testing.assert_array_equal(v[:, 2, 2, 2], [[0, 1, 0]] * T)
    np.testing.assert_array_equal(v[:, 3, 3, 3], [[0, 0, 1]] * T)
    np.testing.assert_array_equal(v[:, 4, 4, 4], [[0, 1, 0]] * T)
    np.testing.assert_array_equal(v[:, 5, 5, 5], [[0, 0, 1]] * T)
    assert v.sum(-1).max() == 1  # one-hot
    assert v.sum() == 5 * T
    multi = np.asarray(uiv.build_uiv(self.grid, human=human, object=obj, scene=scene, exclusive=False))
    np.testing.assert_array_equal(multi[0, 3, 3, 3], [1, 1, 1])

  def test_compound_several_entities_per_channel_and_dynamic_scene(self):
    T = 3
    t = np.arange(T, dtype=np.float32)[:, None, None]
    partner = np.zeros((T, 2, 3), np.float32) + np.array([0, 0, 0]) + t * np.array([1, 0, 0])
    box = np.zeros((T, 1, 3), np.float32) + np.array([0, 5, 0])
    stick = np.zeros((T, 4, 3), np.float32) + np.array([5, 0, 0]) - t * np.array([0, 0, -1])
    stick_mask = np.array([[True, False, False, False]] * T)
    wall = np.array([[5, 5, 5]], np.float32)
    door = np.zeros((T, 1, 3), np.float32) + np.array([0, 0, 5])
    v = np.asarray(uiv.build_uiv(self.grid, human=[partner], object=[box, stick], scene=[wall, door],
                                 object_mask=[None, stick_mask]))
    for f in range(T):
      np.testing.assert_array_equal(v[f, f, 0, 0], [1, 0, 0])
      np.testing.assert_array_equal(v[f, 0, 5, 0], [0, 1, 0])
      np.testing.assert_array_equal(v[f, 5, 0, f], [0, 1, 0])
      np.testing.assert_array_equal(v[f, 5, 5, 5], [0, 0, 1])
      np.testing.assert_array_equal(v[f, 0, 0, 5], [0, 0, 1])
      assert v[f].sum() == 5

  def test_static_scene_alone_needs_num_frames_and_broadcasts(self):
    scene = np.array([[1, 2, 3]], np.float32)
    with self.assertRaisesRegex(ValueError, "num_frames"):
      uiv.build_uiv(self.grid, scene=scene)
    v = np.asarray(uiv.build_uiv(self.grid, scene=scene, num_frames=4))
    assert v.shape == (4, 6, 6, 6, 3)
    np.testing.assert_array_equal(v[:, 1, 2, 3, 2], 1)
    assert v.sum() == 4
    empty = uiv.build_uiv(self.grid, num_frames=2)
    assert empty.shape == (2, 6, 6, 6, 3) and float(empty.sum()) == 0

  @chex.variants(with_jit=True, without_jit=True)
  def test_jit_matches_eager(self):
    grid = Grid.like_paper(12)
    rng = np.random.default_rng(0)
    h = rng.uniform(-2, 2, (4, 100, 3)).astype(np.float32)
    o = rng.uniform(-2, 2, (4, 30, 3)).astype(np.float32)
    s = rng.uniform(-2, 2, (300, 3)).astype(np.float32)
    want = uiv.build_uiv(grid, human=h, object=o, scene=s)
    got = self.variant(lambda h, o, s: uiv.build_uiv(grid, human=h, object=o, scene=s))(h, o, s)
    np.testing.assert_array_equal(got, want)
    # Each channel equals the reference voxelisation with the priority applied.
    for f in range(4):
      rs, ro, rh = (reference_voxelize(s, grid), reference_voxelize(o[f], grid), reference_voxelize(h[f], grid))
      np.testing.assert_array_equal(want[f, ..., 2], rs)
      np.testing.assert_array_equal(want[f, ..., 1], ro * (1 - rs))
      np.testing.assert_array_equal(want[f, ..., 0], rh * (1 - rs) * (1 - ro))

  def test_bad_input(self):
    g = self.grid
    with self.assertRaisesRegex(ValueError, "frames"):
      uiv.build_uiv(g, human=np.zeros((3, 5, 3)), object=np.zeros((4, 5, 3)))
    with self.assertRaisesRegex(ValueError, "human"):
      uiv.build_uiv(g, human=np.zeros((5, 3)), num_frames=2)  # humans are per frame
    with self.assertRaisesRegex(ValueError, r"object\[1\]"):
      uiv.build_uiv(g, object=[np.zeros((2, 5, 3)), np.zeros((2, 5, 2))])
    with self.assertRaisesRegex(ValueError, "object_mask"):
      uiv.build_uiv(g, object=[np.zeros((2, 5, 3))], object_mask=[None, None])
    with self.assertRaisesRegex(ValueError, "scene_mask"):
      uiv.build_uiv(g, scene_mask=np.ones(3, bool), num_frames=2)
    bad = np.zeros((2, 5, 3), np.float32)
    bad[1, 2] = np.inf
    with self.assertRaisesRegex(ValueError, "human"):
      uiv.build_uiv(g, human=bad)
