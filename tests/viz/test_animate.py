"""Animations (GIF / MP4) and the GLB export."""
from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("matplotlib")
pytest.importorskip("PIL")

from PIL import Image  # noqa: E402

from uniinter_jax import skeleton as sk  # noqa: E402
from uniinter_jax.data.scene_file import read_scene  # noqa: E402
from uniinter_jax.data.synthetic import SyntheticConfig, SyntheticDataset  # noqa: E402
from uniinter_jax.viz import animate as animate_lib  # noqa: E402
from uniinter_jax.viz.animate import Entities, animate  # noqa: E402
from uniinter_jax.viz.export import default_frames, export_glb  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXAMPLE = os.path.join(REPO, "examples", "scenes", "carry_box.yaml")


def _walk(T, start=(0.0, 0.93, 0.0)):
  j = sk.rest_pose() - sk.rest_pose()[0] + np.asarray(start, np.float32)
  return (j[None] + np.linspace(0, 1, T)[:, None, None] * np.array([0, 0, 1.0])).astype(np.float32)


def test_gif_has_one_frame_per_motion_frame_with_all_entities(tmp_path):
  hhi = SyntheticDataset(SyntheticConfig(sequences_per_task=1), "test", "compound")[0]
  T = 16
  ents = Entities.from_sample(hhi).crop(0, T)
  ents = Entities(humans=ents.humans, objects=ents.objects, scenes=ents.scenes, partner_joints=_walk(T, (1, 0.9, 1)),
                  goal=np.array([1.0, 0.0, 2.0], np.float32))
  path = animate(hhi.joints[:T], ents, str(tmp_path / "m.gif"), title="a caption", ground_truth=hhi.joints[:T])
  with Image.open(path) as im:
    assert im.n_frames == T
    assert im.size[0] > 1.5 * im.size[1]  # two views side by side


def test_gif_from_a_sample_and_a_single_view(tmp_path):
  s = read_scene(EXAMPLE, num_frames=20).sample
  path = animate(_walk(20), s, str(tmp_path / "one.gif"), views=("top",), fps=10)
  with Image.open(path) as im:
    assert im.n_frames == 20
    assert im.info["duration"] == 100


def test_png_is_a_sheet_of_evenly_spaced_frames(tmp_path):
  T = 9
  gif = animate(_walk(T), None, str(tmp_path / "m.gif"), views=("side",))
  png = animate(_walk(T), None, str(tmp_path / "m.png"), views=("side",), still_frames=3)
  with Image.open(gif) as im:
    w, h = im.size
    first = np.asarray(im.convert("RGB"))
    im.seek(4)
    middle = np.asarray(im.convert("RGB"))
  sheet = np.asarray(Image.open(png).convert("RGB"))
  assert sheet.shape == (2 * h, 2 * w, 3)  # frames 0, 4, 8: two to a row, the fourth tile blank
  # the middle frame, as the GIF drew it (the GIF's 256-colour palette may round a few anti-aliased pixels)
  assert np.abs(sheet[:h, w:].astype(int) - middle).mean() < 2.0
  assert np.abs(sheet[:h, :w].astype(int) - first).mean() < 2.0
  assert np.abs(first.astype(int) - middle).max() > 100  # the two frames differ: the order is tested
  assert (sheet[h:, w:] == 255).all()
  with pytest.raises(ValueError, match=r"still_frames: expected 1 <= still_frames <= T = 9, got 10"):
    animate(_walk(T), None, str(tmp_path / "m.png"), still_frames=10)


def test_animate_errors(tmp_path, monkeypatch):
  j = _walk(4)
  with pytest.raises(ValueError, match=r"joints: expected shape \(T, 22, 3\)"):
    animate(j[:, :21], None, str(tmp_path / "a.gif"))
  with pytest.raises(ValueError, match=r"ground_truth: expected shape \(4, 22, 3\)"):
    animate(j, None, str(tmp_path / "a.gif"), ground_truth=j[:3])
  with pytest.raises(ValueError, match="views: expected"):
    animate(j, None, str(tmp_path / "a.gif"), views=("front",))
  with pytest.raises(ValueError, match=r"path: expected a file ending in \.gif, \.mp4 or \.png"):
    animate(j, None, str(tmp_path / "a.avi"))
  with pytest.raises(ValueError, match=r"entities\.objects\[0\]: expected shape \(T, N, 3\) with T = 4"):
    animate(j, Entities(objects=(np.zeros((5, 10, 3)),)), str(tmp_path / "a.gif"))
  monkeypatch.setattr(animate_lib.shutil, "which", lambda name: None)
  with pytest.raises(RuntimeError, match="ffmpeg"):
    animate(j, None, str(tmp_path / "a.mp4"))


def test_glb_reloads_with_meshes_points_and_bounds(tmp_path):
  import trimesh
  T = 12
  loaded = read_scene(EXAMPLE, num_frames=T)
  ents = Entities.from_sample(loaded.sample, loaded)
  j = _walk(T)
  path = export_glb(str(tmp_path / "m.glb"), j, ents, ground_truth=j)
  frames = default_frames(T)
  assert frames[0] == 0 and frames[-1] == T - 1 and len(frames) == 8
  scene = trimesh.load(path)
  names = set(scene.geometry)
  assert {f"skeleton_t{t:03d}" for t in frames} <= names
  assert {f"truth_t{t:03d}" for t in frames} <= names
  assert {f"box_t{t:03d}" for t in frames} <= names  # the object's mesh, posed per frame
  assert len(names) == 3 * len(frames)
  box = scene.geometry["box_t000"]
  np.testing.assert_allclose(box.bounds, [[-0.2, 0.0, 0.7], [0.2, 0.3, 1.1]], atol=1e-5)
  lo, hi = scene.bounds
  assert lo[1] > -0.1 and hi[1] < 1.7 and hi[2] > 1.0  # the walk ends 1 m forward
  # Points only (no meshes): clouds for objects, a partner skeleton, a goal, a static scene cloud.
  hhi = SyntheticDataset(SyntheticConfig(sequences_per_task=1), "test", "hhi")[0]
  pts = Entities(objects=(np.random.default_rng(0).normal(size=(T, 50, 3)),),
                 scenes=(np.zeros((100, 3)),), partner_joints=hhi.joints[:T], goal=np.array([1.0, 0.0, 1.0]))
  path = export_glb(str(tmp_path / "p.glb"), j, pts, frames=[0, 5])
  scene = trimesh.load(path)
  assert set(scene.geometry) == {"skeleton_t000", "skeleton_t005", "partner_t000", "partner_t005", "object0_t000",
                                 "object0_t005", "scene0", "goal"}
  assert isinstance(scene.geometry["object0_t000"], trimesh.PointCloud)
  with pytest.raises(ValueError, match=r"frames: expected a non-empty list of indices in \[0, 12\)"):
    export_glb(str(tmp_path / "q.glb"), j, None, frames=[12])
  with pytest.raises(ValueError, match=r"path: expected a file ending in \.glb"):
    export_glb(str(tmp_path / "q.gltf"), j)
