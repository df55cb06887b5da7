"""Scene files: JSON / YAML -> Sample, primitives, poses, partner, scene, errors."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from uniinter_jax import skeleton as sk
from uniinter_jax.data import pipeline
from uniinter_jax.data.scene_file import load_scene, placeholder_joints, read_scene
from uniinter_jax.data.synthetic import SyntheticConfig, SyntheticDataset

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXAMPLE = os.path.join(REPO, "examples", "scenes", "carry_box.yaml")


def _write(tmp_path, data, name="s.json"):
  p = tmp_path / name
  p.write_text(json.dumps(data))
  return str(p)


def test_example_yaml_loads_as_hoi_with_placeholder_at_start():
  s = load_scene(EXAMPLE, num_frames=16)
  assert s.task == "hoi" and s.dataset == "scene" and s.name == "carry_box"
  assert s.joints.shape == (16, 22, 3) and s.joints.dtype == np.float32
  np.testing.assert_allclose(s.joints[0, sk.PELVIS], [0.0, 0.93, 0.0], atol=1e-6)
  np.testing.assert_array_equal(s.joints[0], s.joints[-1])
  (box,) = s.objects
  assert box.name == "box" and box.points.shape == (16, 1000, 3)
  np.testing.assert_allclose(box.points.min((0, 1)), [-0.2, 0.0, 0.7], atol=1e-5)
  np.testing.assert_allclose(box.points.max((0, 1)), [0.2, 0.3, 1.1], atol=1e-5)
  # The pipeline puts the grid origin at `start`.
  item = pipeline.prepare(s, pipeline.PipelineConfig(num_frames=16), None, train=False)
  np.testing.assert_allclose(item["origin"], [0.0, 0.93, 0.0], atol=1e-6)
  np.testing.assert_allclose(item["joints"][0, 0], 0.0, atol=1e-6)


def test_facing_turns_the_placeholder_about_y():
  # The rest pose faces +z with its left side at +x; facing 90 turns +z to +x (left side to -z).
  j = placeholder_joints(np.array([1.0, 0.9, 2.0]), 90.0, 3)
  np.testing.assert_allclose(j[:, 0], [[1.0, 0.9, 2.0]] * 3, atol=1e-6)
  left = j[0, sk.LEFT_HIP] - j[0, sk.RIGHT_HIP]
  assert left[2] < -0.1 and abs(left[0]) < 0.01
  left0 = placeholder_joints(np.zeros(3), 0.0, 1)[0]
  left0 = left0[sk.LEFT_HIP] - left0[sk.RIGHT_HIP]
  assert left0[0] > 0.1 and abs(left0[2]) < 0.01


def test_compound_with_mesh_file_pose_file_partner_scene_and_goal(tmp_path):
  import trimesh
  T = 10
  trimesh.creation.box(extents=(0.2, 0.2, 0.2)).export(tmp_path / "cube.obj")
  t = np.linspace(0, 1, T)
  half = np.pi / 4  # 90 degrees about y, as a (w, x, y, z) quaternion
  quat = np.tile([np.cos(half), 0.0, np.sin(half), 0.0], (T, 1))
  np.savez(tmp_path / "poses.npz", rotation=quat, translation=np.stack([t, np.full(T, 0.5), np.zeros(T)], -1))
  partner = SyntheticDataset(SyntheticConfig(sequences_per_task=1), "test", "hhi")[0].joints[:T]
  np.savez(tmp_path / "partner.npz", joints=partner)
  path = _write(tmp_path, {
      "text": "hand the cube over at the table", "start": [0, 0.9, 0], "facing": 30, "frames": T,
      "objects": [{"name": "cube", "mesh": "cube.obj", "points": 50, "poses": {"file": "poses.npz"}},
                  {"mesh": {"cylinder": {"radius": 0.1, "height": 0.4}}, "points": 20,
                   "poses": {"translation": [1, 0.2, 1]}}],
      "partner": {"joints": "partner.npz", "points": 64},
      "scene": {"points": 500, "meshes": [{"plane": [3, 3]},
                                          {"mesh": {"box": [1.0, 0.7, 0.6]}, "position": [1.5, 0.35, 0]}]},
      "goal": [2, 0, 1]})
  loaded = read_scene(path, num_frames=8)
  s = loaded.sample
  assert s.task == "compound" and s.num_frames == T
  cube, cyl = s.objects
  assert cube.points.shape == (T, 50, 3) and cyl.points.shape == (T, 20, 3) and cyl.name == "object1"
  np.testing.assert_allclose(cube.points.mean(1)[:, [0, 2]], np.stack([t, np.zeros(T)], -1), atol=0.05)
  # Quaternion rotation = the matrix the PosedMesh carries; points are R p + t on the mesh.
  np.testing.assert_allclose(loaded.objects[0].rotation[0], [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-6)
  np.testing.assert_allclose(loaded.objects[0].at(3).bounds, [[t[3] - 0.1, 0.4, -0.1], [t[3] + 0.1, 0.6, 0.1]],
                             atol=1e-5)
  np.testing.assert_allclose(cyl.points[..., 1].min(), 0.0, atol=1e-5)  # upright: y spans [-0.2, 0.2] + 0.2
  np.testing.assert_allclose(cyl.points[..., 1].max(), 0.4, atol=1e-5)
  (h,) = s.humans
  assert h.points.shape == (T, 64, 3) and s.body_source == "surrogate"
  np.testing.assert_allclose(s.partner_joints, partner, atol=1e-6)
  (scene,) = s.scenes
  assert scene.points.shape == (500, 3)
  assert scene.points[:, 1].min() >= -1e-6 and scene.points[:, 1].max() == pytest.approx(0.7, abs=1e-5)
  assert len(loaded.scene_meshes) == 2
  np.testing.assert_allclose(s.goal, [2, 0, 1])
  assert s.validate() is s


@pytest.mark.parametrize("spec,task", [({"scene": {"mesh": {"plane": [2, 2]}}}, "hsi"), ({"goal": [1, 0, 1]}, "hsi"),
                                       ({"objects": [{"mesh": {"sphere": 0.2}}], "task": "compound"}, "compound")])
def test_task_inference_and_override(tmp_path, spec, task):
  s = load_scene(_write(tmp_path, {"text": "t", "start": [0, 0.9, 0], **spec}), num_frames=4)
  assert s.task == task


def test_rotation_formats_agree(tmp_path):
  base = {"text": "t", "start": [0, 0.9, 0]}
  ang = 0.7
  rots = {"axis": [0, ang, 0], "quat": [np.cos(ang / 2), 0, np.sin(ang / 2), 0],
          "mat": [[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]]}
  pts = []
  for k, r in rots.items():
    obj = {"mesh": {"box": [0.3, 0.2, 0.1]}, "points": 30, "poses": {"rotation": r, "translation": [0, 0, 1]}}
    pts.append(read_scene(_write(tmp_path, {**base, "objects": [obj]}, f"{k}.json"), num_frames=3).objects[0].rotation)
  np.testing.assert_allclose(pts[0], pts[1], atol=1e-6)
  np.testing.assert_allclose(pts[0], pts[2], atol=1e-6)
  # [3, 3] is one matrix unless told otherwise.
  three = {"rotation": [[0, 0.1, 0], [0, 0.2, 0], [0, 0.3, 0]], "rotation_format": "axis_angle",
           "translation": [0, 0, 0]}
  obj = {"mesh": {"box": [0.3, 0.2, 0.1]}, "points": 5, "poses": three}
  r = read_scene(_write(tmp_path, {**base, "frames": 3, "objects": [obj]}, "aa.json"), num_frames=3).objects[0].rotation
  np.testing.assert_allclose(r[2, 0, 2], np.sin(0.3), atol=1e-6)


@pytest.mark.parametrize("patch,match", [
    ({"text": None}, r"text: required"),
    ({"start": None}, r"start: required"),
    ({"start": [0, 1]}, r"start: expected 3 finite numbers"),
    ({"fps": 0}, r"fps: expected a number > 0"),
    ({"fps": "fast"}, r"fps: expected a finite number"),
    ({"frames": 2}, r"frames: expected >= num_frames = 4"),
    ({"task": "dance"}, r"task: expected one of"),
    ({"colour": "red"}, r"colour: unknown field"),
    ({"objects": [{"mesh": "missing.obj"}]}, r"objects\[0\]\.mesh: file not found: expected .*missing\.obj"),
    ({"objects": [{"mesh": {"box": [1, 1]}}]}, r"objects\[0\]\.mesh\.box: expected 3 finite numbers"),
    ({"objects": [{"mesh": {"torus": 1}}]}, r"objects\[0\]\.mesh: expected a file path or exactly one primitive"),
    ({"objects": [{"mesh": {"sphere": 0.1}, "poses": {"rotation": [1, 2, 3, 4, 5]}}]},
     r"objects\[0\]\.poses\.rotation: expected finite"),
    ({"objects": [{"mesh": {"sphere": 0.1}, "poses": {"translation": [[0, 0, 0]] * 3}}]},
     r"objects\[0\]\.poses\.translation: expected 1 \(static\) or 4 frames, got 3"),
    ({"objects": [{"mesh": {"sphere": 0.1}, "points": 0}]}, r"objects\[0\]\.points: expected an integer >= 1"),
    ({"partner": "nobody.npz"}, r"partner\.joints: file not found: expected .*nobody\.npz"),
    ({"scene": {"meshes": [{"mesh": {"plane": [1, 1]}, "position": [0, 0]}]}},
     r"scene\.meshes\[0\]\.position: expected 3"),
])
def test_errors_name_the_file_and_field(tmp_path, patch, match):
  data = {"text": "walk", "start": [0, 0.9, 0], "objects": [{"mesh": {"sphere": 0.1}}]}
  data.update(patch)
  data = {k: v for k, v in data.items() if v is not None}
  path = _write(tmp_path, data)
  with pytest.raises(ValueError, match=match) as e:
    load_scene(path, num_frames=4)
  assert path in str(e.value)


def test_bad_partner_shape_and_file_types(tmp_path):
  np.save(tmp_path / "p.npy", np.zeros((4, 21, 3)))
  with pytest.raises(ValueError, match=r"partner\.joints: .*expected finite f32\[T, 22, 3\]"):
    load_scene(_write(tmp_path, {"text": "t", "start": [0, 0.9, 0], "partner": "p.npy"}), num_frames=4)
  with pytest.raises(ValueError, match=r"path: expected a scene file ending in \.json, \.yaml or \.yml"):
    (tmp_path / "s.txt").write_text("{}")
    load_scene(str(tmp_path / "s.txt"), num_frames=4)
  with pytest.raises(FileNotFoundError, match="scene file not found"):
    load_scene(str(tmp_path / "none.yaml"), num_frames=4)


def test_yaml_without_pyyaml_names_the_package(monkeypatch):
  import sys
  monkeypatch.setitem(sys.modules, "yaml", None)
  with pytest.raises(ImportError, match="pyyaml"):
    load_scene(EXAMPLE, num_frames=4)
