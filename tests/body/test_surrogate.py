"""The built-in capsule body surrogate."""
from __future__ import annotations

import numpy as np
import pytest

from uniinter_jax import skeleton as sk
from uniinter_jax.body import surrogate_points
from uniinter_jax.body.surrogate import body_points


def test_surrogate_points_match_synthetic_and_are_deterministic():
  j = np.stack([sk.rest_pose(), sk.rest_pose() + [0.1, 0.0, 0.2]])
  pts = surrogate_points(j, 200, seed=3)
  assert pts.shape == (2, 200, 3) and pts.dtype == np.float32
  np.testing.assert_array_equal(pts, body_points(j, 200, np.random.default_rng(3)))
  np.testing.assert_array_equal(pts, surrogate_points(j, 200, seed=3))
  np.testing.assert_allclose(pts[1] - pts[0], np.broadcast_to([0.1, 0.0, 0.2], (200, 3)), atol=1e-5)


def test_surrogate_errors():
  with pytest.raises(ValueError, match="joints"):
    surrogate_points(np.zeros((2, 21, 3)), 10)
  with pytest.raises(ValueError, match="num_points"):
    surrogate_points(np.zeros((2, 22, 3)), 0)
