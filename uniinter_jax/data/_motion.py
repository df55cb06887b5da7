"""Procedural SMPL-22 motion: forward kinematics, walk cycles, two-bone arm IK.

All in world metres, y up, 30 fps; an unrotated body faces +z with its left
side at +x (as `uniinter_jax.skeleton`). Joints come from forward kinematics
of `skeleton.REST_OFFSETS` (times a per-subject scale), so bone lengths are
exactly constant; arms driven by IK keep their lengths by construction.
numpy only.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from uniinter_jax import skeleton as sk

FPS = 30.0
_FOOT_JOINTS = [sk.LEFT_ANKLE, sk.RIGHT_ANKLE, sk.LEFT_FOOT, sk.RIGHT_FOOT]


def _rotation(a, axis: int) -> np.ndarray:
  """f64[..., 3, 3] rotations about coordinate `axis` by angle(s) a (radians), right-handed."""
  a = np.asarray(a, np.float64)
  c, s = np.cos(a), np.sin(a)
  i, j = [(1, 2), (2, 0), (0, 1)][axis]  # the rotated plane, i -> j
  m = np.zeros(a.shape + (3, 3))
  m[..., axis, axis] = 1.0
  m[..., i, i], m[..., i, j] = c, -s
  m[..., j, i], m[..., j, j] = s, c
  return m


def rot_x(a):
  """f64[..., 3, 3] rotations about x by angle(s) a (radians)."""
  return _rotation(a, 0)


def rot_y(a):
  """f64[..., 3, 3] rotations about y (up); rot_y(a) maps +z to (sin a, 0, cos a)."""
  return _rotation(a, 1)


def rot_z(a):
  """f64[..., 3, 3] rotations about z."""
  return _rotation(a, 2)


def yaw_of(direction_xz) -> float:
  """Yaw (radians) that turns the body's +z towards a 2-D floor direction (x, z)."""
  return float(np.arctan2(direction_xz[0], direction_xz[1]))


def heading_vectors(yaw):
  """(forward, left) f64[..., 3] unit floor vectors for yaw(s)."""
  yaw = np.asarray(yaw, np.float64)
  fwd = np.stack([np.sin(yaw), np.zeros_like(yaw), np.cos(yaw)], -1)
  left = np.stack([np.cos(yaw), np.zeros_like(yaw), -np.sin(yaw)], -1)
  return fwd, left


@dataclasses.dataclass
class Plan:
  """Per-frame root trajectory of one person.

  root_xz: f64[T, 2] pelvis floor position (x, z), metres.
  yaw: f64[T] heading, radians.
  dist: f64[T] walked distance (drives the gait phase), metres; negative
    increments walk backwards.
  amp: f64[T] gait amplitude in [0, 1] (0 = standing).
  """
  root_xz: np.ndarray
  yaw: np.ndarray
  dist: np.ndarray
  amp: np.ndarray

  @classmethod
  def standing(cls, T: int, xz, yaw: float) -> "Plan":
    return cls(np.tile(np.asarray(xz, np.float64), (T, 1)), np.full(T, float(yaw)),
               np.zeros(T), np.zeros(T))


def smooth_polyline(waypoints: np.ndarray, step: float = 0.02) -> np.ndarray:
  """Chaikin-smoothed, densely resampled polyline f64[M, 2] through the endpoints."""
  p = np.asarray(waypoints, np.float64)
  for _ in range(3):
    if len(p) < 3:
      break
    q = [p[0]]
    for a, b in zip(p[:-1], p[1:]):
      q += [0.75 * a + 0.25 * b, 0.25 * a + 0.75 * b]
    q.append(p[-1])
    p = np.asarray(q)
  seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
  cum = np.concatenate([[0.0], np.cumsum(seg)])
  n = max(2, int(np.ceil(cum[-1] / step)) + 1)
  s = np.linspace(0.0, cum[-1], n)
  return np.stack([np.interp(s, cum, p[:, 0]), np.interp(s, cum, p[:, 1])], 1)


