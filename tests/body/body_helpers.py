"""Helpers of the body tests: a small synthetic SMPL-format model and a numpy LBS."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from uniinter_jax import skeleton as sk

V_PER_JOINT = 3
NUM_BETAS = 10


def make_model_dict(seed: int = 0) -> dict[str, np.ndarray]:
  """SMPL .npz keys for a 22-joint, 66-vertex model around the SMPL-22 rest skeleton."""
  rng = np.random.default_rng(seed)
  J = sk.NUM_JOINTS
  V = J * V_PER_JOINT
  rest = sk.rest_pose()
  own = np.repeat(np.arange(J), V_PER_JOINT)
  v_template = rest[own] + rng.normal(0.0, 0.03, (V, 3))
  J_regressor = np.zeros((J, V))
  for j in range(J):
    J_regressor[j, own == j] = rng.dirichlet(np.ones(V_PER_JOINT))
  weights = np.zeros((V, J))
  for v in range(V):
    j = own[v]
    weights[v, j] = 0.6 + rng.uniform()
    weights[v, max(sk.PARENTS[j], 0)] += 0.4 * rng.uniform()
    weights[v, rng.integers(J)] += 0.1 * rng.uniform()
  weights /= weights.sum(1, keepdims=True)
  kintree = np.stack([np.array(sk.PARENTS), np.arange(J)]).astype(np.int64)
  f = rng.integers(0, V, (40, 3)).astype(np.int64)
  return dict(v_template=v_template, shapedirs=rng.normal(0.0, 0.01, (V, 3, NUM_BETAS)),
              posedirs=rng.normal(0.0, 0.002, (V, 3, 9 * (J - 1))), J_regressor=J_regressor,
              weights=weights, kintree_table=kintree, f=f)


def numpy_lbs(d: dict, betas, pose, transl):
  """An independent loop-based numpy LBS: (vertices f64[V, 3], joints f64[J, 3])."""
  parents = [int(p) for p in d["kintree_table"][0]]
  parents[0] = -1
  J = len(parents)
  sd = d["shapedirs"][:, :, :len(betas)]
  v_shaped = d["v_template"] + sd @ np.asarray(betas, np.float64)
  Jr = np.asarray(d["J_regressor"].toarray() if hasattr(d["J_regressor"], "toarray") else d["J_regressor"])
  rest = Jr @ v_shaped
  R = [Rotation.from_rotvec(pose[j]).as_matrix() for j in range(J)]
  feat = np.concatenate([(R[j] - np.eye(3)).ravel() for j in range(1, J)])
  v_posed = v_shaped + d["posedirs"] @ feat
  G = []
  for j in range(J):
    M = np.eye(4)
    M[:3, :3] = R[j]
    M[:3, 3] = rest[j] - (rest[parents[j]] if parents[j] >= 0 else 0.0)
    G.append(M if parents[j] < 0 else G[parents[j]] @ M)
  joints = np.array([g[:3, 3] for g in G]) + transl
  A = []
  for j in range(J):
    M = G[j].copy()
    M[:3, 3] -= G[j][:3, :3] @ rest[j]
    A.append(M)
  verts = np.zeros_like(v_posed)
  for v in range(len(v_posed)):
    Tv = sum(d["weights"][v, j] * A[j] for j in range(J))
    verts[v] = Tv[:3, :3] @ v_posed[v] + Tv[:3, 3]
  return verts + transl, joints
