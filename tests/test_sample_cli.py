"""experiments/sample.py: a checkpoint -> npz / gif / glb for scene files and dataset items.

The checkpoint is the tiny model at initialisation (saved through the training
Checkpointer, no training step): the test checks the plumbing (restore, conditions,
frames, files), not the motion quality.
"""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from experiments import sample as sample_cli  # noqa: E402
from helpers import save_untrained_run, tiny_run_config  # noqa: E402
from uniinter_jax.generate import Generator  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLE = os.path.join(REPO, "examples", "scenes", "carry_box.yaml")
T = 8
# The physical extent of the grid (metres, paper extent at every resolution).
HALF_EXTENT = np.array([2.4, 1.2, 2.4])


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  wd = str(tmp_path_factory.mktemp("run"))
  # an untrained official-path model: random logits, so samples differ by seed (with the
  # joint-wise skip an untrained model's U-Net is zero and every sample is the grid centre)
  save_untrained_run(wd, tiny_run_config("hoi", T, input_skip="none"), step=3)
  return wd


def _compound_scene(tmp_path) -> str:
  from uniinter_jax.data.synthetic import SyntheticConfig, SyntheticDataset
  partner = SyntheticDataset(SyntheticConfig(sequences_per_task=1), "test", "hhi")[0].joints[:T]
  np.savez(tmp_path / "partner.npz", joints=partner)
  path = tmp_path / "meet.json"
  path.write_text(json.dumps({
      "text": "walk to the table and greet the person", "start": [3.0, 0.9, -1.0], "facing": 45,
      "partner": "partner.npz", "objects": [{"name": "cup", "mesh": {"cylinder": {"radius": 0.04, "height": 0.1}},
                                             "points": 100, "poses": {"translation": [3.5, 0.8, -0.5]}}],
      "scene": {"meshes": [{"plane": [4, 4]}, {"mesh": {"box": [1, 0.75, 0.6]}, "position": [3.5, 0.375, -0.5]}]},
      "goal": [3.5, 0.0, 0.5]}))
  return str(path)


def test_sample_cli_scene_files_and_dataset_items(workdir, tmp_path):
  out = str(tmp_path / "out")
  meet = _compound_scene(tmp_path)
  rc = sample_cli.main(["sample", f"--workdir={workdir}", f"--scene={EXAMPLE},{meet}", "--split=test", "--task=hoi",
                        "--indices=1", "--num_steps=2", "--num_samples=2", "--seed=1", f"--out={out}",
                        "--formats=npz,gif,glb", "--quiet"])
  assert rc == 0
  names = ["carry_box", "meet", "synthetic_hoi_test_00001"]
  files = sorted(os.listdir(out))
  for n in names:
    for k in range(2):
      for ext in ("npz", "gif", "glb"):
        assert f"{n}_s{k}.{ext}" in files, (n, files)
  starts = {"carry_box": [0.0, 0.93, 0.0], "meet": [3.0, 0.9, -1.0]}
  from PIL import Image
  import trimesh
  yaws = []
  for n in names:
    z = np.load(os.path.join(out, f"{n}_s0.npz"))
    j = z["joints"]
    assert j.shape == (T, 22, 3) and j.dtype == np.float32 and np.all(np.isfinite(j))
    assert int(z["step"]) == 3 and int(z["num_steps"]) == 2 and bool(z["ema"]) and np.isnan(z["guidance"])
    origin = np.asarray(starts[n]) if n in starts else z["ground_truth"][0, 0]
    frame = {"origin": z["origin"][None], "yaw": z["yaw"][None]}
    # the grid origin, turned back to the world (the run's canonical heading): the first-frame pelvis
    np.testing.assert_allclose(Generator.to_world(np.zeros((1, 3)), frame)[0], origin, atol=1e-5)
    # World frame: frame-0 pelvis within the grid around the start / ground truth.
    assert np.all(np.abs(j[0, 0] - origin) <= HALF_EXTENT + 1e-3), (n, j[0, 0], origin)
    # joints = (joints_grid + origin) @ R(yaw)
    np.testing.assert_allclose(j, Generator.to_world(z["joints_grid"][None], frame)[0], atol=1e-5)
    yaws.append(float(z["yaw"]))
    assert ("ground_truth" in z.files) == (n not in starts)
    with Image.open(os.path.join(out, f"{n}_s0.gif")) as im:
      assert im.n_frames == T
    scene = trimesh.load(os.path.join(out, f"{n}_s0.glb"))
    assert sum(k.startswith("skeleton_t") for k in scene.geometry) == 8
  assert any(abs(y) > 1e-3 for y in yaws)  # the canonical heading turned some: the frame checks have teeth
  # Two samples of one condition differ; the dataset item's text is its caption.
  a, b = (np.load(os.path.join(out, f"carry_box_s{k}.npz"))["joints"] for k in range(2))
  assert not np.allclose(a, b)
  meet_glb = trimesh.load(os.path.join(out, "meet_s0.glb"))
  assert {"partner_t000", "cup_t000", "scene0", "scene1", "goal"} <= set(meet_glb.geometry)


