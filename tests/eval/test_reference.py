"""The HSI reference: the generator's walks, their conditions, and ABC draws of the data's
conditional distribution (uniinter_jax.eval.reference, experiments.hsi_reference)."""
import dataclasses
import json
import os

import numpy as np
import pytest

from uniinter_jax.data import synthetic
from uniinter_jax.eval import reference as R

T = 16
CFG = synthetic.SyntheticConfig(sequences_per_task=12, num_frames=60)


def _walks(split="train"):
  ds = synthetic.SyntheticDataset(CFG, split, "hsi")
  return ds, [i for i in range(len(ds)) if ds.probe_mode(i) is None]


def test_hsi_episode_is_the_samples_walk():
  ds, walks = _walks()
  assert len(walks) >= 4
  for i in walks:
    ep, s = ds.hsi_episode(i), ds[i]
    np.testing.assert_array_equal(ep.joints.astype(np.float32), s.joints)
    np.testing.assert_allclose(ep.goal, s.goal[[0, 2]], atol=1e-6)
    assert s.goal[1] == 0
    assert ep.detour == s.text.startswith("a person walks around")
    assert ep.boxes[0].name in s.text
    assert 1.0 <= ep.speed <= 1.3 and 0.9 <= ep.scale <= 1.1
    # the walk ends at the goal, where the path's last point is
    np.testing.assert_allclose(ep.root_xz[-1], ep.goal, atol=1e-6)


def test_hsi_episode_refuses_probes_and_other_tasks():
  ds = synthetic.SyntheticDataset(CFG, "test", "hsi")
  probes = [i for i in range(len(ds)) if ds.probe_mode(i) is not None]
  assert probes, "the split holds probe conditions (PROBE_FRACTION)"
  with pytest.raises(ValueError, match="probe condition"):
    ds.hsi_episode(probes[0])
  with pytest.raises(ValueError, match="task is 'hoi'"):
    synthetic.SyntheticDataset(CFG, "train", "hoi").hsi_episode(0)
  with pytest.raises(IndexError):
    ds.hsi_episode(len(ds))


def _turned(ep, theta, shift):
  """The episode turned by theta about the vertical and shifted on the floor by shift (x, z)."""
  c, s = np.cos(theta), np.sin(theta)

  def xz(p):
    p = np.asarray(p, np.float64)
    return np.stack([c * p[..., 0] + s * p[..., 1] + shift[0], -s * p[..., 0] + c * p[..., 1] + shift[1]], -1)

  j = ep.joints.copy()
  j[..., [0, 2]] = xz(ep.joints[..., [0, 2]])
  boxes = tuple(dataclasses.replace(b, cx=float(xz([b.cx, b.cz])[0]), cz=float(xz([b.cx, b.cz])[1])) for b in ep.boxes)
  return dataclasses.replace(ep, joints=j, root_xz=xz(ep.root_xz), yaw=ep.yaw + theta, boxes=boxes, goal=xz(ep.goal))


def test_condition_is_that_of_the_window_frame():
  ds, walks = _walks()
  ep = ds.hsi_episode(walks[0])
  moved = _turned(ep, 0.7, (1.5, -2.0))
  # the turned walk faces where it walks: its heading still points along its path
  for a in (0, 10, 30, 44):
    k0, f0 = R.hsi_window_condition(ep, a)
    k1, f1 = R.hsi_window_condition(moved, a)
    assert k0 == k1 == (len(ep.boxes), int(ep.detour))
    np.testing.assert_allclose(f1, f0, atol=1e-9)
  # the goal in the last frame's frame: reached (the walk stands on it)
  _, f = R.hsi_window_condition(ep, len(ep.yaw) - 1)
  np.testing.assert_allclose(f[:2], 0, atol=1e-6)
  # at the first frame the goal is ahead of a walker who heads for it
  _, f = R.hsi_window_condition(ep, 0)
  assert f[1] > 0.3
  with pytest.raises(ValueError, match="frame: expected"):
    R.hsi_window_condition(ep, len(ep.yaw))


def test_move_window_keeps_the_motion_in_its_own_frame():
  ds, walks = _walks()
  src, dst = ds.hsi_episode(walks[0]), ds.hsi_episode(walks[1])
  np.testing.assert_allclose(R.move_window(src, 5, src, 5, T), src.joints[5:5 + T], atol=1e-9)
  out = R.move_window(src, 5, dst, 20, T)
  # the same motion seen from each window's first frame, heights unchanged
  np.testing.assert_allclose(R.to_window_frame(out[..., [0, 2]], dst, 20),
                             R.to_window_frame(src.joints[5:5 + T, :, [0, 2]], src, 5), atol=1e-9)
  np.testing.assert_allclose(out[..., 1], src.joints[5:5 + T, :, 1], atol=1e-12)
  # the pelvis starts where dst's window starts (its floor path point, to the FK's sway)
  assert np.linalg.norm(out[0, 0, [0, 2]] - dst.root_xz[20]) < 0.05
  with pytest.raises(ValueError, match="src_frame"):
    R.move_window(src, len(src.joints) - T + 1, dst, 0, T)


