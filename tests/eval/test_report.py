"""Generation from a checkpoint (uniinter_jax.generate) and the evaluation runner
(uniinter_jax.eval.report, experiments/evaluate.py) on a very small saved run."""
from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import backend_compiles, save_untrained_run, tiny_run_config
from uniinter_jax.data import pipeline
from uniinter_jax.eval import report
from uniinter_jax.generate import Generator

T = 8


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
  root = tmp_path_factory.mktemp("runs")
  heat, reg = str(root / "heat"), str(root / "reg")
  state = save_untrained_run(heat, tiny_run_config("unified", T), step=5, ema_offset=0.01)
  save_untrained_run(reg, tiny_run_config("unified", T, representation="regression", input_skip="none"), step=7)
  return heat, reg, state


def test_generator_restores_ema_or_raw_weights(runs):
  heat, _, state = runs
  g = Generator.from_workdir(heat)
  assert g.step == 5 and g.ema and g.num_frames == T
  leaf = lambda tree: np.asarray(jax.tree_util.tree_leaves(tree)[0])  # noqa: E731
  np.testing.assert_array_equal(leaf(g.variables), leaf(state.ema_params))
  raw = Generator.from_workdir(heat, ema=False)
  np.testing.assert_array_equal(leaf(raw.variables), leaf(state.params))
  with pytest.raises(ValueError, match=r"step: no checkpoint 9 .* available: \[5\]"):
    Generator.from_workdir(heat, step=9)
  with pytest.raises(FileNotFoundError, match="config.json"):
    Generator.from_workdir(os.path.join(heat, "nowhere"))


def test_sample_shapes_chunk_invariance_and_frames(runs):
  heat, _, _ = runs
  g = Generator.from_workdir(heat, chunk=3)
  samples = report.task_samples(g.config, "hoi", "test", 2)
  batch = g.prepare(samples, starts=[0, 10])
  assert list(batch["start"]) == [0, 10]
  key = jax.random.PRNGKey(3)
  a = g.sample(batch, key, num_samples=2, num_steps=2)
  assert a.shape == (2, 2, T, 22, 3) and np.all(np.isfinite(a))
  assert not np.allclose(a[:, 0], a[:, 1])  # two samples of one condition differ
  b = Generator(g.config, g.variables, chunk=4).sample(batch, key, num_samples=2, num_steps=2)
  np.testing.assert_allclose(a, b, atol=1e-4)  # pair (b, s) draws from its own key
  # spacing reaches the sampler: 2 quadratic steps visit t = 999, 1 instead of 501, 1
  q = g.sample(batch, key, num_samples=2, num_steps=2, spacing="quadratic")
  assert q.shape == a.shape and np.all(np.isfinite(q)) and not np.allclose(q, a, atol=1e-3)
  # to_world inverts the pipeline's framing, yaw included.
  item = pipeline.prepare(samples[0], g.pipeline_config, np.random.default_rng(0), train=True)
  assert item["yaw"] != 0
  one = pipeline.collate([item])
  world = Generator.to_world(one["joints"][:, None], one)[0, 0]
  np.testing.assert_allclose(world, samples[0].joints[item["start"]:item["start"] + T], atol=1e-5)
  with pytest.raises(ValueError, match="num_samples"):
    g.sample(batch, key, num_samples=0)
  with pytest.raises(ValueError, match=r"spacing: expected one of \('uniform', 'quadratic'\), got 'cubic'"):
    g.sample(batch, key, spacing="cubic")
  with pytest.raises(ValueError, match=r"spacing: expected one of .*got 'cubic'"):
    report.Settings(spacing="cubic")
  with pytest.raises(ValueError, match="starts"):
    g.prepare(samples, starts=[0])
  with pytest.raises(ValueError, match="start: expected a frame"):
    g.prepare(samples[:1], starts=[samples[0].num_frames])


