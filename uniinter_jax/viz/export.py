"""3-D export of a motion and its entities as a glTF binary (.glb) via trimesh.

    export_glb("out.glb", joints, Entities.from_sample(sample, loaded), frames=None)

The scene holds, for each selected frame t (default: up to 8 evenly spaced), one
mesh `skeleton_tNNN` (a sphere per joint and a cylinder per bone, coloured from
dark blue at the first frame to yellow at the last); optionally `truth_tNNN`
(the ground truth, green) and `partner_tNNN` (blue); each object posed at the
frame (`<name>_tNNN`: its mesh where the entities carry one, else its points as a
point cloud); other humans' points per frame without partner joints
(`human<i>_tNNN`); the static scene (`scene<i>`: meshes where given, else a point
cloud); and the goal (`goal`, a red sphere). Units: metres, y up (glTF's up).
"""
from __future__ import annotations

import os
from typing import Sequence

import numpy as np

from uniinter_jax import skeleton as sk
from uniinter_jax.data.sample import Sample
from uniinter_jax.viz.animate import Entities, subsample_points, checked_inputs

START_COLOUR = np.array([68, 1, 84], np.float64)  # viridis' ends
END_COLOUR = np.array([253, 231, 37], np.float64)
TRUTH_RGBA = (44, 160, 44, 255)
PARTNER_RGBA = (31, 119, 180, 255)
OBJECT_RGBA = (255, 127, 14, 255)
SCENE_RGBA = (140, 140, 140, 255)
GOAL_RGBA = (214, 39, 40, 255)


def _trimesh():
  try:
    import trimesh
  except ImportError as e:  # pragma: no cover - trimesh is a core dependency
    raise ImportError("GLB export needs trimesh: pip install trimesh") from e
  return trimesh


def default_frames(num_frames: int, count: int = 8) -> list[int]:
  """Up to `count` evenly spaced frames in [0, num_frames), first and last included."""
  return sorted({int(f) for f in np.linspace(0, num_frames - 1, min(count, num_frames)).round()})


def skeleton_mesh(pose: np.ndarray, rgba, *, joint_radius: float = 0.025, bone_radius: float = 0.015):
  """One pose f[22, 3] as a single trimesh.Trimesh: spheres at joints, cylinders along bones."""
  tm = _trimesh()
  parts = []
  for p in pose:
    s = tm.creation.icosphere(subdivisions=1, radius=joint_radius)
    s.apply_translation(p)
    parts.append(s)
  for a, b in sk.BONES:
    if np.linalg.norm(pose[b] - pose[a]) > 1e-6:
      parts.append(tm.creation.cylinder(radius=bone_radius, segment=np.stack([pose[a], pose[b]]), sections=8))
  m = tm.util.concatenate(parts)
  m.visual.face_colors = np.tile(np.asarray(rgba, np.uint8), (len(m.faces), 1))
  return m


def _cloud(points: np.ndarray, rgba):
  tm = _trimesh()
  pts = np.asarray(points, np.float64)
  return tm.PointCloud(pts, colors=np.tile(np.asarray(rgba, np.uint8), (len(pts), 1)))


