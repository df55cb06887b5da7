from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import walking_sequence

from uniinter_jax import Grid
from uniinter_jax.grid import sequence_origin, to_grid_frame


def test_paper_grid_matches_the_official_constants():
  g = Grid.paper()
  assert g.shape == (48, 48, 48)
  np.testing.assert_allclose(g.voxel_size, (0.10, 0.05, 0.10))
  np.testing.assert_allclose(g.min_bound, (-2.4, -1.2, -2.4))
  np.testing.assert_allclose(g.extent, (4.8, 2.4, 4.8))
  assert g.num_voxels == 48 ** 3
  # Voxel index i sits at min_bound + i * voxel_size; the origin at (24, 24, 24).
  np.testing.assert_allclose(g.world_to_voxel(jnp.zeros(3)), (24, 24, 24), atol=1e-5)
  np.testing.assert_allclose(g.voxel_to_world(jnp.array([0.0, 0.0, 0.0])), g.min_bound, atol=1e-6)


def test_grid_is_hashable_and_a_static_jit_argument():
  a, b = Grid.paper(), Grid.centered((48, 48, 48), (0.1, 0.05, 0.1))
  assert a == b and hash(a) == hash(b)
  assert a != Grid.like_paper(16)
  calls = []

  def f(x, grid):
    calls.append(1)
    return grid.world_to_voxel(x)

  jf = jax.jit(f, static_argnums=1)
  jf(jnp.zeros(3), a)
  jf(jnp.ones(3), b)
  assert len(calls) == 1  # equal grids hit the same compiled function
  with pytest.raises(Exception):
    a.shape = (1, 1, 1)


def test_round_trip_and_contains():
  g = Grid.like_paper(16)
  rng = np.random.default_rng(0)
  p = rng.uniform(-3, 3, size=(100, 3)).astype(np.float32)
  np.testing.assert_allclose(g.voxel_to_world(g.world_to_voxel(p)), p, atol=1e-5)
  c = np.asarray(g.world_to_voxel(p))
  expect = np.all((c >= 0) & (c <= 15), axis=-1)
  np.testing.assert_array_equal(g.contains(p), expect)
  assert 0 < expect.sum() < 100


def test_voxel_index_rounds_half_to_even_and_flags_outside():
  g = Grid((4, 4, 4), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0))
  p = np.array([[0.5, 1.5, 2.5], [3.49, 0.0, 0.0], [3.5, 0.0, 0.0], [-0.5, 0, 0], [-0.51, 0, 0],
                [np.nan, 0, 0]], np.float32)
  idx, inside = g.voxel_index(p)
  np.testing.assert_array_equal(idx[:2], [[0, 2, 2], [3, 0, 0]])
  np.testing.assert_array_equal(inside, [True, True, False, True, False, False])


def test_sequence_origin_puts_first_pelvis_at_the_centre():
  rng = np.random.default_rng(0)
  seq = walking_sequence(6) + rng.normal(size=3).astype(np.float32) * 5
  origin = sequence_origin(seq)
  np.testing.assert_allclose(origin, seq[0, 0])
  framed = to_grid_frame(seq, origin)
  np.testing.assert_allclose(Grid.paper().world_to_voxel(framed[0, 0]), (24, 24, 24), atol=1e-4)


@pytest.mark.parametrize("kwargs, match", [
    (dict(shape=(48, 48), voxel_size=(0.1,) * 3, min_bound=(0,) * 3), "shape"),
    (dict(shape=(48, 0, 48), voxel_size=(0.1,) * 3, min_bound=(0,) * 3), "shape"),
    (dict(shape=(48,) * 3, voxel_size=(0.1, -0.1, 0.1), min_bound=(0,) * 3), "voxel_size"),
    (dict(shape=(48,) * 3, voxel_size=(0.1,) * 3, min_bound=(0, np.nan, 0)), "min_bound"),
])
def test_bad_grid_arguments(kwargs, match):
  with pytest.raises(ValueError, match=match):
    Grid(**kwargs)


def test_bad_point_shapes():
  with pytest.raises(ValueError, match="points"):
    Grid.paper().world_to_voxel(np.zeros((5, 2)))
  with pytest.raises(ValueError, match="joints"):
    sequence_origin(np.zeros((22, 3)))


@pytest.mark.parametrize("size, voxel", [(48, (0.10, 0.05, 0.10)), (16, (0.30, 0.15, 0.30)),
                                         (8, (0.60, 0.30, 0.60)), (15, (0.32, 0.16, 0.32)),
                                         (1, (4.8, 2.4, 4.8))])
def test_like_paper_voxel_sizes(size, voxel):
  g = Grid.like_paper(size)
  assert g.shape == (size,) * 3
  # Rounded to 12 decimals in the constructor: equal to the decimal voxel sizes to 1e-12.
  np.testing.assert_allclose(g.voxel_size, voxel, rtol=0, atol=1e-12)
  np.testing.assert_allclose(g.extent, (4.8, 2.4, 4.8), rtol=0, atol=1e-10)  # the paper's extent at any size
  np.testing.assert_allclose(g.min_bound, -(size / 2.0) * np.asarray(voxel), rtol=0, atol=1e-10)
  if size % 2 == 0:  # the first-frame pelvis (the origin) at index size / 2, as in the paper's (24, 24, 24)
    np.testing.assert_allclose(g.world_to_voxel(jnp.zeros(3)), (size // 2,) * 3, atol=1e-5)


def test_like_paper_48_is_the_paper_grid_and_bad_sizes_are_refused():
  assert Grid.like_paper(48) == Grid.paper() and hash(Grid.like_paper(48)) == hash(Grid.paper())
  for bad in (0, -3, 2.5, "16", True):
    with pytest.raises(ValueError, match=rf"size: expected a positive integer, got {bad!r}"):
      Grid.like_paper(bad)
