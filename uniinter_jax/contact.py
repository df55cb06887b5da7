"""Hand-object contact: the peers' per-frame rule (OMOMO / CHOIS `evaluation_metrics.py`).

Shared geometry below both the metrics (`uniinter_jax.eval.metrics.contact_scores`) and the
data readers (ground-truth contact labels), so neither imports the other. Numpy in, numpy
out; lengths in metres, y up (the rule is a 3-D distance, so the up axis does not enter).
"""
from __future__ import annotations

import numpy as np

from uniinter_jax import skeleton as sk

CONTACT_THRESHOLD_WRIST = 0.10   # m: 22-joint skeletons, wrists 20 / 21 ("use_joints24=False")
CONTACT_THRESHOLD_FINGER = 0.05  # m: with middle-finger joints ("use_joints24=True")


def _joints(name, x):
  a = np.asarray(x, np.float64)
  if a.ndim != 3 or a.shape[1] < sk.NUM_JOINTS or a.shape[2] != 3:
    raise ValueError(f"{name}: expected shape (T, >=22, 3), got {a.shape}")
  if a.shape[0] < 1:
    raise ValueError(f"{name}: expected at least 1 frame, got {a.shape[0]}")
  if not np.all(np.isfinite(a)):
    raise ValueError(f"{name}: expected finite values")
  return a


def hand_object_distance(joints, object_points, hands=sk.WRISTS, mask=None) -> np.ndarray:
  """f[T, H]: min distance (metres) from each hand joint to the object's points.

  Args:
    joints: f[T, 22, 3] metres.
    object_points: f[T, N, 3] per frame, N >= 1, same frame as the joints.
    hands: joint index per hand (default the wrists 20 / 21).
    mask: optional bool[T, N]; False points are ignored (inf where a frame has none).
  The [T, H, N] distances are computed in chunks of frames (about 100 MB at most).
  """
  j = _joints("joints", joints)
  o = np.asarray(object_points, np.float64)
  if o.ndim != 3 or o.shape[0] != j.shape[0] or o.shape[2] != 3 or o.shape[1] < 1:
    raise ValueError(f"object_points: expected shape ({j.shape[0]}, N >= 1, 3), got {o.shape}")
  if mask is not None and np.shape(mask) != o.shape[:2]:
    raise ValueError(f"mask: expected shape {o.shape[:2]}, got {np.shape(mask)}")
  hand = j[:, list(hands)]  # T, H, 3
  T, H, N = hand.shape[0], hand.shape[1], o.shape[1]
  out = np.empty((T, H))
  chunk = max(1, (1 << 22) // (H * N))
  for s in range(0, T, chunk):
    e = min(T, s + chunk)
    d2 = np.sum((hand[s:e, :, None, :] - o[s:e, None, :, :]) ** 2, axis=-1)  # [t, H, N]
    if mask is not None:
      d2 = np.where(np.asarray(mask, bool)[s:e, None, :], d2, np.inf)
    out[s:e] = np.sqrt(d2.min(axis=-1))
  return out


def hand_contact(joints, object_points, mask=None, *, threshold: float = CONTACT_THRESHOLD_WRIST,
                 hand_joints=sk.WRISTS) -> np.ndarray:
  """bool[T, H]: per frame and hand, contact = min distance to the (unmasked) points < threshold.

  The peers' per-frame contact rule (OMOMO / CHOIS); all False when there are
  no points. Used for ground-truth contact labels by the data readers and the
  synthetic benchmark, and by `contact_scores`.
  """
  o = np.asarray(object_points)
  if o.ndim == 3 and o.shape[1] == 0:
    j = _joints("joints", joints)
    if o.shape[0] != j.shape[0] or o.shape[2] != 3:
      raise ValueError(f"object_points: expected shape ({j.shape[0]}, N, 3), got {o.shape}")
    return np.zeros((j.shape[0], len(hand_joints)), bool)
  return hand_object_distance(joints, o, hand_joints, mask) < threshold
