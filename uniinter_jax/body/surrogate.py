"""The built-in body surrogate used when no SMPL / SMPL-X model file is given.

Points on capsules around the 21 bones of the SMPL-22 skeleton (the same
surrogate the synthetic benchmark uses: `uniinter_jax.data.synthetic.body_points`);
every point has a fixed bone, position along it and angle around it, so the
cloud moves rigidly with the bones. Host-side numpy (it draws random
assignments from `seed`).
"""
from __future__ import annotations

import numpy as np

from uniinter_jax import _validate
from uniinter_jax import skeleton as sk
from uniinter_jax.data.synthetic import body_points as _body_points


def surrogate_points(joints: np.ndarray, num_points: int, seed: int = 0) -> np.ndarray:
  """Capsule-surrogate body surface points that follow `joints`.

  Args:
    joints: f[T, 22, 3] joint positions in metres (y up), SMPL-22 order.
    num_points: N >= 1, points per frame.
    seed: the per-point assignment (bone, position, angle) is a pure function
      of it; the same seed gives corresponding points across calls.
  Returns:
    f32[T, N, 3] metres.
  Raises:
    ValueError naming the argument for a wrong shape or a bad `num_points`.
  """
  _validate.check_rank_tail("joints", joints, (sk.NUM_JOINTS, 3), rank=3)
  _validate.check_finite("joints", joints)
  if int(num_points) != num_points or num_points < 1:
    raise ValueError(f"num_points: expected an integer >= 1, got {num_points!r}")
  return _body_points(np.asarray(joints), int(num_points), np.random.default_rng(seed))
