"""BVH export / import of joint-position motion (host-side numpy).

`joints_to_bvh` solves one rotation per joint from joint positions and writes a
BVH file; `read_bvh` parses any BVH file and `bvh_forward_kinematics` turns
its channels back into joint positions.

Rotation solving (`solve_rotations`), parent first, from the rest offsets o:

- a joint with one child c: the *swing* (minimal rotation) taking the rest bone
  direction, as carried by the parent's global rotation, onto the posed bone
  direction p_c - p_j; the joint's twist about that bone is inherited from the
  parent (zero local twist);
- a joint with several children (pelvis, spine3): the rotation that best maps
  all rest child directions onto the posed ones (Kabsch / SVD on unit
  directions), which fixes the twist;
- a leaf joint: identity local rotation.

Limitation: joint positions alone cannot determine the twist of a bone with a
single child (e.g. forearm roll); the solved twist is the minimal one, so the
BVH plays back the same joint positions (exactly, when bone lengths are
constant and equal to the offsets) but not necessarily the original limb roll.

Conventions: y up; positions in the units of the input (metres for this
project); Euler angles in degrees; every joint's channels are applied in the
listed order as intrinsic rotations (R = R_Z R_X R_Y for `Zrotation Xrotation
Yrotation`); a joint's translation is its OFFSET plus its position channels.
"""
from __future__ import annotations

import os
import warnings
from typing import NamedTuple, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from uniinter_jax import skeleton as sk

_ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
_JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")


class BVH(NamedTuple):
  """A parsed BVH file; joints in file (depth-first) order.

  Attributes:
    offsets: f64[J, 3] OFFSET of each joint from its parent (file units).
    parents: J ints, -1 for the root.
    names: J joint names.
    channels: per joint, its channel names (e.g. ("Zrotation", ...)).
    motion: f64[T, C] channel values per frame, C = total channels.
    frame_time: seconds per frame.
  """
  offsets: np.ndarray
  parents: tuple[int, ...]
  names: tuple[str, ...]
  channels: tuple[tuple[str, ...], ...]
  motion: np.ndarray
  frame_time: float


# --------------------------------------------------------------------------- rotation solving

def _skew(v: np.ndarray) -> np.ndarray:
  z = np.zeros(v.shape[:-1])
  return np.stack([z, -v[..., 2], v[..., 1], v[..., 2], z, -v[..., 0], -v[..., 1], v[..., 0], z],
                  axis=-1).reshape(v.shape[:-1] + (3, 3))


def _unit(v: np.ndarray) -> np.ndarray:
  return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """Minimal rotations f64[..., 3, 3] taking directions a f[..., 3] onto b f[..., 3]."""
  a, b = _unit(np.asarray(a, np.float64)), _unit(np.asarray(b, np.float64))
  a, b = np.broadcast_arrays(a, b)
  v = np.cross(a, b)
  c = np.sum(a * b, axis=-1)
  K = _skew(v)
  anti = c < -1.0 + 1e-9
  denom = np.where(anti, 1.0, 1.0 + c)
  R = np.eye(3) + K + (K @ K) / denom[..., None, None]
  if np.any(anti):  # a half-turn about any axis perpendicular to a
    ax = np.cross(a[anti], np.array([1.0, 0.0, 0.0]))
    alt = np.cross(a[anti], np.array([0.0, 1.0, 0.0]))
    ax = np.where(np.linalg.norm(ax, axis=-1, keepdims=True) > 1e-6, ax, alt)
    ax = _unit(ax)
    R[anti] = 2.0 * ax[..., :, None] * ax[..., None, :] - np.eye(3)
  return R


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
  """Rotations f[T, 3, 3] minimising sum_k |R src_k - dst_k|^2; src f[K, 3], dst f[T, K, 3]."""
  H = np.einsum("tki,kj->tij", dst, src)
  U, _, Vt = np.linalg.svd(H)
  d = np.sign(np.linalg.det(U @ Vt))
  D = np.broadcast_to(np.eye(3), H.shape).copy()
  D[:, 2, 2] = np.where(d == 0, 1.0, d)
  return U @ D @ Vt


