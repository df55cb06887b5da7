"""The protocols (uniinter_jax.eval.protocols) on hand-built predictions."""
from __future__ import annotations

import numpy as np
import pytest

from helpers import walking_sequence
from uniinter_jax import skeleton as sk
from uniinter_jax.eval import metrics as M
from uniinter_jax.eval import protocols as P

T = 8


def _set(n=3):
  gts = np.stack([walking_sequence(T, seed=i).astype(np.float64) for i in range(n)])
  obj = np.zeros((n, T, 2, 3))
  obj[:, :, 0] = gts[:, :, sk.RIGHT_WRIST] + [0.05, 0, 0]  # contact in every frame ...
  obj[:, T // 2:, 0] += [2.0, 0, 0]  # ... of the first half
  obj[:, :, 1] = 99.0  # a padding point
  mask = np.ones((n, T, 2), bool)
  mask[:, :, 1] = False
  return gts, obj, mask


def test_mean_ci():
  assert P.mean_ci([2.0]) == (2.0, 0.0)
  m, ci = P.mean_ci([1.0, 3.0])
  assert m == 2.0 and ci == pytest.approx(1.96 * 1.0 / np.sqrt(2))
  with pytest.raises(ValueError, match="values"):
    P.mean_ci([])


def test_omomo_takes_the_best_sample_by_mpjpe():
  gts, obj, mask = _set()
  rng = np.random.default_rng(0)
  preds = gts[:, None] + rng.normal(0, 0.05, (3, 4, T, 22, 3))
  preds[1, 2] = gts[1]  # window 1's third sample is exact
  out = P.omomo(preds, gts, obj, mask)
  best = [min(range(4), key=lambda s: M.mpjpe(preds[i, s], gts[i])) for i in range(3)]
  assert best[1] == 2
  want = np.mean([M.to_cm(M.mpjpe(preds[i, best[i]], gts[i])) for i in range(3)])
  assert out["mpjpe_cm"] == pytest.approx(want)
  assert out["samples_per_window"] == 4
  # The exact sample scores the ground truth's own contact: perfect.
  gt_only = P.omomo(gts[:, None], gts, obj, mask)
  assert gt_only["mpjpe_cm"] == 0 and gt_only["contact_f1"] == 1 and gt_only["contact_accuracy"] == 1


def test_contact_is_pooled_over_windows_and_macro_kept():
  gts, obj, mask = _set(2)
  obj[1] = 50.0  # window 1: no contact at all in the ground truth
  preds = gts[:, None].copy()
  out = P.chois(preds, gts, obj, mask)
  # Pooled: the prediction is perfect. Macro (the peers' per-window mean): window 1 scores 0.
  assert out["contact_f1"] == 1.0 and out["contact_precision"] == 1.0
  assert out["contact_f1_macro"] == pytest.approx(0.5)
  rows = [{"contact_tp": 3, "contact_fp": 1, "contact_tn": 0, "contact_fn": 0},
          {"contact_tp": 1, "contact_fp": 0, "contact_tn": 0, "contact_fn": 4}]
  pooled = P.pooled_contact(rows)
  assert pooled["contact_precision"] == pytest.approx(4 / 5) and pooled["contact_recall"] == pytest.approx(4 / 8)
  assert pooled["contact_f1"] == pytest.approx(2 * 0.8 * 0.5 / 1.3)


def test_chois_repeats_over_sample_indices():
  gts, obj, mask = _set()
  preds = np.stack([gts + 0.01, gts + [0.03, 0, 0]], axis=1)  # two "seeds": translations of the GT
  out = P.chois(preds, gts, obj, mask)
  # A pure translation: MPJPE 0 (pelvis-relative), T-root = the offset.
  assert out["mpjpe_cm"] == pytest.approx(0, abs=1e-9)
  troots = [100 * np.sqrt(3) * 0.01, 3.0]
  assert out["troot_cm"] == pytest.approx(np.mean(troots))
  assert out["troot_cm_ci"] == pytest.approx(1.96 * np.std(troots) / np.sqrt(2))
  assert out["repetitions"] == 2


def test_trumans_goal_only_on_windows_ending_the_sequence():
  gts, _, _ = _set()
  goals = gts[:, -1, sk.PELVIS].copy()
  goals[0] += [0.3, 0, 0.4]  # 50 cm off on window 0
  out = P.trumans(gts[:, None], gts, goals)
  assert out["goal_dist_cm"] == pytest.approx(50 / 3)
  out = P.trumans(gts[:, None], gts, goals, goal_windows=[False, True, True])
  assert out["goal_dist_cm"] == pytest.approx(0, abs=1e-9) and out["goal_windows"] == 2
  with pytest.raises(ValueError, match="goal_windows"):
    P.trumans(gts[:, None], gts, goals, goal_windows=[False, False, False])
  with pytest.raises(ValueError, match="goals"):
    P.trumans(gts[:, None], gts, goals[:2])


def test_regennet_fid_diversity_multimodality():
  rng = np.random.default_rng(0)
  gts = np.stack([walking_sequence(T, seed=i) for i in range(12)]).astype(np.float64)
  labels = np.arange(12) % 3

  def embed(j):
    return np.asarray(j, np.float64).reshape(len(j), -1)[:, :6] * 10

  same = P.regennet(gts[:, None], gts, labels, embed)
  assert same["fid"] == pytest.approx(0, abs=1e-6)
  assert same["diversity"] == pytest.approx(same["gt_diversity"])
  noisy = P.regennet(gts[:, None] + rng.normal(0, 0.1, (12, 1, T, 22, 3)), gts, labels, embed)
  assert noisy["fid"] > 1e-3
  # Repetitions: CI over the sample indices.
  two = P.regennet(np.stack([gts, gts + 0.2], 1), gts, labels, embed)
  assert two["repetitions"] == 2 and two["fid_ci"] > 0
  with pytest.raises(ValueError, match="labels"):
    P.regennet(gts[:, None], gts, labels[:5], embed)


def test_shape_errors_name_the_argument():
  gts, obj, mask = _set()
  with pytest.raises(ValueError, match=r"preds: expected shape \(N, S, T, 22, 3\)"):
    P.omomo(gts, gts, obj, mask)
  with pytest.raises(ValueError, match="expected N = 3 windows"):
    P.omomo(gts[:2, None], gts, obj, mask)
  with pytest.raises(ValueError, match="gts"):
    P.chois(gts[:, None], gts[0], obj, mask)
