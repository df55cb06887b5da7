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


def test_body_points_equal_their_per_point_definition():
  """Each bone's frame is formed once per frame and gathered per point: the same points as the
  capsule formula evaluated point by point."""
  from uniinter_jax import skeleton as sk
  from uniinter_jax.body.surrogate import BONE_RADIUS
  rng = np.random.default_rng(5)
  j = rng.normal(0.0, 0.3, (7, 22, 3))
  j[3, sk.LEFT_ELBOW] = j[3, sk.LEFT_SHOULDER] + (j[3, sk.LEFT_HIP] - j[3, sk.RIGHT_HIP])  # a bone along the hips
  got = body_points(j, 500, np.random.default_rng(9))
  draw = np.random.default_rng(9)
  par, chi = np.asarray(sk.BONE_PARENTS), np.asarray(sk.BONE_CHILDREN)
  length = np.linalg.norm(j[0, chi] - j[0, par], axis=-1) + 1e-3
  area = BONE_RADIUS * (length + BONE_RADIUS)
  bone = draw.choice(len(par), size=500, p=area / area.sum())
  r = BONE_RADIUS[bone]
  t = draw.uniform(-0.5, 0.5, 500) * r / length[bone] + draw.uniform(0.0, 1.0, 500)
  theta = draw.uniform(0.0, 2.0 * np.pi, 500)
  head = bone == sk.HEAD - 1
  t[head] = draw.uniform(0.6, 1.6, head.sum())
  want = np.zeros((7, 500, 3))
  for f in range(7):
    lat = j[f, sk.LEFT_HIP] - j[f, sk.RIGHT_HIP]
    lat /= np.linalg.norm(lat)
    fwd = np.cross(lat, [0.0, 1.0, 0.0])
    for i, n in enumerate(bone):
      a, b = j[f, par[n]], j[f, chi[n]]
      u = (b - a) / max(np.linalg.norm(b - a), 1e-9)
      e1 = np.cross(u, lat)
      if np.linalg.norm(e1) <= 0.2:  # a bone near the hip axis turns about the forward axis
        e1 = np.cross(u, fwd)
      e1 /= max(np.linalg.norm(e1), 1e-9)
      e2 = np.cross(u, e1)
      want[f, i] = a + t[i] * (b - a) + r[i] * (np.cos(theta[i]) * e1 + np.sin(theta[i]) * e2)
  np.testing.assert_allclose(got, want, atol=1e-6)
