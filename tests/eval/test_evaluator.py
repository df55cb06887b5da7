"""The motion evaluator (FID / Diversity / MultiModality features): small and fast (T = 16)."""
from __future__ import annotations

import json
import os

import jax
import numpy as np
import pytest

from uniinter_jax.data import synthetic
from uniinter_jax.eval import evaluator as E
from uniinter_jax.eval import metrics as M

T = 16
TINY = E.EvaluatorConfig(num_frames=T, widths=(32, 32), embed_dim=32, steps=300, batch_size=32,
                         learning_rate=3e-3, train_sequences_per_task=24, test_sequences_per_task=8,
                         test_crops=3)


@pytest.fixture(scope="module")
def trained():
  return E.train_evaluator(TINY)


@pytest.fixture(scope="module")
def test_windows():
  joints, labels = E.load_sequences(TINY, "test")
  win, seq = E.crop_windows(joints, T, TINY.test_crops)
  return win, labels[seq]


def _yaw(theta):
  c, s = np.cos(theta), np.sin(theta)
  return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_action_label_every_template():
  want = {
      "a person walks to the box, picks it up and carries it": "carry_object",
      "a person walks to the largebox, picks it up and carries it": "carry_object",
      "a person walks to the stick, picks it up and carries it": "carry_object",
      "a person walks to the chair, picks it up and carries it": "carry_object",
      "a person picks up the stick and carries it past the bed to another person": "carry_to_person",
      "two people walk up to each other and shake hands": "shake_hands",
      "a person beckons and the other walks over to them": "beckoned_walk_over",
      "a person approaches and the other waves at them": "wave",
      "a person steps along the table and touches it with one hand": "touch_object",
      "a person pushes the other, who gets out of the way": "pushed_get_away",
      "two people walk past each other": "walk_past_person",
      "a person walks around the table to a spot beyond it and stops": "walk_around_furniture",
      "a person walks past the chair to a spot on the floor and stops": "walk_past_furniture",
      "  A person walks past the BED to a spot on the floor and stops. ": "walk_past_furniture",
  }
  for text, name in want.items():
    assert E.action_label(text) == name, text
  assert set(want.values()) == set(E.CLASS_NAMES)
  # Every caption the generator actually produces has a class.
  cfg = synthetic.SyntheticConfig(sequences_per_task=6, points_per_entity=8)
  for task in cfg.tasks:
    for s in synthetic.SyntheticDataset(cfg, "test", task):
      assert E.action_label(s.text) in E.CLASS_NAMES


def test_action_label_unknown_caption():
  with pytest.raises(ValueError, match="a person dances"):
    E.action_label("a person dances")
  with pytest.raises(ValueError, match="text"):
    E.action_label("two people walk past each other and wave")


def test_features_invariant_to_yaw_and_translation():
  s = synthetic.SyntheticDataset(synthetic.SyntheticConfig(sequences_per_task=2, points_per_entity=8),
                                 "train", "hhi")
  j = np.stack([s[0].joints[:T], s[1].joints[10:10 + T]]).astype(np.float64)
  f = E.motion_features(j)
  assert f.shape == (2, T, E.NUM_FEATURES) and f.dtype == np.float32
  for theta, shift in ((0.7, (1.0, 0.3, -2.0)), (-2.9, (-0.4, -0.9, 0.5))):
    moved = j @ _yaw(theta).T + np.asarray(shift)
    np.testing.assert_allclose(E.motion_features(moved), f, atol=1e-5)
  # Not invariant to what matters: a different motion changes the features.
  assert np.abs(E.motion_features(j[::-1]) - f).max() > 1e-2
  before = j.copy()
  E.motion_features(j)
  np.testing.assert_array_equal(j, before)


def test_features_validate_shape():
  with pytest.raises(ValueError, match=r"joints: expected shape \(N, T >= 2, 22, 3\), got \(16, 22, 3\)"):
    E.motion_features(np.zeros((T, 22, 3)))
  with pytest.raises(ValueError, match="joints"):
    E.motion_features(np.zeros((2, T, 24, 3)))


