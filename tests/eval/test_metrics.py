from __future__ import annotations

import numpy as np
import pytest
from helpers import walking_sequence

from uniinter_jax import skeleton as sk
from uniinter_jax.eval import metrics as M


def standing(T=10, height=0.0):
  j = np.repeat(sk.rest_pose()[None].astype(np.float64), T, 0)
  j[..., 1] += height
  return j


def test_foot_sliding_by_hand():
  T = 5
  j = standing(T)
  # Left toe at height 0.02 (H = 0.04) slides 0.01 m/frame along x: weight 2 - 2^0.5.
  j[:, sk.LEFT_TOE, 1] = 0.02
  j[:, sk.LEFT_TOE, 0] += 0.01 * np.arange(T)
  # Lift every other foot joint above its H so only the left toe counts.
  for joint in (sk.LEFT_ANKLE, sk.RIGHT_ANKLE):
    j[:, joint, 1] = 0.5
  j[:, sk.RIGHT_TOE, 1] = 0.5
  before = j.copy()
  fs = M.foot_sliding(j, floor=0.0)
  want = 1000.0 / T * (T - 1) * 0.01 * (2 - 2 ** 0.5) / 4
  np.testing.assert_allclose(fs, want, rtol=1e-9)
  np.testing.assert_array_equal(j, before)  # input untouched
  # The floor shifts heights: a floor at 0.02 puts the toe on it (weight 1).
  np.testing.assert_allclose(M.foot_sliding(j, floor=0.02), 1000.0 / T * (T - 1) * 0.01 / 4, rtol=1e-9)
  # A planted (static) foot does not slide.
  assert M.foot_sliding(standing(6), floor=0.0) == 0.0


def test_foot_sliding_ankle_weight_between_toe_and_ankle_heights():
  """Ankles between 0.04 and 0.08 m above the floor count (H = 0.08 m) while toes at those
  heights do not (H = 0.04 m); the weight 2 - 2^(h / H) varies with the frame's height."""
  T = 5
  floor = 0.3
  j = standing(T, height=0.3)
  h_left = np.array([0.045, 0.05, 0.06, 0.07, 0.079])  # heights above the floor, all in (0.04, 0.08)
  dx = np.array([0.010, 0.020, 0.015, 0.030])  # left ankle: x steps between frames
  dz = np.array([0.000, 0.010, -0.020, 0.005])  # and z steps (y is up: only x, z count)
  j[:, sk.LEFT_ANKLE, 1] = floor + h_left
  j[:, sk.LEFT_ANKLE, 0] = 0.1 + np.concatenate([[0.0], np.cumsum(dx)])
  j[:, sk.LEFT_ANKLE, 2] = np.concatenate([[0.0], np.cumsum(dz)])
  # Right ankle at 0.08 m exactly: h < H is strict, it never counts, however far it slides.
  j[:, sk.RIGHT_ANKLE, 1] = floor + 0.08
  j[:, sk.RIGHT_ANKLE, 0] += 0.05 * np.arange(T)
  # Both toes at 0.05 m and sliding: above their H = 0.04 m, they do not count either.
  for toe in sk.TOES:
    j[:, toe, 1] = floor + 0.05
    j[:, toe, 2] += 0.04 * np.arange(T)
  # By hand: frames t = 0..3 (t < T - 1), |d_t| * (2 - 2^(h_t / 0.08)), over T, x 1000, / 4 joints.
  d = np.hypot(dx, dz)
  w = np.array([2 - 2 ** (0.045 / 0.08), 2 - 2 ** (0.05 / 0.08), 2 - 2 ** (0.06 / 0.08), 2 - 2 ** (0.07 / 0.08)])
  want = 1000.0 / T * float(np.sum(d * w)) / 4
  assert want > 0.5  # a clearly non-zero figure (mm-scaled units)
  np.testing.assert_allclose(M.foot_sliding(j, floor=floor), want, rtol=1e-12)  # float64 arithmetic throughout
  # Without the floor the ankle sits 0.345 m+ up: nothing counts.
  assert M.foot_sliding(j, floor=0.0) == 0.0


def test_floor_height_uses_static_toes_and_the_lowest_cluster():
  T = 30
  j = standing(T)
  j[:, sk.LEFT_TOE, 1] = 0.03
  j[:, sk.RIGHT_TOE, 1] = 0.03
  j[15:, sk.RIGHT_TOE, 1] = 0.10  # a second static cluster, higher
  assert abs(M.floor_height(j) - 0.03) < 1e-9
  moving = j.copy()
  moving[:, sk.LEFT_TOE, 0] += 0.1 * np.arange(T)
  moving[:, sk.RIGHT_TOE, 0] += 0.1 * np.arange(T)
  assert M.floor_height(moving) == 0.0  # nothing static