def solve_rotations(joints: np.ndarray, parents: Sequence[int], offsets: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
  """Per-joint rotations from joint positions (see the module docstring).

  Args:
    joints: f[T, J, 3] joint positions.
    parents: J ints, -1 for the root, parents[j] < j.
    offsets: f[J, 3] rest offsets of each joint from its parent (directions
      matter; lengths do not).
  Returns:
    (global f64[T, J, 3, 3], local f64[T, J, 3, 3]) rotations; global_j =
    global_parent(j) local_j, and the posed bone j -> c is ~ global_j offsets[c].
  """
  p = np.asarray(joints, np.float64)
  T, J, _ = p.shape
  o = np.asarray(offsets, np.float64)
  children = [[c for c in range(J) if parents[c] == j] for j in range(J)]
  G = np.zeros((T, J, 3, 3))
  L = np.zeros((T, J, 3, 3))
  eye = np.broadcast_to(np.eye(3), (T, 3, 3))
  for j in range(J):
    Gp = eye if parents[j] < 0 else G[:, parents[j]]
    ch = children[j]
    if not ch:
      G[:, j] = Gp
    elif len(ch) == 1:
      c = ch[0]
      a = np.einsum("tab,b->ta", Gp, o[c])
      G[:, j] = swing(a, p[:, c] - p[:, j]) @ Gp
    else:
      G[:, j] = _kabsch(_unit(o[ch]), _unit(p[:, ch] - p[:, j:j + 1]))
    L[:, j] = np.swapaxes(Gp, -1, -2) @ G[:, j]
  return G, L


# --------------------------------------------------------------------------- writing

def _check_joints(name: str, joints, J: int | None = None) -> np.ndarray:
  arr = np.asarray(joints, np.float64)
  if arr.ndim != 3 or arr.shape[-1] != 3 or (J is not None and arr.shape[1] != J):
    want = f"[T, {J if J is not None else 'J'}, 3]"
    raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
  if not np.all(np.isfinite(arr)):
    raise ValueError(f"{name}: expected finite values")
  return arr


def default_offsets(joints: np.ndarray, parents: Sequence[int] = sk.PARENTS,
                    rest_offsets: np.ndarray | None = None) -> np.ndarray:
  """Rest offsets f64[J, 3] taken from the input itself.

  Each bone's length is its median over the frames; its direction is the bone's direction
  in the first frame where it has a length (so the rest pose is the clip's own first frame:
  a clip whose bones are rigid plays back exactly, whatever its skeleton's proportions and
  rest directions). With `rest_offsets` (e.g. `skeleton.REST_OFFSETS`, the SMPL T-pose) the
  directions come from it instead; joint positions then round-trip exactly only where the
  input's bone directions at a branching joint (pelvis, spine3) match those rest directions.
  """
  p = _check_joints("joints", joints, len(parents))
  out = np.zeros((len(parents), 3))
  for j, par in enumerate(parents):
    if par < 0:
      continue
    bone = p[:, j] - p[:, par]
    lengths = np.linalg.norm(bone, axis=-1)
    length = float(np.median(lengths))
    if rest_offsets is not None:
      direction = _unit(np.asarray(rest_offsets[j], np.float64))
    else:
      nonzero = np.flatnonzero(lengths > 1e-9)
      direction = _unit(bone[nonzero[0]]) if nonzero.size else _unit(np.asarray(sk.REST_OFFSETS[j], np.float64))
    out[j] = direction * length
  return out


def joints_to_bvh(joints: np.ndarray, path: str | os.PathLike, fps: float = 30.0,
                  offsets: np.ndarray | None = None, *, parents: Sequence[int] = sk.PARENTS,
                  names: Sequence[str] = sk.JOINT_NAMES) -> BVH:
  """Writes joint positions as a BVH file (rotations solved by `solve_rotations`).

  Args:
    joints: f[T, 22, 3] joint positions (metres, y up; SMPL-22 order by default).
    path: output .bvh file.
    fps: frames per second (> 0).
    offsets: f[22, 3] rest offsets from the parent (the BVH OFFSETs, the rest
      pose that zero rotations reproduce); default `default_offsets(joints)`: the
      clip's own first-frame bone directions at its median bone lengths, so rigid
      input plays back exactly (pass `default_offsets(joints, rest_offsets=
      skeleton.REST_OFFSETS)` for an SMPL T-pose rest).
    parents, names: the skeleton (default SMPL-22).
  Returns:
    the written BVH (as `read_bvh` would return it, before rounding to text).
  Raises:
    ValueError naming the argument for wrong shapes or values.
  """
  J = len(parents)
  if len(names) != J:
    raise ValueError(f"names: expected {J} names, got {len(names)}")
  p = _check_joints("joints", joints, J)
  if not np.isfinite(fps) or fps <= 0:
    raise ValueError(f"fps: expected a number > 0, got {fps!r}")
  if offsets is None:
    offsets = default_offsets(p, parents)
  offsets = np.asarray(offsets, np.float64)
  if offsets.shape != (J, 3):
    raise ValueError(f"offsets: expected shape [{J}, 3], got {offsets.shape}")
  offsets = offsets.copy()
  offsets[0] = 0.0
  _, L = solve_rotations(p, parents, offsets)
  T = p.shape[0]
  with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # gimbal lock warnings: the matrix still round-trips
    eul = Rotation.from_matrix(L.reshape(-1, 3, 3)).as_euler("ZXY", degrees=True).reshape(T, J, 3)

  children = [[c for c in range(J) if parents[c] == j] for j in range(J)]
  order: list[int] = []
  lines = ["HIERARCHY"]

  def emit(j: int, depth: int) -> None:
    ind = "\t" * depth
    order.append(j)
    kind = "ROOT" if parents[j] < 0 else "JOINT"
    chans = _ROOT_CHANNELS if parents[j] < 0 else _JOINT_CHANNELS
    lines.append(f"{ind}{kind} {names[j]}")
    lines.append(f"{ind}{{")
    lines.append(f"{ind}\tOFFSET {offsets[j, 0]:.6f} {offsets[j, 1]:.6f} {offsets[j, 2]:.6f}")
    lines.append(f"{ind}\tCHANNELS {len(chans)} {' '.join(chans)}")
    if children[j]:
      for c in children[j]:
        emit(c, depth + 1)
    else:
      end = 0.5 * offsets[j]
      lines.append(f"{ind}\tEnd Site")
      lines.append(f"{ind}\t{{")
      lines.append(f"{ind}\t\tOFFSET {end[0]:.6f} {end[1]:.6f} {end[2]:.6f}")
      lines.append(f"{ind}\t}}")
    lines.append(f"{ind}}}")

  roots = [j for j in range(J) if parents[j] < 0]
  if len(roots) != 1:
    raise ValueError(f"parents: expected exactly one root, got {len(roots)}")
  emit(roots[0], 0)
  cols = []
  for j in order:
    if parents[j] < 0:
      cols.append(p[:, j] - offsets[j])
    cols.append(eul[:, j])
  motion = np.concatenate(cols, axis=1)
  lines += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / fps:.8f}"]
  lines += [" ".join(f"{v:.6f}" for v in row) for row in motion]
  with open(path, "w") as fh:
    fh.write("\n".join(lines) + "\n")
  new_index = {j: i for i, j in enumerate(order)}
  return BVH(offsets=offsets[order], parents=tuple(new_index[parents[j]] if parents[j] >= 0 else -1 for j in order),
             names=tuple(names[j] for j in order),
             channels=tuple(_ROOT_CHANNELS if parents[j] < 0 else _JOINT_CHANNELS for j in order),
             motion=motion, frame_time=1.0 / fps)