@pytest.mark.parametrize("noise_rng", ["rbg", "hash"])
def test_sampler_path_is_the_channel_first_scan_and_decode(runs, noise_rng):
  """`sample_joints` (folded scan, noise drawn by setup.noise_rng, channels-last decode) gives
  the joints of the plain channel-first DDIM scan decoded with `heatmap.decode`."""
  import dataclasses
  from uniinter_jax import diffusion, heatmap
  from uniinter_jax.generate import sample_joints
  from uniinter_jax.models import make_denoise_fn
  heat, _, _ = runs
  g = Generator.from_workdir(heat)
  setup = dataclasses.replace(g.setup, noise_rng=noise_rng)
  m = setup.model
  rng = np.random.default_rng(0)
  uiv = (rng.uniform(size=(1, T, *m.grid_shape, 3)) < 0.05).astype(np.float32)
  text = rng.normal(size=(1, m.text_dim)).astype(np.float32)
  key = jax.random.key(4)
  got = jax.jit(lambda v: sample_joints(setup, g.model, v, uiv, text, key, num_steps=3, eta=1.0))(g.variables)
  fn = make_denoise_fn(g.model, g.variables, uiv, text, target_scale=setup.target_scale)
  x0 = diffusion.ddim_sample(fn, setup.schedule, (1, T, m.num_joints, *m.grid_shape), key, num_steps=3, eta=1.0,
                             noise_rng="hash" if noise_rng == "hash" else "jax")
  want = heatmap.decode(diffusion.diffusion_to_heatmap(x0, setup.target_scale), setup.grid)
  assert got.shape == (1, T, 22, 3)
  np.testing.assert_allclose(got, want, atol=1e-4)
  other = sample_joints(dataclasses.replace(setup, noise_rng="rbg" if noise_rng == "hash" else "hash"), g.model,
                        g.variables, uiv, text, key, num_steps=3, eta=1.0)
  assert not np.allclose(other, got, atol=1e-3)  # the setting picks the stream


@pytest.mark.parametrize("which", ["heat", "reg"])
def test_predict_is_the_denoiser_call_decoded_and_compiles_once_per_shape(runs, which):
  """`Generator.predict` gives the decoded x0 of the one-shot Denoiser call at the batch's
  conditions, and batches of one shape (other tasks' conditions, other t) reuse its program."""
  from uniinter_jax import diffusion
  from uniinter_jax.models import make_denoise_fn
  heat, reg, _ = runs
  g = Generator.from_workdir(heat if which == "heat" else reg)
  hoi = g.prepare(report.task_samples(g.config, "hoi", "test", 2))
  hsi = g.prepare(report.task_samples(g.config, "hsi", "test", 2))
  x0 = g.to_diffusion(jnp.asarray(hoi["joints"], jnp.float32))
  # a round trip of joints whose blobs lie inside the grid (3 sigma from its faces)
  lo, hi = 3 * g.setup.sigma, np.array(g.grid.shape) - 1 - 3 * g.setup.sigma
  vox = np.random.default_rng(0).uniform(lo, hi, size=(2, T, 22, 3)).astype(np.float32)
  back = g.grid.world_to_voxel(g.from_diffusion(g.to_diffusion(g.grid.voxel_to_world(jnp.asarray(vox)))))
  assert np.abs(np.asarray(back) - vox).max() < (0.05 if which == "heat" else 1e-4)
  t = jnp.array([3, 40], jnp.int32)
  x_t = diffusion.q_sample_from_key(g.setup.schedule, x0, t, jax.random.key(1))
  noise = jax.random.normal(jax.random.key(1), x0.shape)
  np.testing.assert_allclose(x_t, diffusion.q_sample(g.setup.schedule, x0, t, noise), rtol=1e-5, atol=1e-6)
  got = g.predict(hoi, x_t, t)
  uiv = pipeline.model_inputs(g.grid, {k: jnp.asarray(v) for k, v in hoi.items() if k in pipeline.ARRAY_KEYS})["uiv"]
  fn = make_denoise_fn(g.model, g.variables, uiv, jnp.asarray(hoi["text_features"]), target_scale=g.setup.target_scale)
  want = g.from_diffusion(fn(x_t, t, jnp.ones((2,), bool)))
  assert got.shape == (2, T, 22, 3)
  np.testing.assert_allclose(got, want, atol=1e-4)
  with backend_compiles() as compiles:
    other = g.predict(hsi, x_t, jnp.array([7, 7], jnp.int32))
  assert compiles == [] and not np.allclose(other, got, atol=1e-3)  # new conditions, the same program
  with pytest.raises(ValueError, match=r"x_t: expected shape \(2, 8, 22, .*\) for a batch of 2, got \(1, "):
    g.predict(hoi, x_t[:1], t)
  with pytest.raises(ValueError, match=r"t: expected shape \(2,\), got \(1,\)"):
    g.predict(hoi, x_t, t[:1])


