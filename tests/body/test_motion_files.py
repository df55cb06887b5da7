"""Motion files from other corpora: HumanML3D new_joints and AMASS-style .npz (posed with the
user's body-model file) as scene-file partners and as training motion."""
from __future__ import annotations

import json

import numpy as np
import pytest
from body_helpers import make_model_dict, numpy_lbs

from uniinter_jax import skeleton as sk
from uniinter_jax.data import motion_files as mf
from uniinter_jax.data.scene_file import read_scene

# The JAX SMPL forward runs in float32: joints within ~3 m of the origin carry ~3e-7 m of
# rounding per operation over a 22-joint chain; 2e-5 m bounds it with room (the numpy
# reference is float64).
FK_TOL = 2e-5


def _amass(tmp_path, *, T=13, fps=60.0, name="clip.npz", seed=0, **extra):
  rng = np.random.default_rng(seed)
  poses = np.zeros((T, 156))  # SMPL+H: 52 joints; the hands must not matter
  poses[:, :66] = rng.normal(0.0, 0.3, (T, 66)) + np.linspace(0, 1, T)[:, None] * 0.2
  poses[:, 66:] = rng.normal(0.0, 1.0, (T, 90))
  trans = np.array([0.5, -1.0, 0.9]) + np.arange(T)[:, None] / fps * np.array([0.4, 0.3, 0.0])
  betas = rng.normal(0.0, 1.0, 16)  # more than the model's 10: the rest are ignored
  d = dict(poses=poses, trans=trans, betas=betas, mocap_framerate=np.array(fps), **extra)
  path = tmp_path / name
  np.savez(path, **d)
  return str(path), d


def _reference_joints(model, d):
  """numpy LBS of every frame, z up -> y up by (x, y, z) -> (x, z, -y)."""
  T = d["poses"].shape[0]
  out = np.stack([numpy_lbs(model, d["betas"][:10], d["poses"][t, :66].reshape(22, 3), d["trans"][t])[1]
                  for t in range(T)])
  return np.stack([out[..., 0], out[..., 2], -out[..., 1]], -1)


def test_read_amass_matches_numpy_lbs_and_turns_z_up_into_y_up(tmp_path, npz_path):
  model = make_model_dict()
  path, d = _amass(tmp_path)
  joints, fps = mf.read_amass(path, str(npz_path))
  assert fps == 60.0 and joints.shape == (13, 22, 3)
  np.testing.assert_allclose(joints, _reference_joints(model, d), rtol=0, atol=FK_TOL)
  # z up -> y up: the file's +z translation is the y-up frame's +y (AMASS trans has z = 0.9 -> y = 0.9).
  shifted = dict(d, trans=d["trans"] + [0.0, 0.0, 1.0])
  np.savez(tmp_path / "up.npz", **shifted)
  up, _ = mf.read_amass(tmp_path / "up.npz", str(npz_path))
  np.testing.assert_allclose(up - joints, np.broadcast_to([0.0, 1.0, 0.0], joints.shape), rtol=0, atol=FK_TOL)
  kept, _ = mf.read_amass(path, str(npz_path), up="y")
  np.testing.assert_allclose(kept[..., 1], -joints[..., 2], rtol=0, atol=FK_TOL)
  # read_motion: resampled to 30 fps (every other 60-fps frame).
  at30 = mf.read_motion(path, body_model=str(npz_path))
  np.testing.assert_allclose(at30, joints[::2], rtol=0, atol=1e-12)


def test_amass_errors_name_the_file_and_key(tmp_path, npz_path):
  path, d = _amass(tmp_path)
  np.savez(tmp_path / "nofps.npz", poses=d["poses"], trans=d["trans"])
  with pytest.raises(ValueError, match=r"expected key 'mocap_framerate' .*give fps= instead"):
    mf.read_amass(tmp_path / "nofps.npz", str(npz_path))
  assert mf.read_amass(tmp_path / "nofps.npz", str(npz_path), fps=50)[1] == 50.0
  np.savez(tmp_path / "short.npz", poses=d["poses"][:, :60], trans=d["trans"], mocap_framerate=30)
  with pytest.raises(ValueError, match=r"key 'poses': expected f\[T, 3 K\] axis-angle with K >= 22 joints"):
    mf.read_amass(tmp_path / "short.npz", str(npz_path))
  np.savez(tmp_path / "trans.npz", poses=d["poses"], trans=d["trans"][:4], mocap_framerate=30)
  with pytest.raises(ValueError, match=r"key 'trans': expected shape \(13, 3\) like 'poses', got \(4, 3\)"):
    mf.read_amass(tmp_path / "trans.npz", str(npz_path))
  with pytest.raises(ValueError, match="body_model: required"):
    mf.read_motion(path)
  with pytest.raises(ValueError, match="up: expected 'y' or 'z'"):
    mf.read_amass(path, str(npz_path), up="x")


