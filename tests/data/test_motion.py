"""The procedural motion helpers of the synthetic benchmark (uniinter_jax.data._motion)."""
from __future__ import annotations

import numpy as np
import pytest

from uniinter_jax.data import _motion as mo


def _walk_frame_by_frame(plan, waypoints, t_start, speed, backward=False):
  """`walk` as its specification: every frame's position and heading interpolated on its own."""
  T = len(plan.yaw)
  p = mo.smooth_polyline(waypoints)
  cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
  total, dt = cum[-1], 1.0 / mo.FPS
  s, vel, t_arrive = 0.0, 0.0, T
  d0 = plan.dist[t_start - 1] if t_start > 0 else 0.0
  yaw_prev = plan.yaw[t_start - 1] if t_start > 0 else None
  for t in range(t_start, T):
    if s < total - 1e-6:
      vel = min(speed, vel + speed * dt / 0.3, np.sqrt(2.0 * 2.5 * max(total - s, 0.0)) + 0.05)
      s = min(total, s + vel * dt)
    else:
      vel = 0.0
      t_arrive = min(t_arrive, t)
    x, z = np.interp(s, cum, p[:, 0]), np.interp(s, cum, p[:, 1])
    a, b = max(s - 0.1, 0.0), min(s + 0.1, total)
    if b - a > 1e-6:
      dx = np.interp(b, cum, p[:, 0]) - np.interp(a, cum, p[:, 0])
      dz = np.interp(b, cum, p[:, 1]) - np.interp(a, cum, p[:, 1])
      y = np.arctan2(dx, dz) + (np.pi if backward else 0.0)
    else:
      y = yaw_prev if yaw_prev is not None else 0.0
    if yaw_prev is not None:
      y = yaw_prev + np.arctan2(np.sin(y - yaw_prev), np.cos(y - yaw_prev))
      y = yaw_prev + np.clip(y - yaw_prev, -0.12, 0.12)
    yaw_prev = y
    plan.root_xz[t] = (x, z)
    plan.yaw[t] = y
    plan.dist[t] = d0 + (-s if backward else s)
    plan.amp[t] = np.clip(vel / (0.6 * speed), 0.0, 1.0)
  if t_arrive == T and s >= total - 1e-6:
    t_arrive = T - 1
  return t_arrive


def _plan(T, rng):
  return mo.Plan(root_xz=rng.normal(size=(T, 2)), yaw=rng.uniform(-3, 3, T), dist=rng.uniform(0, 2, T),
                 amp=rng.uniform(0, 1, T))


@pytest.mark.parametrize("seed", range(6))
def test_walk_is_its_frame_by_frame_specification_to_the_bit(seed):
  """Drawn all frames at once, the walk must stay the synthetic benchmark's data bit for bit."""
  rng = np.random.default_rng(seed)
  T = int(rng.integers(20, 120))
  waypoints = np.cumsum(rng.uniform(-1.5, 1.5, (int(rng.integers(2, 6)), 2)), axis=0)
  if seed == 0:
    waypoints = np.array([[0.3, 0.2], [0.3, 0.2]])  # no path at all: stands, keeps its heading
  t_start = int(rng.integers(0, T // 2)) if seed % 2 else 0
  speed, backward = float(rng.uniform(0.6, 1.4)), bool(seed % 3 == 1)
  got, want = _plan(T, np.random.default_rng(seed + 100)), _plan(T, np.random.default_rng(seed + 100))
  arrived = mo.walk(got, waypoints, t_start, speed, backward)
  assert arrived == _walk_frame_by_frame(want, waypoints, t_start, speed, backward)
  for field in ("root_xz", "yaw", "dist", "amp"):
    np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
  assert t_start <= arrived <= T


def test_rotations_are_right_handed_about_their_axes():
  a = np.random.default_rng(0).uniform(-4.0, 4.0, (3, 5))
  for k, rot in enumerate((mo.rot_x, mo.rot_y, mo.rot_z)):
    m = rot(a)
    assert m.shape == (3, 5, 3, 3)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    axis = np.eye(3)[k]
    np.testing.assert_array_equal(m @ axis, np.broadcast_to(axis, (3, 5, 3)))  # the axis stays
    i, j = (k + 1) % 3, (k + 2) % 3  # e_i turns towards e_j
    np.testing.assert_allclose((m @ np.eye(3)[i])[..., j], np.sin(a), atol=1e-12)
    np.testing.assert_allclose((m @ np.eye(3)[i])[..., i], np.cos(a), atol=1e-12)
  np.testing.assert_allclose(mo.rot_y(0.7) @ [0.0, 0.0, 1.0], [np.sin(0.7), 0.0, np.cos(0.7)], atol=1e-15)
  assert mo.rot_x(0.5).shape == (3, 3)