def test_chunks_are_balanced_and_reuse_a_compiled_size(runs):
  heat, _, _ = runs
  g = Generator.from_workdir(heat, chunk=32)
  fn, other = object(), object()
  # As few calls as chunk allows, the pairs split evenly over them: 40 -> 2 x 20, not 2 x 32
  # (24 padded). Later counts reuse the smallest size already compiled that needs no more
  # calls (1 -> 20, 21 -> 24), else compile their own (24 -> 24, 160 -> 5 x 32).
  assert [g._chunk_size(n, fn) for n in (40, 1, 24, 160, 24, 21, 33)] == [20, 20, 24, 32, 24, 24, 20]
  assert g._chunk_size(1, other) == 1 and g._chunk_size(33, other) == 17  # each sampler its own sizes


def test_window_starts_tile_the_sequence():
  assert pipeline.window_starts(60, 16) == [0, 16, 32, 44]
  assert pipeline.window_starts(60, 40) == [0, 20]
  assert pipeline.window_starts(40, 40) == [0]
  with pytest.raises(ValueError, match="sequence_length"):
    pipeline.window_starts(10, 16)


def test_evaluate_runs_every_task_with_baselines(runs, tmp_path):
  from uniinter_jax.eval.evaluator import EvaluatorConfig
  heat, reg, _ = runs
  settings = report.Settings(num_sequences=1, num_samples=2, repetitions=2, num_steps=2, chunk=4)
  ev_cfg = EvaluatorConfig(num_frames=T, widths=(8,), embed_dim=8, steps=5, batch_size=8,
                           train_sequences_per_task=2, test_sequences_per_task=1, test_crops=1)
  res = report.evaluate_runs(heat, [reg], settings, evaluator_dir=str(tmp_path / "ev"), evaluator_config=ev_cfg)
  assert [r["representation"] for r in res["runs"]] == ["heatmap", "regression"]
  assert set(res["tasks"]) == {"hoi", "hhi", "hsi"}
  labels = [report.GT, report.MEAN, res["runs"][0]["label"], res["runs"][1]["label"]]
  for task, protos in (("hoi", ("omomo", "chois")), ("hhi", ("regennet",)), ("hsi", ("trumans",))):
    entry = res["tasks"][task]
    assert entry["windows"] == len(pipeline.window_starts(60, T))  # one 60-frame sequence, sliding windows
    for p in protos:
      assert list(entry["protocols"][p]["rows"]) == labels
  hoi = res["tasks"]["hoi"]["protocols"]["omomo"]["rows"]
  assert hoi[report.GT]["mpjpe_cm"] == 0 and hoi[report.GT]["contact_f1"] == 1
  assert hoi[labels[2]]["mpjpe_cm"] > 0 and hoi[labels[2]]["samples_per_window"] == 2
  hhi = res["tasks"]["hhi"]["protocols"]["regennet"]["rows"]
  assert hhi[report.MEAN]["diversity"] == pytest.approx(0, abs=1e-6)  # one motion for every window
  assert np.isfinite(hhi[labels[2]]["fid"]) and hhi[labels[2]]["repetitions"] == 2
  from uniinter_jax.eval.evaluator import action_label
  caption = report.task_samples(Generator.from_workdir(heat).config, "hhi", "test", 1)[0].text
  assert res["tasks"]["hhi"]["action_classes"] == [action_label(caption)]
  assert "action_classes" not in res["tasks"]["hoi"]
  assert os.path.isdir(res["evaluator"]["path"])
  md = report.markdown(res)
  for title in ("OMOMO", "CHOIS", "ReGenNet", "TRUMANS"):
    assert title in md
  assert md.count(f"| {report.GT} |") == 4 and md.count(f"| {report.MEAN} |") == 4
  assert md.count(f"of 1 action classes ({action_label(caption)})") == 1  # the HHI table's header only
  json.dumps(res)  # JSON-able