def test_humanml3d_reader(tmp_path):
  clip = sk.rest_pose()[None].repeat(21, 0) + np.linspace(0, 1, 21)[:, None, None] * [0.0, 0.0, 1.0]
  np.save(tmp_path / "000001.npy", clip.astype(np.float32))
  joints, fps = mf.read_humanml3d(tmp_path / "000001.npy")
  assert fps == 20.0 and joints.shape == (21, 22, 3)
  at30 = mf.read_motion(tmp_path / "000001.npy", format="humanml3d")
  assert at30.shape == (31, 22, 3)  # 1 s at 30 fps
  np.testing.assert_allclose(at30[:, 0, 2], np.linspace(0, 1, 31), rtol=0, atol=1e-6)  # float32 file
  np.save(tmp_path / "bad.npy", np.zeros((5, 24, 3), np.float32))
  with pytest.raises(ValueError, match=r"expected HumanML3D new_joints f32\[T, 22, 3\] .* got shape \(5, 24, 3\)"):
    mf.read_humanml3d(tmp_path / "bad.npy")


def test_scene_file_amass_partner(tmp_path, npz_path):
  path, d = _amass(tmp_path, T=13, fps=60.0)
  scene = tmp_path / "s.json"
  scene.write_text(json.dumps({"text": "greet", "start": [0.0, 0.9, 0.0], "frames": 6,
                               "partner": {"amass": "clip.npz", "body_model": str(npz_path), "points": 30}}))
  got = read_scene(str(scene), num_frames=6).sample.partner_joints
  # float32 Sample storage on top of the float32 forward pass.
  np.testing.assert_allclose(got, _reference_joints(make_model_dict(), d)[::2][:6], rtol=0, atol=FK_TOL)
  scene.write_text(json.dumps({"text": "greet", "start": [0.0, 0.9, 0.0], "partner": {"amass": "clip.npz"}}))
  with pytest.raises(ValueError, match=r"partner\.body_model: required with amass"):
    read_scene(str(scene), num_frames=6)


def _corpus(tmp_path, fmt, npz_path=None):
  """A HumanML3D-layout folder: train.txt / test.txt, motions, texts."""
  root = tmp_path / "corpus"
  (root / "texts").mkdir(parents=True)
  sub = root / ("new_joints" if fmt == "humanml3d" else "amass")
  sub.mkdir()
  ids = {"train": ["000001", "000002"], "test": ["000003"]}
  motions = {}
  for split, names in ids.items():
    (root / f"{split}.txt").write_text("\n".join(names) + "\n")
    for k, i in enumerate(names):
      (root / "texts" / f"{i}.txt").write_text(f"a person walks forward {i}#a/DET person/NOUN#0.0#0.0\nsecond\n")
      if fmt == "humanml3d":
        clip = (sk.rest_pose()[None] + (np.arange(9) / 20.0)[:, None, None] * [0.3 * (k + 1), 0.0, 0.5])
        np.save(sub / f"{i}.npy", clip.astype(np.float32))
        motions[i] = clip
      else:
        p, d = _amass(sub, T=13, fps=60.0, name=f"{i}.npz", seed=k)
        motions[i] = d
  return str(root), motions


def test_motion_corpus_as_training_data(tmp_path):
  from helpers import tiny_run_config
  from uniinter_jax.run import data as data_lib
  root, motions = _corpus(tmp_path, "humanml3d")
  c = tiny_run_config("hsi", 8)
  c.data.source, c.data.root, c.data.random_crop, c.data.yaw_augment = "motion", root, False, False
  (ds,) = data_lib.datasets(c, "motion", root, "train")
  assert len(ds) == 2 and ds.task == "hsi" and ds.dataset == "motion_humanml3d"
  s = ds[1]
  assert s.text == "a person walks forward 000002" and s.joints.shape == (13, 22, 3)  # 0.4 s at 30 fps
  np.testing.assert_allclose(s.joints[:, 0], sk.rest_pose()[0] + (np.arange(13) / 30.0)[:, None] * [0.6, 0.0, 0.5],
                             rtol=0, atol=1e-6)
  loader, desc = data_lib.make_loader(c, batch_size=2)
  assert desc.startswith(f"data: motion files from {root}: motion_humanml3d(2, task hsi)")
  batch = next(loader)
  loader.close()
  assert batch["joints"].shape == (2, 8, 22, 3) and not batch["human_mask"].any() and not batch["scene_mask"].any()
  assert set(batch["text"]) == {"a person walks forward 000001", "a person walks forward 000002"}
  (test,) = data_lib.datasets(c, "motion", root, "test")
  assert len(test) == 1 and test[0].name == "000003"
  with pytest.raises(FileNotFoundError, match=r"data\.root: no split file .*val\.txt"):
    data_lib.datasets(c, "motion", root, "val")


def test_amass_corpus_needs_the_body_model(tmp_path, npz_path):
  from helpers import tiny_run_config
  from uniinter_jax.run import data as data_lib
  root, motions = _corpus(tmp_path, "amass")
  c = tiny_run_config("hsi", 4)
  c.data.source, c.data.root, c.data.motion_format = "motion", root, "amass"
  with pytest.raises(ValueError, match="body_model: required for AMASS-style files"):
    data_lib.datasets(c, "motion", root, "train")
  c.data.body_model = str(npz_path)
  (ds,) = data_lib.datasets(c, "motion", root, "train")
  np.testing.assert_allclose(ds[0].joints, _reference_joints(make_model_dict(), motions["000001"])[::2],
                             rtol=0, atol=FK_TOL)