def path_length(waypoints) -> float:
  """Length (metres) of the smoothed path through `waypoints` f[K, 2]."""
  p = smooth_polyline(waypoints)
  return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def walk(plan: Plan, waypoints, t_start: int, speed: float, backward: bool = False) -> int:
  """Walks `plan` along `waypoints` f[K, 2] from frame t_start, in place.

  Speed ramps up over ~0.3 s and down before the end (|decel| 2.5 m/s^2);
  frames after arrival stand at the last waypoint. `backward` walks facing
  away from the direction of travel. Returns the arrival frame (may be T).
  """
  T = len(plan.yaw)
  p = smooth_polyline(waypoints)
  seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
  cum = np.concatenate([[0.0], np.cumsum(seg)])
  total = cum[-1]
  dt = 1.0 / FPS
  s, vel, t_arrive = 0.0, 0.0, T
  d0 = plan.dist[t_start - 1] if t_start > 0 else 0.0
  yaw_prev = plan.yaw[t_start - 1] if t_start > 0 else None
  n = T - t_start
  arc, speeds = np.empty(n), np.empty(n)
  for i, t in enumerate(range(t_start, T)):  # the arc length walked by each frame
    if s < total - 1e-6:
      vel = min(speed, vel + speed * dt / 0.3, np.sqrt(2.0 * 2.5 * max(total - s, 0.0)) + 0.05)
      s = min(total, s + vel * dt)
    else:
      vel = 0.0
      t_arrive = min(t_arrive, t)
    arc[i], speeds[i] = s, vel
  # positions and headings of all frames at once (np.interp of an array is, value by value,
  # np.interp of each element)
  x, z = np.interp(arc, cum, p[:, 0]), np.interp(arc, cum, p[:, 1])
  a, b = np.maximum(arc - 0.1, 0.0), np.minimum(arc + 0.1, total)
  heading = np.arctan2(np.interp(b, cum, p[:, 0]) - np.interp(a, cum, p[:, 0]),
                       np.interp(b, cum, p[:, 1]) - np.interp(a, cum, p[:, 1])) + (np.pi if backward else 0.0)
  moving = b - a > 1e-6
  for i in range(n):
    if moving[i]:
      y = heading[i]
    else:
      y = yaw_prev if yaw_prev is not None else 0.0
    if yaw_prev is not None:  # unwrap, then ease the turn rate
      y = yaw_prev + np.arctan2(np.sin(y - yaw_prev), np.cos(y - yaw_prev))
      y = yaw_prev + min(max(y - yaw_prev, -0.12), 0.12)
    yaw_prev = y
    plan.yaw[t_start + i] = y
  plan.root_xz[t_start:] = np.stack([x, z], 1)
  plan.dist[t_start:] = d0 + (-arc if backward else arc)
  plan.amp[t_start:] = np.clip(speeds / (0.6 * speed), 0.0, 1.0)
  if t_arrive == T and s >= total - 1e-6:
    t_arrive = T - 1
  return t_arrive


def ramp(T: int, t0: float, t1: float) -> np.ndarray:
  """f64[T] smoothstep from 0 (t <= t0) to 1 (t >= t1)."""
  t = np.arange(T, dtype=np.float64)
  u = np.clip((t - t0) / max(t1 - t0, 1e-6), 0.0, 1.0)
  return u * u * (3.0 - 2.0 * u)