def export_glb(path: str, joints: np.ndarray, entities: Entities | Sample | None = None, *,
               frames: Sequence[int] | None = None, ground_truth: np.ndarray | None = None,
               max_points: int = 2000, seed: int = 0) -> str:
  """Writes the motion and entities at `frames` as a .glb; returns `path`.

  Args:
    path: output file, ending in .glb.
    joints: f32[T, 22, 3] the subject's motion (metres, y up).
    entities: `animate.Entities` (meshes used where present) or a Sample; frames aligned with `joints`.
    frames: frame indices to include (default `default_frames(T)`: up to 8, evenly spaced).
    ground_truth: optional f32[T, 22, 3], exported at the same frames in green.
    max_points: points kept per point cloud (scene clouds: 4x).
    seed: which points the subsampling keeps.
  Returns:
    path. Geometry names are listed in the module docstring.
  Raises:
    ValueError naming the argument.
  """
  tm = _trimesh()
  if not str(path).lower().endswith(".glb"):
    raise ValueError(f"path: expected a file ending in .glb, got {path!r}")
  j, gt, ent = checked_inputs(joints, entities, ground_truth)
  T = j.shape[0]
  if ent.object_meshes and len(ent.object_meshes) != len(ent.objects):
    raise ValueError(f"entities.object_meshes: expected one per object ({len(ent.objects)}), "
                     f"got {len(ent.object_meshes)}")
  frames = default_frames(T) if frames is None else [int(f) for f in frames]
  if not frames or any(not 0 <= f < T for f in frames):
    raise ValueError(f"frames: expected a non-empty list of indices in [0, {T}), got {frames!r}")
  rng = np.random.default_rng(seed)
  scene = tm.Scene()
  span = max(frames[-1] - frames[0], 1) if len(frames) > 1 else 1
  for t in frames:
    w = (t - frames[0]) / span if len(frames) > 1 else 0.0
    rgba = tuple(int(round(x)) for x in (1 - w) * START_COLOUR + w * END_COLOUR) + (255,)
    scene.add_geometry(skeleton_mesh(j[t], rgba), geom_name=f"skeleton_t{t:03d}", node_name=f"skeleton_t{t:03d}")
    if gt is not None:
      scene.add_geometry(skeleton_mesh(gt[t], TRUTH_RGBA), geom_name=f"truth_t{t:03d}", node_name=f"truth_t{t:03d}")
    if ent.partner_joints is not None:
      scene.add_geometry(skeleton_mesh(np.asarray(ent.partner_joints)[t], PARTNER_RGBA),
                         geom_name=f"partner_t{t:03d}", node_name=f"partner_t{t:03d}")
    else:
      for i, h in enumerate(ent.humans):
        scene.add_geometry(_cloud(subsample_points(np.asarray(h)[t], max_points, rng), PARTNER_RGBA),
                           geom_name=f"human{i}_t{t:03d}", node_name=f"human{i}_t{t:03d}")
    for i, o in enumerate(ent.objects):
      if ent.object_meshes:
        pm = ent.object_meshes[i]
        g = pm.at(t)
        if isinstance(g, tm.Trimesh):
          g.visual.face_colors = np.tile(np.asarray(OBJECT_RGBA, np.uint8), (len(g.faces), 1))
        name = f"{pm.name or f'object{i}'}_t{t:03d}"
      else:
        g = _cloud(subsample_points(np.asarray(o)[t], max_points, rng), OBJECT_RGBA)
        name = f"object{i}_t{t:03d}"
      scene.add_geometry(g, geom_name=name, node_name=name)
  if ent.scene_meshes:
    for i, m in enumerate(ent.scene_meshes):
      g = m.copy()
      if isinstance(g, tm.Trimesh):
        g.visual.face_colors = np.tile(np.asarray(SCENE_RGBA, np.uint8), (len(g.faces), 1))
      scene.add_geometry(g, geom_name=f"scene{i}", node_name=f"scene{i}")
  else:
    for i, s in enumerate(ent.scenes):
      pts = np.asarray(s)
      pts = pts if pts.ndim == 2 else pts[frames[0]]
      scene.add_geometry(_cloud(subsample_points(pts, 4 * max_points, rng), SCENE_RGBA), geom_name=f"scene{i}",
                         node_name=f"scene{i}")
  if ent.goal is not None:
    g = tm.creation.icosphere(subdivisions=2, radius=0.06)
    g.apply_translation(np.asarray(ent.goal, np.float64))
    g.visual.face_colors = np.tile(np.asarray(GOAL_RGBA, np.uint8), (len(g.faces), 1))
    scene.add_geometry(g, geom_name="goal", node_name="goal")
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  scene.export(path, file_type="glb")
  return path
