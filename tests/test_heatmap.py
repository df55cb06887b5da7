from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from uniinter_jax import Grid, heatmap
from uniinter_jax.models import fold_motion


def official_heatmap(coords, shape, sigma, eps=1e-8):
  """The official meshgrid construction (float64), for coordinates f[N, 3] in voxels."""
  gx, gy, gz = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
  out = []
  for c in coords:
    d = (gx - c[0]) ** 2 + (gy - c[1]) ** 2 + (gz - c[2]) ** 2
    v = np.exp(-d / (2 * sigma ** 2))
    out.append(v / (v.sum() + eps))
  return np.stack(out)


def interior_joints(grid, rng, n, margin):
  lo = np.full(3, margin)
  hi = np.array(grid.shape) - 1 - margin
  return np.asarray(grid.voxel_to_world(rng.uniform(lo, hi, size=(n, 3)).astype(np.float32)))


class GaussianTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_sums_to_one_and_matches_the_official_formula(self):
    grid = Grid.like_paper(24)
    rng = np.random.default_rng(0)
    joints = rng.uniform(-2.0, 2.0, size=(3, 4, 3)).astype(np.float32)
    h = np.asarray(self.variant(lambda j: heatmap.gaussian_heatmap(j, grid, 3.0))(joints))
    assert h.shape == (3, 4, 24, 24, 24)
    np.testing.assert_allclose(h.sum((-3, -2, -1)), 1.0, rtol=1e-5)
    coords = np.asarray(grid.world_to_voxel(joints), np.float64).reshape(-1, 3)
    ref = official_heatmap(coords, grid.shape, 3.0).reshape(h.shape)
    np.testing.assert_allclose(h, ref, atol=2e-7, rtol=1e-4)
    off = np.asarray(self.variant(lambda j: heatmap.gaussian_heatmap(j, grid, 3.0, eps=1e-8))(joints))
    np.testing.assert_allclose(off, ref, atol=2e-7, rtol=1e-4)

  def test_far_outside_joints_stay_finite_and_are_invalid(self):
    grid = Grid.like_paper(16)
    j = np.array([[40.0, 0.0, 0.0], [0.0, 0.0, 0.0]], np.float32)
    h = np.asarray(heatmap.gaussian_heatmap(j, grid))
    assert np.all(np.isfinite(h))
    np.testing.assert_allclose(h.sum((-3, -2, -1)), 1.0, rtol=1e-5)
    official = np.asarray(heatmap.gaussian_heatmap(j, grid, eps=1e-8))
    assert np.all(np.isfinite(official)) and official[0].sum() == 0  # fades out, as the official code
    np.testing.assert_array_equal(heatmap.valid_mask(j, grid), [False, True])

  def test_anisotropic_sigma(self):
    grid = Grid.like_paper(32)
    j = np.zeros((1, 3), np.float32)
    h = np.asarray(heatmap.gaussian_heatmap(j, grid, (1.0, 2.0, 3.0)))[0]
    c = np.array(grid.world_to_voxel(j))[0]
    m = [h.sum((1, 2)), h.sum((0, 2)), h.sum((0, 1))]
    for axis, s in enumerate((1.0, 2.0, 3.0)):
      idx = np.arange(32)
      var = np.sum(m[axis] * (idx - c[axis]) ** 2)
      np.testing.assert_allclose(var, s ** 2, rtol=2e-2)

  def test_bad_input(self):
    grid = Grid.like_paper(8)
    with self.assertRaisesRegex(ValueError, "sigma"):
      heatmap.gaussian_heatmap(np.zeros((2, 3)), grid, 0.0)
    with self.assertRaisesRegex(ValueError, "sigma"):
      heatmap.gaussian_heatmap(np.zeros((2, 3)), grid, -1.0)
    with self.assertRaisesRegex(ValueError, "joints"):
      heatmap.gaussian_heatmap(np.zeros((2, 2)), grid)
    with self.assertRaisesRegex(ValueError, "joints.*NaN"):
      heatmap.gaussian_heatmap(np.array([[np.nan, 0, 0]]), grid)
    with self.assertRaisesRegex(ValueError, "heatmap"):
      heatmap.decode(np.zeros((2, 8, 8, 7)), grid)
    with self.assertRaisesRegex(ValueError, "grid"):
      heatmap.decode(np.zeros((2, 8, 8, 8)), None)


class DecodeTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_recovers_interior_joints_to_a_hundredth_of_a_voxel(self):
    grid = Grid.paper()
    rng = np.random.default_rng(0)
    joints = interior_joints(grid, rng, 40, margin=9.0).reshape(2, 20, 3)  # >= 3 sigma inside
    f = self.variant(lambda j: heatmap.decode(heatmap.gaussian_heatmap(j, grid, 3.0), grid))
    out = np.asarray(f(joints))
    err_vox = np.abs(np.asarray(grid.world_to_voxel(out)) - np.asarray(grid.world_to_voxel(joints)))
    assert err_vox.max() < 0.01, err_vox.max()

  def test_border_bias_points_inwards_and_fades(self):
    grid = Grid.paper()
    dists = np.array([0.0, 1.0, 3.0, 6.0, 9.0, 12.0])
    coords = np.stack([dists, np.full_like(dists, 24.0), np.full_like(dists, 24.0)], -1)
    j = np.asarray(grid.voxel_to_world(coords.astype(np.float32)))
    dec = np.asarray(grid.world_to_voxel(heatmap.decode(heatmap.gaussian_heatmap(j, grid), grid)))
    bias = dec[:, 0] - dists
    assert np.all(bias[:-1] > bias[1:] - 1e-4)  # decreasing with the distance from the face
    assert bias[0] > 1.0  # a joint on the face is pulled a sigma-scale inwards
    assert abs(bias[4]) < 0.01 and abs(bias[5]) < 2e-3
    np.testing.assert_allclose(dec[:, 1:], 24.0, atol=1e-3)  # the other axes are unaffected

  @chex.variants(with_jit=True, without_jit=True)
  def test_decode_logits_equals_decode_of_softmax(self):
    grid = Grid.like_paper(8)
    logits = jax.random.normal(jax.random.PRNGKey(0), (3, 2, 8, 8, 8)) * 3.0
    p = jax.nn.softmax(logits.reshape(3, 2, -1), -1).reshape(logits.shape)
    np.testing.assert_allclose(self.variant(lambda l: heatmap.decode_logits(l, grid))(logits),
                               heatmap.decode(p, grid), atol=1e-5)
    np.testing.assert_allclose(heatmap.softmax_volume(logits), p, atol=1e-6)

  def test_decode_is_an_expectation(self):
    grid = Grid((4, 3, 2), (1.0, 2.0, 0.5), (-1.0, 0.0, 10.0))
    h = np.zeros((4, 3, 2), np.float32)
    h[0, 0, 0], h[3, 2, 1] = 0.25, 0.75  # expected index (2.25, 1.5, 0.75)
    np.testing.assert_allclose(heatmap.decode(h, grid), [-1 + 2.25, 3.0, 10.375], atol=1e-6)
    # normalize=True makes decoding scale-invariant; False is the official weighted sum.
    np.testing.assert_allclose(heatmap.decode(5 * h, grid), heatmap.decode(h, grid), atol=1e-6)
    np.testing.assert_allclose(heatmap.expected_voxel(5 * h, normalize=False), [11.25, 7.5, 3.75], atol=1e-5)

  def test_gradients(self):
    with jax.enable_x64(True):
      grid = Grid.like_paper(6)
      h = jax.nn.softmax(jax.random.normal(jax.random.PRNGKey(1), (2, 216), jnp.float64), -1).reshape(2, 6, 6, 6)
      check_grads(lambda x: heatmap.decode(x, grid), (h,), order=2, modes=("fwd", "rev"))
      logits = jax.random.normal(jax.random.PRNGKey(2), (2, 6, 6, 6), jnp.float64)
      check_grads(lambda x: heatmap.decode_logits(x, grid), (logits,), order=2, modes=("fwd", "rev"))
      j = jnp.asarray([[0.1, -0.2, 0.3]], jnp.float64)
      check_grads(lambda x: heatmap.gaussian_heatmap(x, grid), (j,), order=1, modes=("rev",))


class ChannelsLastDecodeTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_equals_decode_of_the_channel_first_volumes(self):
    grid = Grid((6, 5, 4), (0.3, 0.15, 0.2), (-1.0, 0.0, 0.5))  # unequal sides: axes not swapped
    logits = jax.random.normal(jax.random.PRNGKey(3), (2, 3, 6, 5, 4)) * 2.0  # [B, C, X, Y, Z]
    p = heatmap.softmax_volume(logits)
    cl = jnp.moveaxis(p, 1, -1)  # [B, X, Y, Z, C]
    got = self.variant(lambda v: heatmap.decode_channels_last(v, grid))(cl)
    assert got.shape == (2, 3, 3)
    np.testing.assert_allclose(got, heatmap.decode(p, grid), atol=1e-5)
    np.testing.assert_allclose(heatmap.expected_voxel_channels_last(7 * cl), heatmap.expected_voxel(p), atol=1e-5)
    np.testing.assert_allclose(heatmap.expected_voxel_channels_last(7 * cl, normalize=False),
                               heatmap.expected_voxel(7 * p, normalize=False), rtol=1e-5, atol=1e-5)

  def test_one_voxel_and_the_paper_folded_layout(self):
    grid = Grid((4, 3, 2), (1.0, 2.0, 0.5), (-1.0, 0.0, 10.0))
    v = np.zeros((4, 3, 2, 2), np.float32)
    v[0, 0, 0, 0], v[3, 2, 1, 0] = 0.25, 0.75  # channel 0: expected index (2.25, 1.5, 0.75)
    v[1, 2, 0, 1] = 1.0  # channel 1: voxel (1, 2, 0)
    np.testing.assert_allclose(heatmap.decode_channels_last(v, grid), [[1.25, 3.0, 10.375], [0.0, 4.0, 10.0]],
                               atol=1e-6)
    # The Denoiser's folded layout on the paper grid (C = T * K), against the unfolded decode.
    grid = Grid.paper()
    joints = interior_joints(grid, np.random.default_rng(1), 6, margin=9.0).reshape(1, 2, 3, 3)  # [B, T, K, 3]
    h = heatmap.gaussian_heatmap(joints, grid)  # [1, 2, 3, 48, 48, 48]
    folded = fold_motion(h)  # [1, 48, 48, 48, 6]
    got = heatmap.decode_channels_last(folded, grid).reshape(1, 2, 3, 3)
    np.testing.assert_allclose(got, heatmap.decode(h, grid), atol=1e-4)

  def test_gradients_and_bad_input(self):
    with jax.enable_x64(True):
      grid = Grid.like_paper(4)
      v = jax.nn.softmax(jax.random.normal(jax.random.PRNGKey(4), (64, 2), jnp.float64), 0).reshape(4, 4, 4, 2)
      check_grads(lambda x: heatmap.decode_channels_last(x, grid), (v,), order=2, modes=("fwd", "rev"))
    with self.assertRaisesRegex(ValueError, r"volume: expected shape \[\.\.\., 4, 4, 4, \*\], got \(4, 4, 3, 2\)"):
      heatmap.decode_channels_last(np.zeros((4, 4, 3, 2)), grid)
    with self.assertRaisesRegex(ValueError, "volume: expected rank >= 4"):
      heatmap.expected_voxel_channels_last(np.zeros((4, 4, 4)))
    with self.assertRaisesRegex(ValueError, "grid"):
      heatmap.decode_channels_last(np.zeros((4, 4, 4, 2)), None)
