"""Tracks at any frame rate -> the model's 30 fps: linear for positions, slerp for rotations.

Frame k of the output sits at time k / dst_fps; source frame i at i / src_fps (both from
the first frame). Positions are interpolated linearly between the two source frames around
each output time, rotations by spherical linear interpolation (constant angular rate along
the shortest arc between them). So a constant-velocity translation and a constant-rate
rotation (less than half a turn per source frame) come back exactly, to float rounding.
The output never extrapolates: the source must last at least as long as the output.
numpy (float64) on the host.
"""
from __future__ import annotations

import numpy as np

# Time slack when checking that the source covers the output (seconds): float rounding of
# k / dst_fps against (n - 1) / src_fps, far below any frame interval.
_TIME_EPS = 1e-9


def _check_fps(name: str, fps) -> float:
  try:
    f = float(fps)
  except (TypeError, ValueError):
    raise ValueError(f"{name}: expected a frame rate > 0, got {fps!r}") from None
  if not np.isfinite(f) or f <= 0:
    raise ValueError(f"{name}: expected a frame rate > 0, got {fps!r}")
  return f


def num_frames_covered(num_source_frames: int, src_fps: float, dst_fps: float = 30.0) -> int:
  """How many output frames (at dst_fps) `num_source_frames` source frames span."""
  src, dst = _check_fps("src_fps", src_fps), _check_fps("dst_fps", dst_fps)
  n = int(num_source_frames)
  if n < 1:
    raise ValueError(f"num_source_frames: expected >= 1, got {num_source_frames}")
  return int(np.floor((n - 1) / src * dst + _TIME_EPS * dst)) + 1


def _positions(num_source: int, src_fps: float, dst_fps: float, num_frames: int, name: str):
  """(lower source index int[F], fraction f64[F]) of each output frame."""
  src, dst = _check_fps("src_fps", src_fps), _check_fps("dst_fps", dst_fps)
  F = int(num_frames)
  if F < 1:
    raise ValueError(f"num_frames: expected >= 1, got {num_frames}")
  have = num_frames_covered(num_source, src, dst)
  if have < F:
    need = int(np.ceil((F - 1) / dst * src - _TIME_EPS * src)) + 1
    raise ValueError(f"{name}: {num_source} frames at {src:g} fps last {(num_source - 1) / src:.3f} s, "
                     f"{have} frame(s) at {dst:g} fps; expected at least {need} frames for {F} at {dst:g} fps")
  s = np.arange(F, dtype=np.float64) * (src / dst)  # output times in source frames
  i0 = np.minimum(np.floor(s + 1e-9).astype(np.int64), num_source - 1)
  frac = np.clip(s - i0, 0.0, 1.0)
  frac[np.abs(frac) < 1e-9] = 0.0
  return i0, frac


def resample_positions(x, src_fps: float, dst_fps: float = 30.0, num_frames: int | None = None,
                       *, name: str = "positions") -> np.ndarray:
  """Linear resampling along axis 0.

  Args:
    x: f[N, ...] positions (or any quantity that interpolates linearly) at src_fps.
    src_fps, dst_fps: frame rates (> 0).
    num_frames: output frames F (default: every output frame the source covers).
    name: the track's name, for errors.
  Returns:
    f64[F, ...]: x at times k / dst_fps, k = 0..F-1.
  Raises:
    ValueError naming `name` when the source is shorter than F output frames.
  """
  a = np.asarray(x, np.float64)
  if a.ndim < 1 or a.shape[0] < 1:
    raise ValueError(f"{name}: expected at least one frame along axis 0, got shape {a.shape}")
  F = num_frames_covered(a.shape[0], src_fps, dst_fps) if num_frames is None else int(num_frames)
  i0, f = _positions(a.shape[0], src_fps, dst_fps, F, name)
  i1 = np.minimum(i0 + 1, a.shape[0] - 1)
  f = f.reshape((-1,) + (1,) * (a.ndim - 1))
  return a[i0] * (1.0 - f) + a[i1] * f


def _matrix_to_quat(R: np.ndarray) -> np.ndarray:
  """f64[..., 4] unit quaternions (w, x, y, z) of rotation matrices f[..., 3, 3]."""
  from scipy.spatial.transform import Rotation
  xyzw = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
  return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], -1).reshape(R.shape[:-2] + (4,))


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
  from scipy.spatial.transform import Rotation
  xyzw = np.concatenate([q[..., 1:], q[..., :1]], -1).reshape(-1, 4)
  return Rotation.from_quat(xyzw).as_matrix().reshape(q.shape[:-1] + (3, 3))


def slerp(q0, q1, f) -> np.ndarray:
  """Spherical linear interpolation of unit quaternions f[..., 4] (w, x, y, z) at fractions
  f[...] in [0, 1], along the shorter arc (q and -q are the same rotation)."""
  q0, q1 = np.asarray(q0, np.float64), np.asarray(q1, np.float64)
  f = np.asarray(f, np.float64)[..., None]
  dot = np.sum(q0 * q1, -1, keepdims=True)
  q1 = np.where(dot < 0, -q1, q1)
  dot = np.abs(dot)
  theta = np.arccos(np.clip(dot, -1.0, 1.0))
  sin = np.sin(theta)
  small = sin < 1e-9  # (nearly) the same rotation: linear is exact to rounding
  safe = np.where(small, 1.0, sin)
  w0 = np.where(small, 1.0 - f, np.sin((1.0 - f) * theta) / safe)
  w1 = np.where(small, f, np.sin(f * theta) / safe)
  q = w0 * q0 + w1 * q1
  return q / np.linalg.norm(q, axis=-1, keepdims=True)


def resample_rotations(R, src_fps: float, dst_fps: float = 30.0, num_frames: int | None = None,
                       *, name: str = "rotations") -> np.ndarray:
  """Slerp resampling of rotation matrices along axis 0.

  Args:
    R: f[N, ..., 3, 3] rotation matrices at src_fps.
    src_fps, dst_fps, num_frames, name: as `resample_positions`.
  Returns:
    f64[F, ..., 3, 3] rotations at times k / dst_fps.
  """
  m = np.asarray(R, np.float64)
  if m.ndim < 3 or m.shape[-2:] != (3, 3) or m.shape[0] < 1:
    raise ValueError(f"{name}: expected rotation matrices of shape [N, ..., 3, 3], got {m.shape}")
  F = num_frames_covered(m.shape[0], src_fps, dst_fps) if num_frames is None else int(num_frames)
  i0, f = _positions(m.shape[0], src_fps, dst_fps, F, name)
  i1 = np.minimum(i0 + 1, m.shape[0] - 1)
  q = _matrix_to_quat(m)
  q0, q1 = q[i0], q[i1]
  f = f.reshape((-1,) + (1,) * (m.ndim - 3))
  out = _quat_to_matrix(slerp(q0, q1, np.broadcast_to(f, q0.shape[:-1])))
  exact = (f == 0.0).reshape((-1,) + (1,) * (m.ndim - 1))
  return np.where(exact, m[i0], out)  # output frames on a source frame: that frame, untouched