def test_a_pool_that_holds_the_window_returns_it():
  ds, walks = _walks("test")
  eps = [ds.hsi_episode(i) for i in walks]
  pool = R.HsiPool.build(eps, T)
  assert len(pool.refs) == len(eps) * (60 - T + 1)
  refs, d = pool.matches(eps[1], 0, radius=1e-9)  # walking from rest: no other frame alike
  assert refs.tolist() == [[1, 0]] and d.tolist() == [0.0]
  post = pool.posterior(eps[1], 0, 1e-9, 1, np.random.default_rng(0))
  np.testing.assert_allclose(post["draws"][0], eps[1].joints[:T], atol=1e-9)
  np.testing.assert_allclose(post["mean"], eps[1].joints[:T], atol=1e-9)
  assert (post["matches"], post["walks"]) == (1, 1)
  with pytest.raises(ValueError, match=r"^radius: 1 pool windows .* fewer than k = 2"):
    pool.posterior(eps[1], 0, 1e-9, 2, np.random.default_rng(0))
  with pytest.raises(ValueError, match="^radius: expected > 0"):
    pool.matches(eps[1], 0, 0.0)
  with pytest.raises(ValueError, match="^k: expected >= 1"):
    pool.posterior(eps[1], 0, 0.1, 0, np.random.default_rng(0))


def test_draws_of_a_fresh_pool_follow_the_condition():
  """Walks of a pool apart from the test split, matched on the condition, stop at the test
  window's goal and start from its pelvis; the unconditional pool does not."""
  ds, walks = _walks("test")
  ep = ds.hsi_episode(walks[0])
  pool = R.hsi_pool(CFG, 800, T)
  assert all(not np.array_equal(p.joints, ep.joints) for p in pool.episodes)
  last = len(ep.joints) - T
  post = pool.posterior(ep, last, 0.2, 10, np.random.default_rng(0))
  end = post["draws"][:, -1, 0, :][:, [0, 2]]
  # each match's goal lies within the radius of the window's, and its walk stands on it at the end
  # (the pelvis sways a few cm about the floor path)
  assert np.linalg.norm(end - ep.goal, axis=-1).max() < 0.25
  assert post["walks"] >= 5
  # unmatched: any window of the pool, moved into the same frame, ends anywhere
  rng = np.random.default_rng(1)
  anyw = [R.move_window(pool.episodes[e], a, ep, last, T) for e, a in pool.refs[rng.choice(len(pool.refs), 50)]]
  far = np.linalg.norm(np.stack(anyw)[:, -1, 0][:, [0, 2]] - ep.goal, axis=-1)
  assert np.median(far) > 0.3
  with pytest.raises(ValueError, match="num_walks"):
    R.hsi_pool(CFG, 0, T)


def test_cli_scores_the_reference_rows(tmp_path, capsys):
  from helpers import save_untrained_run, tiny_run_config

  from experiments import hsi_reference
  cfg = tiny_run_config("hsi", 8)
  cfg.data.synthetic_sequences = 12
  wd = str(tmp_path / "run")
  save_untrained_run(wd, cfg, step=1)
  from uniinter_jax.run import data as data_lib
  ds = synthetic.SyntheticDataset(data_lib.synthetic_config(cfg), "test", "hsi")
  n = next(i for i in range(len(ds)) if ds.probe_mode(i) is not None)
  assert n >= 1
  out = str(tmp_path / "out")
  argv = ["hsi_reference", f"--workdir={wd}", "--num_walks=150", "--radius=0.5", "--draws=3",
          f"--num_sequences={min(n, 2)}", f"--out={out}"]
  assert hsi_reference.main(argv) == 0
  result = json.load(open(os.path.join(out, "hsi_reference.json")))
  rows = result["rows"]
  assert list(rows) == ["ground truth", "mean motion", "data's sampler", "data's conditional mean"]
  assert rows["ground truth"]["mpjpe_cm"] == 0
  assert rows["data's sampler"]["repetitions"] == 3
  # the draws follow the condition: they end nearer the goal than the mean motion
  assert rows["data's sampler"]["goal_dist_cm"] < rows["mean motion"]["goal_dist_cm"]
  assert "data's sampler" in open(os.path.join(out, "hsi_reference.md")).read()
  capsys.readouterr()
  # a probe condition among the sequences, a radius without enough matches: one line each
  assert hsi_reference.main(argv[:-2] + [f"--num_sequences={n + 1}", f"--out={out}"]) == 2
  assert capsys.readouterr().err.startswith(f"--num_sequences: test sequences [{n}] are probe conditions")
  assert hsi_reference.main(argv[:3] + ["--radius=0.0001", "--draws=3", f"--out={out}"]) == 2
  assert capsys.readouterr().err.startswith("--radius: ")