def test_dbscan_matches_sklearn():
  sklearn = pytest.importorskip("sklearn.cluster")
  rng = np.random.default_rng(0)
  for trial in range(20):
    v = np.concatenate([rng.normal(c, 0.003, rng.integers(1, 15)) for c in rng.uniform(0, 0.2, 4)])
    ours = M.dbscan_1d(v, 0.005, 3)
    ref = sklearn.DBSCAN(eps=0.005, min_samples=3).fit(v.reshape(-1, 1)).labels_
    np.testing.assert_array_equal(ours == -1, ref == -1)  # the same noise
    core = np.array([np.sum(np.abs(v - x) <= 0.005) >= 3 for x in v])
    # Core points form the same partition (labels up to renaming).
    pairs = {(a, b) for a, b in zip(ours[core], ref[core])}
    assert len(pairs) == len({a for a, _ in pairs}) == len({b for _, b in pairs})


def test_contact_scores_by_hand():
  T = 6
  gt = standing(T)
  obj = np.zeros((T, 1, 3))
  obj[:] = gt[0, sk.RIGHT_WRIST] + np.array([0.05, 0, 0])  # GT in contact in every frame
  obj[3:] += np.array([1.0, 0, 0])  # ... except from frame 3 on
  pred = gt.copy()
  pred[:2, sk.RIGHT_WRIST] += np.array([0.0, 0.3, 0.0])  # predicted out of contact in frames 0, 1
  pred[3, sk.RIGHT_WRIST] = obj[3, 0]  # a false contact in frame 3
  s = M.contact_scores(pred, gt, obj)
  assert (s["tp"], s["fp"], s["tn"], s["fn"]) == (1, 1, 2, 2)
  np.testing.assert_allclose([s["precision"], s["recall"], s["accuracy"], s["f1"]], [0.5, 1 / 3, 0.5, 0.4])
  none = M.contact_scores(pred + np.array([0, 5.0, 0]), gt, obj)
  assert none["precision"] == 0 and none["f1"] == 0
  gt_none = M.contact_scores(pred, gt, obj + 10.0)
  assert gt_none["recall"] == 0 and gt_none["f1"] == 0
  # A padding point that happens to sit on the wrist (frame 5's position, where both GT
  # and prediction are otherwise out of contact): masked, it changes nothing; unmasked, it
  # turns frame 5 into a true positive.
  pad = np.full((T, 1, 3), 50.0)
  pad[5, 0] = gt[5, sk.RIGHT_WRIST]
  padded = np.concatenate([obj, pad], axis=1)
  mask = np.ones((T, 2), bool)
  mask[:, 1] = False
  assert M.contact_scores(pred, gt, padded, mask=mask) == s
  unmasked = M.contact_scores(pred, gt, padded)
  assert (unmasked["tp"], unmasked["tn"]) == (s["tp"] + 1, s["tn"] - 1)


def test_mpjpe_root_and_goal():
  gt = walking_sequence(8).astype(np.float64)
  shifted = gt + np.array([0.1, 0.0, 0.0])  # a pure translation
  assert M.mpjpe(shifted, gt) < 1e-12
  np.testing.assert_allclose(M.root_error(shifted, gt), 0.1)
  bent = gt.copy()
  bent[:, sk.LEFT_WRIST] += np.array([0.0, 0.22, 0.0])
  np.testing.assert_allclose(M.mpjpe(bent, gt), 0.22 / 22)
  goal = gt[-1, 0] + np.array([0.3, 5.0, 0.4])  # height ignored
  np.testing.assert_allclose(M.goal_distance(gt, goal), 0.5)
  np.testing.assert_allclose(M.goal_distance(gt, goal[[0, 2]]), 0.5)
  assert M.to_cm(0.1215) == pytest.approx(12.15)
  with pytest.raises(ValueError, match="pred_joints"):
    M.mpjpe(gt[:3], gt)


def test_fid_diversity_multimodality():
  rng = np.random.default_rng(0)
  a = rng.normal(size=(500, 4))
  assert abs(M.fid(a, a)) < 1e-8
  # Two Gaussians: closed form |mu|^2 + tr(S1 + S2 - 2 (S1 S2)^1/2).
  np.testing.assert_allclose(M.frechet_distance(np.zeros(2), np.eye(2), np.array([3.0, 4.0]), 4 * np.eye(2)),
                             25 + 2 + 8 - 2 * 4)
  fids = [M.fid(a, a + rng.normal(scale=s, size=a.shape)) for s in (0.1, 0.5, 1.0)]
  assert fids[0] < fids[1] < fids[2]
  # Diversity of two points at distance 5: a pair is the same point with probability 1/2.
  two = np.array([[0.0, 0.0], [3.0, 4.0]])
  np.testing.assert_allclose(M.diversity(two, np.random.default_rng(1), times=20000), 2.5, rtol=0.03)
  # Multimodality: same-label pairs only.
  feats = np.array([[0.0], [1.0], [10.0], [12.0]])
  labels = np.array([0, 0, 1, 1])
  mm = M.multimodality(feats, labels, np.random.default_rng(2), times=4000)
  np.testing.assert_allclose(mm, (0.5 * 1 + 0.5 * 2) / 2, rtol=0.05)  # a same-index pair has distance 0
  with pytest.raises(ValueError, match="missing"):
    M.multimodality(feats, np.array([0, 0, 2, 2]), np.random.default_rng(0))