def test_sample_cli_errors(workdir, tmp_path, capsys, monkeypatch):
  assert sample_cli.main(["sample", "--num_steps=2"]) == 2
  assert "--workdir" in capsys.readouterr().err
  assert sample_cli.main(["sample", f"--workdir={tmp_path / 'nothing'}"]) == 2
  assert "--workdir: expected a training run directory" in capsys.readouterr().err
  assert sample_cli.main(["sample", f"--workdir={workdir}", f"--scene={tmp_path / 'missing.yaml'}", "--quiet"]) == 2
  err = capsys.readouterr().err
  assert err.count("\n") == 1 and err.startswith("--scene: path: scene file not found")
  assert sample_cli.main(["sample", f"--workdir={workdir}", "--guidance=strong"]) == 2
  assert capsys.readouterr().err.startswith("--guidance: expected 'none' or a number")
  with pytest.raises(ValueError, match="--formats"):
    sample_cli.run(workdir, scenes=[EXAMPLE], formats=("npz", "avi"))
  with pytest.raises(ValueError, match=r"--task/--dataset: no dataset of the run matches task='hhi'"):
    sample_cli.run(workdir, split="test", task="hhi", out=str(tmp_path))
  with pytest.raises(ValueError, match="--guidance"):
    sample_cli.parse_guidance("strong")
  assert sample_cli.parse_guidance("none") is None and sample_cli.parse_guidance("2.5") == 2.5
  monkeypatch.setattr(sample_cli.shutil, "which", lambda name: None)
  with pytest.raises(RuntimeError, match="ffmpeg"):
    sample_cli.run(workdir, scenes=[EXAMPLE], formats=("npz", "mp4"))


def test_sample_with_only_the_workdir_samples_the_first_test_item_of_each_dataset(workdir, tmp_path, capsys):
  out = str(tmp_path / "out")
  assert sample_cli.main(["sample", f"--workdir={workdir}", "--num_steps=2", "--formats=npz", f"--out={out}"]) == 0
  said = capsys.readouterr().out
  assert "no --scene or --split: sampling item 0 of the run's test split" in said
  assert sorted(os.listdir(out)) == ["synthetic_hoi_test_00000_s0.npz"]  # the run's one task, hoi; item 0
  z = np.load(os.path.join(out, "synthetic_hoi_test_00000_s0.npz"))
  assert str(z["source"]) == "dataset:synthetic/test/0" and z["joints"].shape == (T, 22, 3)
  from uniinter_jax.run import data as data_lib
  (ds,) = data_lib.datasets(tiny_run_config("hoi", T), "synthetic", None, "test")
  assert str(z["text"]) == ds[0].text