def test_each_task_has_its_default_number_of_test_sequences():
  s = report.Settings()
  assert s.num_sequences is None
  assert {t: s.sequences_for(t) for t in report.EVAL_TASKS} == report.DEFAULT_SEQUENCES
  assert report.DEFAULT_SEQUENCES["hhi"] == 16 and report.DEFAULT_SEQUENCES["hoi"] == 2
  assert {t: report.Settings(num_sequences=4).sequences_for(t) for t in ("hoi", "hhi")} == {"hoi": 4, "hhi": 4}
  assert report.Settings(num_sequences=0).sequences_for("hhi") == 0  # the whole split
  with pytest.raises(ValueError, match=r"num_sequences: expected >= 0 \(0 = all\) or None .*got -1"):
    report.Settings(num_sequences=-1)
  with pytest.raises(ValueError, match="tasks: expected a subset of hoi, hhi, hsi, compound.*'hii'"):
    s.sequences_for("hii")


def test_the_default_hhi_test_windows_span_the_features_and_the_classes():
  """FID and Diversity are statistics of a distribution: evaluate's default HHI test set has as
  many windows as the evaluator has features, from four of the five HHI classes, where the
  first 2 sequences are 8 windows of one class."""
  from experiments.configs.base import get_config
  from uniinter_jax.eval.evaluator import ACTION_TEMPLATES, EvaluatorConfig, action_label
  config = get_config("unified", "tiny")
  samples = report.task_samples(config, "hhi", "test", report.DEFAULT_SEQUENCES["hhi"])
  windows = sum(len(pipeline.window_starts(s.num_frames, config.model.num_frames)) for s in samples)
  assert windows >= EvaluatorConfig(num_frames=config.model.num_frames).embed_dim
  classes = {action_label(s.text) for s in samples}
  assert classes < {c for task, _, c in ACTION_TEMPLATES if task == "hhi"} and len(classes) == 4
  assert len({action_label(s.text) for s in samples[:2]}) == 1


def test_a_run_in_the_canonical_frame_is_scored_in_the_main_runs_frame(tmp_path, monkeypatch):
  """A baseline prepared with data.canonical_heading samples in its own frame, and its motions
  are scored in the main run's: a stand-in sampler checks the frame it is given and returns each
  window's ground truth in it, which scores 0 cm for both runs only if the frames are converted."""
  main_cfg = tiny_run_config("unified", T)
  main_cfg.data.canonical_heading = False  # the main run in the official frame
  heat = str(tmp_path / "official_frame")
  save_untrained_run(heat, main_cfg, step=5)
  cfg = tiny_run_config("unified", T)
  cfg.data.canonical_heading = True
  canon = str(tmp_path / "canon")
  save_untrained_run(canon, cfg, step=3)
  seen = []

  def truth(self, batch, key, *, num_samples=1, **kw):
    joints = np.asarray(batch["joints"])
    heading = np.array([pipeline.first_frame_heading(j[0]) for j in joints])
    seen.append((self.pipeline_config.canonical_heading, bool(np.all(np.abs(heading) < 1e-4))))
    return np.repeat(joints[:, None], num_samples, axis=1)

  monkeypatch.setattr(Generator, "sample", truth)
  settings = report.Settings(num_sequences=1, num_samples=2, repetitions=2, num_steps=2, chunk=4)
  res = report.evaluate_runs(heat, [canon], settings, tasks=["hoi", "hsi"])
  # each run got its windows in its own frame: the canonical run's face +z, the main run's do not
  assert seen == [(False, False), (True, True), (False, False), (True, True)], seen
  for task, proto, key in (("hoi", "omomo", "mpjpe_cm"), ("hsi", "trumans", "mpjpe_cm")):
    rows = res["tasks"][task]["protocols"][proto]["rows"]
    labels = [r["label"] for r in res["runs"]]
    assert rows[labels[0]][key] == pytest.approx(0, abs=1e-4)
    assert rows[labels[1]][key] == pytest.approx(0, abs=1e-4), (task, rows[labels[1]][key])
  # and the frames do differ: the canonical batch's joints are not the main run's
  a, b = Generator.from_workdir(heat), Generator.from_workdir(canon)
  sample = report.task_samples(a.config, "hoi", "test", 1)
  ba, bb = report.windows(a, sample, "sliding"), report.windows(b, sample, "sliding")
  assert np.abs(ba["joints"] - bb["joints"]).max() > 0.05
  np.testing.assert_allclose(Generator.from_world(b.to_world(bb["joints"], bb), ba), ba["joints"], atol=1e-4)