# --------------------------------------------------------------------------- reading

def read_bvh(path: str | os.PathLike) -> BVH:
  """Parses a BVH file (any skeleton, any channel orders; End Sites are skipped).

  Returns:
    BVH with joints in file order.
  Raises:
    ValueError naming the path for a malformed file.
  """
  path = os.fspath(path)
  with open(path) as fh:
    text = fh.read()
  if "MOTION" not in text:
    raise ValueError(f"path: {path}: no MOTION section")
  head, motion_text = text.split("MOTION", 1)
  tok = head.split()
  offsets, parents, names, channels = [], [], [], []
  stack: list[int] = []  # joint index per open brace, -2 for an End Site
  i = 0
  pending = None
  try:
    while i < len(tok):
      t = tok[i]
      if t in ("ROOT", "JOINT"):
        pending = tok[i + 1]
        i += 2
      elif t == "End":
        pending = "__end__"
        i += 2
      elif t == "{":
        if pending == "__end__":
          stack.append(-2)
        else:
          par = next((s for s in reversed(stack) if s >= 0), -1)
          names.append(pending)
          parents.append(par)
          offsets.append(np.zeros(3))
          channels.append(())
          stack.append(len(names) - 1)
        pending = None
        i += 1
      elif t == "}":
        stack.pop()
        i += 1
      elif t == "OFFSET":
        vals = np.array([float(x) for x in tok[i + 1:i + 4]])
        if stack and stack[-1] >= 0:
          offsets[stack[-1]] = vals
        i += 4
      elif t == "CHANNELS":
        n = int(tok[i + 1])
        channels[stack[-1]] = tuple(tok[i + 2:i + 2 + n])
        i += 2 + n
      else:  # HIERARCHY and anything unknown
        i += 1
    mlines = [ln for ln in motion_text.strip().splitlines() if ln.strip()]
    frames = int(mlines[0].split(":")[1])
    frame_time = float(mlines[1].split(":")[1])
    data = np.array([[float(x) for x in ln.split()] for ln in mlines[2:2 + frames]], np.float64)
  except (IndexError, ValueError) as e:
    raise ValueError(f"path: {path}: malformed BVH ({e})") from e
  C = sum(len(c) for c in channels)
  if data.shape != (frames, C) and not (frames == 0 and data.size == 0):
    raise ValueError(f"path: {path}: expected {frames} frames of {C} channels, got {data.shape}")
  return BVH(offsets=np.array(offsets).reshape(-1, 3), parents=tuple(parents), names=tuple(names),
             channels=tuple(channels), motion=data.reshape(frames, C), frame_time=frame_time)


