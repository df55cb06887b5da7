"""Resampling tracks to 30 fps: linear positions, slerp rotations, against analytic motion."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uniinter_jax.data import resample
from uniinter_jax.data.scene_file import read_scene

# float64 throughout: interpolating an affine function of time reproduces it to a few ulps
# of the largest value (|x| <= 10 m here: 1e-12 m is ~50 ulps); slerp of a constant-rate
# rotation goes through arccos / sin / quaternion <-> matrix conversions, each within
# ~1e-15, so 1e-12 bounds the matrix entries too.
TOL = 1e-12


@pytest.mark.parametrize("src_fps", [20.0, 24.0, 25.0, 60.0, 120.0, 7.5])
def test_constant_velocity_translation_is_reproduced_exactly(src_fps):
  v = np.array([1.3, -0.2, 0.7])  # m/s
  x0 = np.array([2.0, 0.9, -4.0])
  n = int(src_fps * 2) + 1  # two seconds
  t_src = np.arange(n) / src_fps
  track = x0 + t_src[:, None] * v
  out = resample.resample_positions(track, src_fps, 30.0)
  F = resample.num_frames_covered(n, src_fps, 30.0)
  assert out.shape == (F, 3) and F == 61  # 2 s at 30 fps, both ends included
  t_out = np.arange(F) / 30.0
  np.testing.assert_allclose(out, x0 + t_out[:, None] * v, rtol=0, atol=TOL)


@pytest.mark.parametrize("src_fps", [20.0, 25.0, 60.0])
def test_constant_rate_rotation_is_reproduced_exactly(src_fps):
  axis = np.array([0.3, 0.8, -0.52])
  axis /= np.linalg.norm(axis)
  omega = 2.5  # rad/s: 0.125 rad per 20-fps frame, far below half a turn
  R0 = Rotation.from_rotvec([0.2, -1.0, 0.4])
  n = int(src_fps) + 1
  def at(t):
    return (Rotation.from_rotvec(np.outer(t * omega, axis)) * R0).as_matrix()
  out = resample.resample_rotations(at(np.arange(n) / src_fps), src_fps, 30.0)
  assert out.shape == (31, 3, 3)
  np.testing.assert_allclose(out, at(np.arange(31) / 30.0), rtol=0, atol=TOL)
  # Linear interpolation of the matrices would not be a rotation, nor the right one: the
  # test tells slerp from it (at 20 fps the midpoint error of lerp is ~omega^2 dt^2 / 8).
  if src_fps == 20.0:
    m = at(np.arange(n) / src_fps)
    lerp = 0.5 * (m[0] + m[1])  # at t = 0.025 s, halfway between source frames 0 and 1
    assert np.abs(lerp - at(np.array([0.025]))[0]).max() > 1e-4


def test_batched_tracks_and_coverage_errors():
  joints = np.random.default_rng(0).normal(size=(21, 22, 3))  # 1 s at 20 fps
  out = resample.resample_positions(joints, 20.0, 30.0)
  assert out.shape == (31, 22, 3)
  np.testing.assert_array_equal(out[::3], joints[::2])  # shared instants are the source frames themselves
  np.testing.assert_allclose(out[1], joints[0] + (joints[1] - joints[0]) * (2.0 / 3.0), rtol=0, atol=TOL)
  with pytest.raises(ValueError, match=r"partner: 21 frames at 20 fps last 1\.000 s, 31 frame\(s\) at 30 fps; "
                                       r"expected at least 27 frames for 40 at 30 fps"):
    resample.resample_positions(joints, 20.0, 30.0, 40, name="partner")
  for bad in (0, -5, float("nan"), "x"):
    with pytest.raises(ValueError, match="src_fps: expected a frame rate > 0"):
      resample.resample_positions(joints, bad, 30.0)
  with pytest.raises(ValueError, match=r"rotations: expected rotation matrices of shape \[N, \.\.\., 3, 3\]"):
    resample.resample_rotations(np.zeros((4, 3)), 20.0)


def test_slerp_takes_the_shorter_arc():
  q0 = np.array([1.0, 0.0, 0.0, 0.0])
  half = 0.3
  q1 = -np.array([np.cos(half), 0.0, np.sin(half), 0.0])  # -q: the same rotation by 2 * half about y
  mid = resample.slerp(q0, q1, 0.5)
  np.testing.assert_allclose(np.abs(mid), [np.cos(half / 2), 0.0, np.sin(half / 2), 0.0], rtol=0, atol=TOL)


def _scene(tmp_path, data):
  p = tmp_path / "scene.json"
  p.write_text(json.dumps(data))
  return str(p)


def test_scene_file_tracks_at_20_and_60_fps(tmp_path):
  """A partner at 20 fps (HumanML3D's rate) and object poses at 60 fps come out at 30 fps."""
  T = 12
  n20 = 9  # 0.4 s at 20 fps covers 13 frames at 30 fps
  t20 = np.arange(n20) / 20.0
  v = np.array([0.5, 0.0, -0.25])
  from uniinter_jax import skeleton as sk
  rest = sk.rest_pose().astype(np.float64)
  partner = rest[None] + np.array([1.0, 0.0, 1.0]) + t20[:, None, None] * v
  np.save(tmp_path / "partner.npy", partner.astype(np.float32))
  n60 = 25
  t60 = np.arange(n60) / 60.0
  omega = np.array([0.0, 1.2, 0.0])  # rad/s about y
  rot = Rotation.from_rotvec(np.outer(t60, omega)).as_matrix()
  trans = np.array([0.0, 0.8, 1.5]) + t60[:, None] * np.array([0.3, 0.1, 0.0])
  np.savez(tmp_path / "box_poses.npz", rotation=rot, translation=trans)
  path = _scene(tmp_path, {
      "text": "hand the box over", "start": [0.0, 0.93, 0.0], "frames": T,
      "partner": {"joints": "partner.npy", "fps": 20, "points": 50},
      "objects": [{"name": "box", "mesh": {"box": [0.2, 0.2, 0.2]}, "points": 10,
                   "poses": {"file": "box_poses.npz", "fps": 60}}]})
  loaded = read_scene(path, num_frames=T)
  t30 = np.arange(T) / 30.0
  want = rest[None] + np.array([1.0, 0.0, 1.0]) + t30[:, None, None] * v
  # float32 storage of the partner file and of the Sample: 1e-6 m bounds its rounding at |x| < 3 m.
  np.testing.assert_allclose(loaded.sample.partner_joints, want, rtol=0, atol=1e-6)
  box = loaded.objects[0]
  np.testing.assert_allclose(box.rotation, Rotation.from_rotvec(np.outer(t30, omega)).as_matrix(), rtol=0, atol=1e-6)
  np.testing.assert_allclose(box.translation, np.array([0.0, 0.8, 1.5]) + t30[:, None] * [0.3, 0.1, 0.0],
                             rtol=0, atol=1e-6)
  # The top-level fps is every track's default; a too-short track names its field and what it needs.
  path = _scene(tmp_path, {"text": "t", "start": [0, 0.9, 0], "frames": 20, "fps": 20,
                           "partner": {"joints": "partner.npy"}})
  with pytest.raises(ValueError, match=r"partner\.joints: a track at 20 fps resampled to 30: .*"
                                       r"expected at least 14 frames for 20 at 30 fps"):
    read_scene(path, num_frames=12)


def test_scene_file_humanml3d_partner(tmp_path):
  """`humanml3d: file.npy` reads a new_joints file at HumanML3D's 20 fps."""
  from uniinter_jax import skeleton as sk
  rest = sk.rest_pose().astype(np.float64)
  t20 = np.arange(11) / 20.0
  clip = rest[None] + t20[:, None, None] * np.array([0.0, 0.0, 1.0])
  np.save(tmp_path / "000021.npy", clip.astype(np.float32))
  path = _scene(tmp_path, {"text": "t", "start": [0, 0.9, 0], "frames": 16,
                           "partner": {"humanml3d": "000021.npy", "points": 20}})
  got = read_scene(path, num_frames=16).sample.partner_joints
  np.testing.assert_allclose(got, rest[None] + (np.arange(16) / 30.0)[:, None, None] * [0.0, 0.0, 1.0],
                             rtol=0, atol=1e-6)
  path = _scene(tmp_path, {"text": "t", "start": [0, 0.9, 0], "partner": {"humanml3d": "000021.npy",
                                                                         "joints": "000021.npy"}})
  with pytest.raises(ValueError, match=r"partner: expected a joints file path or a mapping with exactly one of"):
    read_scene(path, num_frames=4)