def test_evaluate_cli_writes_markdown_and_json(runs, tmp_path):
  import subprocess
  import sys
  heat, _, _ = runs
  repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  out = tmp_path / "eval"
  r = subprocess.run([sys.executable, "-m", "experiments.evaluate", f"--workdir={heat}", "--tasks=hoi",
                      "--num_sequences=1", "--num_samples=2", "--num_steps=2", f"--out={out}", "--name=t"],
                     capture_output=True, text=True, cwd=repo, timeout=600,
                     env={**os.environ, "JAX_PLATFORMS": "cpu"})
  assert r.returncode == 0, r.stderr[-2000:]
  assert "OMOMO protocol" in r.stdout
  res = json.loads((out / "t.json").read_text())
  assert res["runs"][0]["step"] == 5 and res["settings"]["num_steps"] == 2
  assert (out / "t.md").read_text().startswith("# Evaluation")


@pytest.mark.parametrize("split", ["probe", "train"])
def test_probe_coverage_on_the_probe_and_the_train_split(runs, split):
  from uniinter_jax.data import synthetic as sy
  from uniinter_jax.eval import generative
  from uniinter_jax.run import data as train_data
  heat, _, _ = runs
  g = Generator.from_workdir(heat, chunk=4)
  if split == "train":
    # the run's own train split: 2 sequences per task, one pair, no probe condition among them
    with pytest.raises(ValueError, match="holds no probe condition"):
      generative.probe_coverage(g, "hoi", num_conditions=2, num_samples=2, num_steps=2, key=jax.random.key(0),
                                split=split)
    g.config.data.synthetic_sequences = 64  # as the tiny presets train
  r = generative.probe_coverage(g, "hoi", num_conditions=2, num_samples=2, num_steps=2, key=jax.random.key(0),
                                split=split)
  assert r["split"] == split and r["num_conditions"] == len(r["per_condition"]) == 2
  conds = sy.split_probe_conditions(train_data.synthetic_config(g.config), "hoi", split, 2)
  if split == "train":  # the conditions are the run's own train samples (what train.data.datasets reads)
    train_hoi = train_data.datasets(g.config, "synthetic", None, "train")[list(g.config.data.tasks).index("hoi")]
    first = next(i for i in range(len(train_hoi)) if train_hoi.probe_mode(i) is not None)
    np.testing.assert_array_equal(train_hoi[first].joints, conds[0][train_hoi.probe_mode(first)].joints)
  for c, (a, b) in zip(r["per_condition"], conds):
    np.testing.assert_allclose(sum(c["fractions"]), 1.0, rtol=1e-6)  # 2 samples, each in one mode
    # the data's diversity is that of this split's conditions: 2 p0 p1 d(mode 0, mode 1) over the T frames
    d = np.linalg.norm(np.asarray(a.joints[:T], np.float64) - np.asarray(b.joints[:T], np.float64), axis=-1).mean()
    np.testing.assert_allclose(c["data_diversity_cm"], 0.5 * d * 100.0, rtol=1e-6)
  with pytest.raises(ValueError, match="split"):
    generative.probe_coverage(g, "hoi", num_conditions=1, num_samples=1, num_steps=1, key=jax.random.key(0),
                              split="val")