def bvh_forward_kinematics(offsets, parents=None, channels=None, motion=None) -> np.ndarray:
  """Joint positions from BVH channels: pass a `BVH` or its four fields.

  Args:
    offsets: f[J, 3] (or a BVH).
    parents: J ints, -1 for the root, parents before children.
    channels: per joint, its channel names.
    motion: f[T, C] channel values (degrees for rotations).
  Returns:
    f32[T, J, 3] joint positions (file units), joints in the given order.
  """
  if isinstance(offsets, BVH):
    offsets, parents, channels, motion = offsets.offsets, offsets.parents, offsets.channels, offsets.motion
  offsets = np.asarray(offsets, np.float64)
  motion = np.asarray(motion, np.float64)
  J = len(parents)
  if offsets.shape != (J, 3):
    raise ValueError(f"offsets: expected shape [{J}, 3], got {offsets.shape}")
  if len(channels) != J:
    raise ValueError(f"channels: expected {J} entries, got {len(channels)}")
  C = sum(len(c) for c in channels)
  if motion.ndim != 2 or motion.shape[1] != C:
    raise ValueError(f"motion: expected shape [T, {C}], got {motion.shape}")
  T = motion.shape[0]
  G = np.zeros((T, J, 3, 3))
  P = np.zeros((T, J, 3))
  col = 0
  for j in range(J):
    trans = np.broadcast_to(offsets[j], (T, 3)).copy()
    R = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
    for ch in channels[j]:
      v = motion[:, col]
      col += 1
      axis = "XYZ".index(ch[0].upper())
      if ch[1:].lower() == "position":
        trans[:, axis] += v
      elif ch[1:].lower() == "rotation":
        R = R @ Rotation.from_euler("XYZ"[axis], v[:, None], degrees=True).as_matrix().reshape(T, 3, 3)
      else:
        raise ValueError(f"channels: unknown channel {ch!r} of joint {j}")
    par = parents[j]
    if par < 0:
      G[:, j] = R
      P[:, j] = trans
    else:
      G[:, j] = G[:, par] @ R
      P[:, j] = P[:, par] + np.einsum("tab,tb->ta", G[:, par], trans)
  return P.astype(np.float32)