def forward_kinematics(plan: Plan, scale: float, squat=None, bend=None) -> np.ndarray:
  """Walk-cycle joints f64[T, 22, 3] with feet on the floor (min foot joint y = 0).

  Args:
    plan: root trajectory and gait drive.
    scale: per-subject bone scale (0.9-1.1).
    squat: f[T] knee-bend angle alpha (radians; hips -alpha, knees 2 alpha,
      ankles -alpha keep the feet flat), or None.
    bend: f[T] forward spine flexion (radians, spread over the 3 spine joints).
  """
  T = len(plan.yaw)
  off = sk.REST_OFFSETS.astype(np.float64) * scale
  l1 = float(np.linalg.norm(off[sk.LEFT_KNEE]))
  l2 = float(np.linalg.norm(off[sk.LEFT_ANKLE]))
  stride = 1.3 * scale
  duty = 0.6  # fraction of the gait cycle a foot is planted
  reach = duty * stride / 2.0
  w = plan.amp
  alpha = np.zeros(T) if squat is None else np.asarray(squat, np.float64)
  beta = np.zeros(T) if bend is None else np.asarray(bend, np.float64)
  local = np.broadcast_to(np.eye(3), (T, 22, 3, 3)).copy()

  def leg_angles(cycle):
    # stance: the foot moves back linearly (planted while the pelvis advances);
    # swing: it swings forward with the knee flexed
    c = np.mod(cycle, 1.0)
    stance = c < duty
    u = np.clip(c / duty, 0.0, 1.0)
    v = np.clip((c - duty) / (1.0 - duty), 0.0, 1.0)
    f = np.where(stance, reach * (1.0 - 2.0 * u), -reach * np.cos(np.pi * v)) * w
    knee = (0.08 + np.where(stance, 0.0, 0.95 * np.sin(np.pi * v))) * w
    A = l1 + l2 * np.cos(knee)
    B = l2 * np.sin(knee)
    R = np.hypot(A, B)
    hip = np.arctan2(B, A) + np.arcsin(np.clip(f / R, -1.0, 1.0))
    return hip, knee

  h_l, k_l = leg_angles(plan.dist / stride)
  h_r, k_r = leg_angles(plan.dist / stride + 0.5)
  local[:, sk.LEFT_HIP] = rot_x(-h_l - alpha)
  local[:, sk.RIGHT_HIP] = rot_x(-h_r - alpha)
  local[:, sk.LEFT_KNEE] = rot_x(k_l + 2.0 * alpha)
  local[:, sk.RIGHT_KNEE] = rot_x(k_r + 2.0 * alpha)
  local[:, sk.LEFT_ANKLE] = rot_x(h_l - k_l - alpha)  # keeps the foot flat
  local[:, sk.RIGHT_ANKLE] = rot_x(h_r - k_r - alpha)
  for j in (sk.SPINE1, sk.SPINE2, sk.SPINE3):
    local[:, j] = rot_x(beta / 3.0)
  local[:, sk.NECK] = rot_x(-beta / 4.0)
  local[:, sk.LEFT_SHOULDER] = rot_x(0.8 * h_l) @ rot_z(np.full(T, -1.35))
  local[:, sk.RIGHT_SHOULDER] = rot_x(0.8 * h_r) @ rot_z(np.full(T, 1.35))
  local[:, sk.LEFT_ELBOW] = rot_y(np.full(T, -0.3))
  local[:, sk.RIGHT_ELBOW] = rot_y(np.full(T, 0.3))
  glob = np.zeros((T, 22, 3, 3))
  pos = np.zeros((T, 22, 3))
  glob[:, 0] = rot_y(plan.yaw)
  for j in range(1, 22):
    p = sk.PARENTS[j]
    glob[:, j] = glob[:, p] @ local[:, j]
    pos[:, j] = pos[:, p] + np.einsum("tij,j->ti", glob[:, p], off[j])
  pos[:, :, 0] += plan.root_xz[:, None, 0]
  pos[:, :, 2] += plan.root_xz[:, None, 1]
  pos[:, :, 1] -= pos[:, _FOOT_JOINTS, 1].min(axis=1)[:, None]
  return pos


def arm_ik(joints: np.ndarray, side: int, target: np.ndarray, weight: np.ndarray,
           yaw: np.ndarray) -> np.ndarray:
  """Two-bone IK of one arm towards a blended target; returns new joints f64[T, 22, 3].

  Args:
    joints: f64[T, 22, 3] (shoulders fixed; elbow and wrist are replaced).
    side: 0 = left arm, 1 = right arm.
    target: f[T, 3] world wrist target (metres).
    weight: f[T] blend in [0, 1] between the FK wrist and the target (0 = FK).
    yaw: f[T] body heading for the elbow pole (down, out and back).
  """
  s_j, e_j, w_j = ((sk.LEFT_SHOULDER, sk.LEFT_ELBOW, sk.LEFT_WRIST) if side == 0 else
                   (sk.RIGHT_SHOULDER, sk.RIGHT_ELBOW, sk.RIGHT_WRIST))
  out = joints.copy()
  sel = np.asarray(weight) > 1e-6
  if not sel.any():
    return out
  S = joints[sel, s_j]
  a = np.linalg.norm(joints[sel, e_j] - S, axis=-1)
  b = np.linalg.norm(joints[sel, w_j] - joints[sel, e_j], axis=-1)
  wt = np.asarray(weight)[sel, None]
  W = (1.0 - wt) * joints[sel, w_j] + wt * np.asarray(target, np.float64)[sel]
  v = W - S
  d = np.linalg.norm(v, axis=-1)
  u = v / np.maximum(d, 1e-9)[:, None]
  d = np.clip(d, np.abs(a - b) + 1e-3, a + b - 1e-4)
  fwd, left = heading_vectors(np.asarray(yaw)[sel])
  out_dir = left if side == 0 else -left
  pole = np.array([0.0, -1.0, 0.0]) + 0.6 * out_dir - 0.3 * fwd
  pole = pole - np.sum(pole * u, -1, keepdims=True) * u
  alt = out_dir - np.sum(out_dir * u, -1, keepdims=True) * u
  bad = np.linalg.norm(pole, axis=-1) < 1e-3
  pole[bad] = alt[bad]
  pole /= np.linalg.norm(pole, axis=-1, keepdims=True)
  cos_a = np.clip((a * a + d * d - b * b) / (2.0 * a * d), -1.0, 1.0)
  E = S + a[:, None] * (cos_a[:, None] * u + np.sqrt(1.0 - cos_a ** 2)[:, None] * pole)
  out[sel, e_j] = E
  out[sel, w_j] = S + d[:, None] * u
  return out