def test_accuracy_beats_chance(trained, test_windows):
  ev, report = trained
  win, labels = test_windows
  assert set(report) >= {"train_accuracy", "test_accuracy", "steps", "wall_time_s"}
  assert report["steps"] == TINY.steps
  K = len(E.CLASS_NAMES)
  # Majority-class guessing gives 0.25 plain accuracy and 1 / K balanced accuracy.
  assert report["test_accuracy"] > 0.5, report
  assert report["test_balanced_accuracy"] > 0.4, report
  # An untrained network with the same normalisation fails the same thresholds.
  untrained = E.Evaluator(TINY, E.init_evaluator_params(TINY, jax.random.PRNGKey(1)), ev.feature_mean, ev.feature_std)
  pred = untrained.classify(win)
  per = [np.mean(pred[labels == k] == k) for k in range(K) if np.any(labels == k)]
  assert np.mean(pred == labels) < 0.5 and np.mean(per) < 0.4
  pred = ev.classify(win)
  assert pred.shape == (win.shape[0],) and np.isclose(np.mean(pred == labels), report["test_accuracy"])


def test_fid_self_zero_and_grows_with_noise(trained, test_windows):
  ev, _ = trained
  win, _ = test_windows
  gt = ev.embed(win)
  assert gt.shape == (win.shape[0], TINY.embed_dim) and gt.dtype == np.float32
  scale = np.trace(np.cov(gt, rowvar=False))
  assert abs(M.fid(gt, gt)) < 1e-3 * scale
  rng = np.random.default_rng(0)
  fids = [M.fid(gt, ev.embed(win + rng.normal(0.0, s, win.shape).astype(np.float32))) for s in (0.01, 0.05, 0.2)]
  assert fids[0] > 1e-3 * scale and fids[0] < fids[1] < fids[2], fids


def test_embed_batching_and_wrong_frames(trained, test_windows):
  ev, _ = trained
  win, _ = test_windows
  x = win[:37]
  np.testing.assert_allclose(ev.embed(x, batch_size=8), ev.embed(x), rtol=1e-5, atol=1e-5)
  assert ev.embed(x[:0]).shape == (0, TINY.embed_dim)
  assert ev.num_frames == T and ev.class_names == E.CLASS_NAMES
  with pytest.raises(ValueError, match="expected T = 16 frames.*got 20"):
    ev.embed(np.zeros((2, 20, 22, 3), np.float32))
  with pytest.raises(ValueError, match="joints"):
    ev.classify(np.zeros((T, 22, 3), np.float32))


def test_save_load_round_trip(trained, test_windows, tmp_path):
  ev, report = trained
  win, _ = test_windows
  path = ev.save(str(tmp_path / "ev"))
  loaded = E.load_evaluator(path)
  assert loaded.config == ev.config
  np.testing.assert_array_equal(loaded.embed(win), ev.embed(win))
  np.testing.assert_array_equal(loaded.classify(win), ev.classify(win))
  assert loaded.report["test_accuracy"] == pytest.approx(report["test_accuracy"])
  with pytest.raises(ValueError, match="path"):
    ev.save(path)
  # Wrong version.
  meta_file = os.path.join(path, E.METADATA_FILE)
  with open(meta_file) as f:
    meta = json.load(f)
  meta["version"] = E.VERSION + 1
  with open(meta_file, "w") as f:
    json.dump(meta, f)
  with pytest.raises(ValueError, match=f"{path}.*version {E.VERSION + 1}.*expected VERSION = {E.VERSION}"):
    E.load_evaluator(path)
  missing = str(tmp_path / "nowhere")
  with pytest.raises(ValueError, match=f"missing.*{missing}"):
    E.load_evaluator(missing)


def test_get_or_train_uses_the_cache(trained, tmp_path):
  ev, _ = trained
  target = E.evaluator_path(str(tmp_path), T)
  assert target.endswith(f"evaluator_T{T}_v{E.VERSION}")
  ev.save(target)
  got = E.get_or_train_evaluator(str(tmp_path), T, TINY, log=None)  # loads; would train otherwise
  x = np.zeros((3, T, 22, 3), np.float32) + np.linspace(0, 1, 22 * 3, dtype=np.float32).reshape(22, 3)
  np.testing.assert_array_equal(got.embed(x), ev.embed(x))
  with pytest.raises(ValueError, match="num_frames"):
    E.get_or_train_evaluator(str(tmp_path), 40, TINY, log=None)
  with pytest.raises(ValueError, match="cache_dir"):
    E.get_or_train_evaluator(str(tmp_path), T, E.EvaluatorConfig(num_frames=T, steps=1), log=None)
