"""BVH export, import and forward kinematics."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uniinter_jax import skeleton as sk
from uniinter_jax.body import bvh


def _fk(local_rotvec, root, offsets):
  """Joints f64[T, 22, 3] of local rotations f[T, 22, 3] on `offsets` (constant bone lengths)."""
  T = local_rotvec.shape[0]
  R = Rotation.from_rotvec(local_rotvec.reshape(-1, 3)).as_matrix().reshape(T, 22, 3, 3)
  G = np.zeros_like(R)
  P = np.zeros((T, 22, 3))
  for j in range(22):
    p = sk.PARENTS[j]
    if p < 0:
      G[:, j], P[:, j] = R[:, j], root
    else:
      G[:, j] = G[:, p] @ R[:, j]
      P[:, j] = P[:, p] + np.einsum("tab,b->ta", G[:, p], offsets[j])
  return P


def _motion(seed=0, T=6, scale=0.6, offsets=sk.REST_OFFSETS):
  rng = np.random.default_rng(seed)
  rot = rng.normal(0.0, scale, (T, 22, 3))
  root = rng.normal(0.0, 1.0, (T, 3)) + [0.0, 0.9, 0.0]
  return _fk(rot, root, np.asarray(offsets, np.float64))


def _to_skeleton_order(b: bvh.BVH, joints):
  return joints[:, [b.names.index(n) for n in sk.JOINT_NAMES]]


@pytest.mark.parametrize("seed", [0, 1])
def test_round_trip_joints(tmp_path, seed):
  joints = _motion(seed)
  path = tmp_path / "m.bvh"
  written = bvh.joints_to_bvh(joints, path, fps=30)
  b = bvh.read_bvh(path)
  assert b.names[0] == "pelvis" and set(b.names) == set(sk.JOINT_NAMES)
  assert b.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
  assert all(len(c) == 3 for c in b.channels[1:])
  assert b.motion.shape == (6, 6 + 3 * 21) and abs(b.frame_time - 1 / 30) < 1e-7
  assert b.parents == written.parents
  np.testing.assert_allclose(b.offsets, written.offsets, atol=1e-6)
  # offsets: the clip's own first-frame bones (written to 6 decimals: 1e-6 m)
  bones0 = np.array([joints[0, j] - joints[0, p] if p >= 0 else np.zeros(3) for j, p in enumerate(sk.PARENTS)])
  np.testing.assert_allclose(_to_skeleton_order(b, b.offsets[None])[0], bones0, rtol=0, atol=1e-6)
  out = _to_skeleton_order(b, bvh.bvh_forward_kinematics(b))
  err = np.linalg.norm(out - joints, axis=-1).max()
  assert err < 1e-3, err
  assert err < 1e-5, err  # in fact exact to the text precision


def _foreign_offsets(seed=7):
  """A 22-joint skeleton of other proportions and rest directions than SMPL's: every bone
  turned by up to ~50 degrees and scaled by 0.7-1.4."""
  rng = np.random.default_rng(seed)
  turn = Rotation.from_rotvec(rng.normal(0.0, 0.5, (22, 3))).as_matrix()
  return np.einsum("jab,jb->ja", turn, np.asarray(sk.REST_OFFSETS, np.float64)) * rng.uniform(0.7, 1.4, (22, 1))


def test_rigid_clip_with_foreign_rest_directions_round_trips(tmp_path):
  """Default offsets from the clip's own first frame: a rigid clip plays back exactly,
  whatever its rest directions (the SMPL rest directions would not: > 1 mm here)."""
  offsets = _foreign_offsets()
  joints = _motion(5, T=20, scale=0.5, offsets=offsets)
  lengths = np.linalg.norm(joints[:, 1:] - joints[:, list(sk.PARENTS[1:])], axis=-1)
  assert np.ptp(lengths, axis=0).max() < 1e-12  # rigid
  bvh.joints_to_bvh(joints, tmp_path / "m.bvh")
  b = bvh.read_bvh(tmp_path / "m.bvh")
  err = np.linalg.norm(_to_skeleton_order(b, bvh.bvh_forward_kinematics(b)) - joints, axis=-1)
  # The file's 6 decimals (offsets 5e-7 m per bone over chains of <= 8 bones, angles 5e-7
  # degrees over < 2 m of lever) and the float32 FK output (|x| < 4 m: 5e-7 m) bound the
  # error by ~1e-5 m, two orders below the 1 mm asked for.
  assert err.max() < 1e-5, err.max()
  smpl = bvh.default_offsets(joints, rest_offsets=sk.REST_OFFSETS)
  bvh.joints_to_bvh(joints, tmp_path / "smpl.bvh", offsets=smpl)
  b = bvh.read_bvh(tmp_path / "smpl.bvh")
  err_smpl = np.linalg.norm(_to_skeleton_order(b, bvh.bvh_forward_kinematics(b)) - joints, axis=-1)
  assert err_smpl.max() > 1e-3, err_smpl.max()  # the test tells the two defaults apart


def test_nearly_rigid_clip_round_trips_under_a_millimetre(tmp_path):
  """Bone lengths varying by < 0.001 mm (motion capture): median lengths, first-frame
  directions, under 1 mm everywhere."""
  joints = _motion(6, T=30, scale=0.5, offsets=_foreign_offsets(8))
  rng = np.random.default_rng(1)
  # Stretch each bone by < 1e-6 m per frame: move each joint along its bone, children with it.
  stretched = joints.copy()
  for j in range(1, 22):
    p = sk.PARENTS[j]
    d = joints[:, j] - joints[:, p]
    delta = (rng.uniform(-4.9e-7, 4.9e-7, (joints.shape[0], 1)) * d / np.linalg.norm(d, axis=-1, keepdims=True))
    sub = [c for c in range(j, 22) if c == j or _is_descendant(c, j)]
    stretched[:, sub] += delta[:, None]
  lengths = np.linalg.norm(stretched[:, 1:] - stretched[:, list(sk.PARENTS[1:])], axis=-1)
  assert 0 < np.ptp(lengths, axis=0).max() < 1e-6
  bvh.joints_to_bvh(stretched, tmp_path / "m.bvh")
  b = bvh.read_bvh(tmp_path / "m.bvh")
  err = np.linalg.norm(_to_skeleton_order(b, bvh.bvh_forward_kinematics(b)) - stretched, axis=-1)
  assert err.max() < 1e-3, err.max()


def _is_descendant(c, j):
  while c >= 0:
    c = sk.PARENTS[c]
    if c == j:
      return True
  return False


def test_round_trip_with_given_offsets(tmp_path):
  offsets = sk.REST_OFFSETS * 1.1
  joints = _motion(3, offsets=offsets)
  bvh.joints_to_bvh(joints, tmp_path / "m.bvh", offsets=offsets)
  b = bvh.read_bvh(tmp_path / "m.bvh")
  out = _to_skeleton_order(b, bvh.bvh_forward_kinematics(b.offsets, b.parents, b.channels, b.motion))
  assert np.linalg.norm(out - joints, axis=-1).max() < 1e-3


def test_multi_child_joints_recover_rotation():
  """Pelvis and spine3 (3 children) get the full rotation, twist included."""
  rng = np.random.default_rng(4)
  rot = rng.normal(0.0, 0.6, (4, 22, 3))
  joints = _fk(rot, np.zeros((4, 3)), np.asarray(sk.REST_OFFSETS, np.float64))
  G, _ = bvh.solve_rotations(joints, sk.PARENTS, sk.REST_OFFSETS)
  R0 = Rotation.from_rotvec(rot[:, 0]).as_matrix()
  np.testing.assert_allclose(G[:, 0], R0, atol=1e-8)
  G3 = R0
  for j in (3, 6, 9):  # spine1, spine2 (single child: swing only) then spine3 (3 children: full)
    G3 = G3 @ Rotation.from_rotvec(rot[:, j]).as_matrix()
  # spine3's global rotation is fully determined by its three children
  np.testing.assert_allclose(G[:, 9], G3, atol=1e-8)


def test_read_other_channel_orders(tmp_path):
  text = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
  JOINT arm
  {
    OFFSET 1 0 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 1 0 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 0 0 0 0 0 0 0 0
1 2 3 0 0 90 0 0 0
"""
  (tmp_path / "a.bvh").write_text(text)
  b = bvh.read_bvh(tmp_path / "a.bvh")
  assert b.names == ("hips", "arm") and b.parents == (-1, 0)
  j = bvh.bvh_forward_kinematics(b)
  np.testing.assert_allclose(j[0], [[0, 0, 0], [1, 0, 0]], atol=1e-6)
  np.testing.assert_allclose(j[1], [[1, 2, 3], [1, 3, 3]], atol=1e-6)


def test_bvh_errors(tmp_path):
  with pytest.raises(ValueError, match="joints"):
    bvh.joints_to_bvh(np.zeros((3, 21, 3)), tmp_path / "x.bvh")
  with pytest.raises(ValueError, match="fps"):
    bvh.joints_to_bvh(_motion(), tmp_path / "x.bvh", fps=0)
  with pytest.raises(ValueError, match="offsets"):
    bvh.joints_to_bvh(_motion(), tmp_path / "x.bvh", offsets=np.zeros((21, 3)))
  (tmp_path / "bad.bvh").write_text("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\n}\n")
  with pytest.raises(ValueError, match="MOTION"):
    bvh.read_bvh(tmp_path / "bad.bvh")