def test_foot_sliding_is_scored_in_the_world_frame(runs, monkeypatch):
  """A jittery motion has no static toe, so its floor estimate is 0: the world's floor, but 0.9 m
  above the grid frame's. The protocols score each window in its world frame, as the peers do."""
  from uniinter_jax.eval import metrics
  heat, _, _ = runs
  rng = np.random.default_rng(0)

  def jittery(self, batch, key, *, num_samples=1, **kw):
    joints = np.asarray(batch["joints"])
    noise = 0.03 * rng.normal(size=(joints.shape[0], num_samples) + joints.shape[1:])
    out = (joints[:, None] + noise).astype(np.float32)
    seen.append((batch, out))
    return out

  seen = []
  monkeypatch.setattr(Generator, "sample", jittery)
  settings = report.Settings(num_sequences=1, num_samples=1, repetitions=1, num_steps=2, chunk=4)
  res = report.evaluate_runs(heat, [], settings, tasks=["hoi"])
  (batch, preds), = seen
  world = Generator.to_world(preds, batch)
  want = np.mean([metrics.foot_sliding(world[i, 0]) for i in range(world.shape[0])])
  grid = np.mean([metrics.foot_sliding(preds[i, 0]) for i in range(preds.shape[0])])
  rows = res["tasks"]["hoi"]["protocols"]["omomo"]["rows"]
  run = [k for k in rows if k not in (report.GT, report.MEAN)][0]
  assert rows[run]["foot_sliding"] == pytest.approx(want, rel=1e-6)
  assert grid > 2 * want  # the grid frame's floor would have counted every frame as a contact
  gt_world = Generator.to_world(np.asarray(batch["joints"]), batch)
  assert rows[report.GT]["foot_sliding"] == pytest.approx(
      np.mean([metrics.foot_sliding(g) for g in gt_world]), rel=1e-6)
  assert rows[run]["mpjpe_cm"] == pytest.approx(
      np.mean([metrics.to_cm(metrics.mpjpe(preds[i, 0], batch["joints"][i])) for i in range(len(preds))]), rel=1e-5)


def test_teacher_forced_draws_x_t_with_the_runs_sampling_generator(runs):
  """The probe's teacher-forced x_t come from the run's sampling generator (`generate.draws`:
  the counter hash where config.diffusion.noise_rng resolves to it, as on CPU by default)."""
  from uniinter_jax import diffusion
  from uniinter_jax.eval import generative
  from uniinter_jax.generate import draws
  heat, _, _ = runs
  g = Generator.from_workdir(heat)
  assert draws(g.setup) == "hash"
  batch = g.prepare(report.task_samples(g.config, "hoi", "test", 2))
  key = jax.random.key(2)
  got = generative.teacher_forced(g, batch, [40], key)[40]["cm"]
  joints = jnp.asarray(batch["joints"], jnp.float32)
  mask = np.asarray(g.grid.contains(joints))
  tb = jnp.full((joints.shape[0],), 40, jnp.int32)

  def error_cm(rng):
    x_t = diffusion.q_sample_from_key(g.setup.schedule, g.to_diffusion(joints), tb, jax.random.fold_in(key, 0), rng)
    return float(np.linalg.norm(np.asarray(g.predict(batch, x_t, tb) - joints), axis=-1)[mask].mean() * 100.0)
  assert error_cm("hash") == pytest.approx(got, rel=1e-6)
  assert error_cm("jax") != pytest.approx(got, rel=1e-6)


def test_train_windows_without_text_features_give_the_mean_motion_row(runs):
  """The mean motion's train windows, built beside the sampler, need no text features (and leave
  the Generator's text cache alone); the row scores their mean against the test windows."""
  from uniinter_jax.eval import protocols
  heat, _, _ = runs
  g = Generator.from_workdir(heat)
  train = report.task_samples(g.config, "hoi", "train", 0)
  before = len(g.text)
  ref = report.windows(g, train, "sliding", text_features=False)
  assert "text_features" not in ref and len(g.text) == before
  full = report.windows(g, train, "sliding")
  np.testing.assert_array_equal(ref["joints"], full["joints"])
  assert ref["text"] == full["text"] and len(g.text) > before
  settings = report.Settings(num_sequences=1, num_samples=1, num_steps=1, chunk=4)
  res = report.evaluate_runs(heat, [], settings, tasks=["hoi"])
  test = report.windows(g, report.task_samples(g.config, "hoi", "test", 1), "sliding")
  n, mean = len(test["name"]), np.asarray(ref["joints"]).mean(axis=0)
  world = lambda x: Generator.to_world(np.asarray(x), test)  # noqa: E731
  want = protocols.omomo(world(np.broadcast_to(mean, (n, 1) + mean.shape)), world(test["joints"]),
                         world(test["object_points"]), np.asarray(test["object_mask"]))
  got = res["tasks"]["hoi"]["protocols"]["omomo"]["rows"][report.MEAN]
  assert got["mpjpe_cm"] == pytest.approx(want["mpjpe_cm"], rel=1e-6) and got["mpjpe_cm"] > 0
