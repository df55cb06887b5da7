"""User-written scene files (JSON or YAML) -> a `Sample` to generate motion for.

A scene file describes the conditions of one generation: the caption, where the
subject starts, and any combination of objects (moving rigid meshes), a partner
(another human's joints) and a static scene (meshes), plus an optional HSI
goal. See docs/sampling.md for the format and examples/scenes/carry_box.yaml
for an example. Frame: world metres, y up, 30 fps (as every `Sample`).

Tracks (the partner's joints, object poses) may come at any frame rate: the file's `fps`
(default 30), or a track's own `fps`. They are resampled onto the model's 30 fps
(`uniinter_jax.data.resample`: linear for positions and joints, slerp for rotations) and
must last the `frames` output frames. The partner may also be a HumanML3D new_joints file
(`humanml3d: x.npy`, 20 fps unless `fps` says otherwise) or an AMASS-style .npz (`amass:
x.npz` with `body_model: your SMPL-family model file`; z up, its own frame rate), read by
`uniinter_jax.data.motion_files`.

    sample = load_scene("examples/scenes/carry_box.yaml", num_frames=40)
    loaded = read_scene(path, num_frames=40)   # + the meshes, for GLB export

There is no ground truth motion: `Sample.joints` is a placeholder, the
skeleton's rest pose (`skeleton.rest_pose`, feet on y = 0 shifted so the pelvis
is at `start`, turned by `facing`) repeated for every frame. Only its
frame-0 pelvis matters: the pipeline puts the grid origin there (the official
pipeline centres the grid on the subject's first-frame pelvis), so `start`
decides which part of the world the model sees.

Rotations of object poses: f[T, 3, 3] matrices (a single [3, 3] is one matrix),
f[T, 4] unit quaternions (w, x, y, z), or f[T, 3] axis-angle vectors (radians);
set `rotation_format` to matrix | quaternion | axis_angle where a shape is
ambiguous. The mesh's vertices are posed as p_t = R_t @ p + t_t
(`uiv.pose_points`, the OMOMO convention).
"""
from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import numpy as np

from uniinter_jax import skeleton as sk
from uniinter_jax.data import resample
from uniinter_jax.data.sample import FPS, TASKS, Entity, Sample

DEFAULT_OBJECT_POINTS = 1000
DEFAULT_SCENE_POINTS = 20000
DEFAULT_PARTNER_POINTS = 1000
DATASET = "scene"
PRIMITIVES = ("box", "cylinder", "sphere", "plane")
ROTATION_FORMATS = ("matrix", "quaternion", "axis_angle")
TOP_LEVEL = ("text", "start", "facing", "fps", "frames", "task", "name", "objects", "partner", "scene", "goal",
             "seed")


@dataclasses.dataclass(frozen=True)
class PosedMesh:
  """A rigid mesh and its per-frame pose (world metres).

  mesh: a trimesh.Trimesh in its rest pose; rotation: f32[T, 3, 3];
  translation: f32[T, 3]; vertices at frame t are `rotation[t] @ v + translation[t]`.
  """
  name: str
  mesh: Any
  rotation: np.ndarray
  translation: np.ndarray

  def at(self, t: int):
    """The mesh posed at frame t (a new trimesh.Trimesh)."""
    m = self.mesh.copy()
    h = np.eye(4)
    h[:3, :3] = self.rotation[t]
    h[:3, 3] = self.translation[t]
    m.apply_transform(h)
    return m


@dataclasses.dataclass(frozen=True)
class LoadedScene:
  """What `read_scene` returns: the Sample plus the meshes behind its point sets.

  objects: one PosedMesh per `Sample.objects` entry (same order); scene_meshes:
  the static scene's trimesh.Trimesh pieces in world coordinates; path: the file.
  """
  sample: Sample
  objects: tuple[PosedMesh, ...] = ()
  scene_meshes: tuple[Any, ...] = ()
  path: str = ""


class _Ctx:
  """Error context: the file and the field path being read."""

  def __init__(self, path: str):
    self.path = path
    self.dir = os.path.dirname(os.path.abspath(path))

  def error(self, field: str, msg: str) -> ValueError:
    return ValueError(f"scene file {self.path}: {field}: {msg}")

  def resolve(self, field: str, rel: Any) -> str:
    if not isinstance(rel, str) or not rel:
      raise self.error(field, f"expected a file path (relative to the scene file), got {rel!r}")
    full = rel if os.path.isabs(rel) else os.path.join(self.dir, rel)
    if not os.path.isfile(full):
      raise self.error(field, f"file not found: expected {full}")
    return full


def _trimesh():
  try:
    import trimesh
  except ImportError as e:  # pragma: no cover - trimesh is a core dependency
    raise ImportError("scene files need trimesh: pip install trimesh") from e
  return trimesh


def _read_mapping(path: str) -> dict:
  ext = os.path.splitext(path)[1].lower()
  if not os.path.isfile(path):
    raise FileNotFoundError(f"path: scene file not found: {path}")
  with open(path) as f:
    text = f.read()
  if ext == ".json":
    try:
      data = json.loads(text)
    except json.JSONDecodeError as e:
      raise ValueError(f"scene file {path}: not valid JSON: {e}") from e
  elif ext in (".yaml", ".yml"):
    try:
      import yaml
    except ImportError as e:
      raise ImportError(f"scene file {path}: reading YAML needs the 'pyyaml' package (pip install pyyaml); "
                        f"or write the scene as .json") from e
    try:
      data = yaml.safe_load(text)
    except yaml.YAMLError as e:
      raise ValueError(f"scene file {path}: not valid YAML: {e}") from e
  else:
    raise ValueError(f"path: expected a scene file ending in .json, .yaml or .yml, got {path!r}")
  if not isinstance(data, dict):
    raise ValueError(f"scene file {path}: expected a mapping of fields at the top level, got {type(data).__name__}")
  return data


def _vector(ctx: _Ctx, field: str, value: Any, n: int = 3) -> np.ndarray:
  try:
    v = np.asarray(value, np.float64)
  except (TypeError, ValueError):
    raise ctx.error(field, f"expected {n} numbers, got {value!r}") from None
  if v.shape != (n,) or not np.all(np.isfinite(v)):
    raise ctx.error(field, f"expected {n} finite numbers, got {value!r}")
  return v


def _number(ctx: _Ctx, field: str, value: Any, *, positive: bool = False) -> float:
  if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
    raise ctx.error(field, f"expected a finite number, got {value!r}")
  if positive and value <= 0:
    raise ctx.error(field, f"expected a number > 0, got {value!r}")
  return float(value)


def _positive(ctx: _Ctx, field: str, value: Any) -> float:
  return _number(ctx, field, value, positive=True)


def _count(ctx: _Ctx, field: str, value: Any) -> int:
  if isinstance(value, bool) or not isinstance(value, int) or value < 1:
    raise ctx.error(field, f"expected an integer >= 1, got {value!r}")
  return int(value)


def _yaw_deg(deg: float) -> np.ndarray:
  """Rotation about +y by `deg` degrees (the pipeline's yaw convention: +z turns to +x at 90)."""
  t = np.deg2rad(deg)
  c, s = np.cos(t), np.sin(t)
  return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], np.float64)


# ---------------------------------------------------------------------- meshes

def _primitive(ctx: _Ctx, field: str, spec: dict):
  tm = _trimesh()
  keys = [k for k in spec if k in PRIMITIVES]
  if len(keys) != 1:
    raise ctx.error(field, f"expected a file path or exactly one primitive of {PRIMITIVES}, got keys {sorted(spec)}")
  kind = keys[0]
  v = spec[kind]
  if kind == "box":
    ext = _vector(ctx, f"{field}.box", v)
    if np.any(ext <= 0):
      raise ctx.error(f"{field}.box", f"expected 3 extents > 0 (metres), got {v!r}")
    return tm.creation.box(extents=ext)
  if kind == "sphere":
    return tm.creation.icosphere(subdivisions=3, radius=_number(ctx, f"{field}.sphere", v, positive=True))
  if kind == "cylinder":
    if not isinstance(v, dict) or set(v) != {"radius", "height"}:
      raise ctx.error(f"{field}.cylinder", f"expected {{radius: r, height: h}}, got {v!r}")
    r = _number(ctx, f"{field}.cylinder.radius", v["radius"], positive=True)
    h = _number(ctx, f"{field}.cylinder.height", v["height"], positive=True)
    m = tm.creation.cylinder(radius=r, height=h, sections=32)
    # trimesh's axis is z; scene files are y up: stand it upright.
    m.apply_transform(tm.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    return m
  # plane: a horizontal rectangle [sx, sz] in the x-z plane at y = 0.
  try:
    sx, sz = (float(x) for x in v)
  except (TypeError, ValueError):
    raise ctx.error(f"{field}.plane", f"expected [size_x, size_z] > 0, got {v!r}") from None
  if sx <= 0 or sz <= 0:
    raise ctx.error(f"{field}.plane", f"expected [size_x, size_z] > 0, got {v!r}")
  vs = np.array([[-sx / 2, 0, -sz / 2], [sx / 2, 0, -sz / 2], [sx / 2, 0, sz / 2], [-sx / 2, 0, sz / 2]])
  return tm.Trimesh(vertices=vs, faces=[[0, 2, 1], [0, 3, 2]], process=False)


def _mesh(ctx: _Ctx, field: str, spec: Any):
  """A trimesh.Trimesh (or PointCloud) from a path or a primitive spec."""
  tm = _trimesh()
  if isinstance(spec, dict):
    return _primitive(ctx, field, spec)
  full = ctx.resolve(field, spec)
  try:
    m = tm.load(full, force="mesh")
  except Exception as e:  # trimesh raises many kinds
    raise ctx.error(field, f"could not read {full} with trimesh: {e}") from e
  if isinstance(m, tm.Trimesh) and len(m.faces) == 0 and len(m.vertices):
    m = tm.PointCloud(m.vertices)
  if len(getattr(m, "vertices", ())) == 0:
    raise ctx.error(field, f"{full} has no vertices")
  return m


def _sample_surface(mesh, count: int, rng: np.random.Generator) -> np.ndarray:
  """count points f64[count, 3] on a mesh surface (or drawn from a point cloud's points)."""
  tm = _trimesh()
  if isinstance(mesh, tm.Trimesh) and len(mesh.faces) and mesh.area > 0:
    pts, _ = tm.sample.sample_surface(mesh, count, seed=rng)
    return np.asarray(pts, np.float64)
  v = np.asarray(mesh.vertices, np.float64)
  return v[rng.choice(len(v), count, replace=len(v) < count)]


# ---------------------------------------------------------------------- poses

def _rotations(ctx: _Ctx, field: str, value: Any, fmt: str | None) -> np.ndarray:
  """f64[K, 3, 3] from matrices / quaternions (w, x, y, z) / axis-angle."""
  try:
    r = np.asarray(value, np.float64)
  except (TypeError, ValueError):
    raise ctx.error(field, f"expected numbers, got {value!r}") from None
  if fmt is not None and fmt not in ROTATION_FORMATS:
    raise ctx.error(field + "_format", f"expected one of {ROTATION_FORMATS}, got {fmt!r}")
  if fmt is None:
    fmt = ("matrix" if r.shape[-2:] == (3, 3) else "quaternion" if r.shape[-1:] == (4,)
           else "axis_angle" if r.shape[-1:] == (3,) else "?")
  want = {"matrix": "[3, 3] or [T, 3, 3]", "quaternion": "[4] or [T, 4] (w, x, y, z)",
          "axis_angle": "[3] or [T, 3] (radians)", "?": "[T, 3, 3] matrices, [T, 4] quaternions or [T, 3] axis-angle"}
  ok = {"matrix": r.ndim in (2, 3) and r.shape[-2:] == (3, 3), "quaternion": r.ndim in (1, 2) and r.shape[-1] == 4,
        "axis_angle": r.ndim in (1, 2) and r.shape[-1] == 3, "?": False}
  if not ok[fmt] or not np.all(np.isfinite(r)):
    raise ctx.error(field, f"expected finite {fmt} rotations of shape {want[fmt]}, got shape {r.shape}")
  if fmt == "matrix":
    m = r.reshape(-1, 3, 3)
    if not np.allclose(np.einsum("kij,kil->kjl", m, m), np.eye(3), atol=1e-3):
      raise ctx.error(field, "expected orthonormal rotation matrices")
    return m
  if fmt == "quaternion":
    q = r.reshape(-1, 4)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-8):
      raise ctx.error(field, "expected non-zero quaternions (w, x, y, z)")
    w, x, y, z = (q / n).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)
  a = r.reshape(-1, 3)
  th = np.linalg.norm(a, axis=-1)
  k = a / np.maximum(th, 1e-12)[:, None]
  K = np.zeros((len(a), 3, 3))
  K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
  K = K - np.swapaxes(K, 1, 2)
  s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
  return np.eye(3) + s * K + (1 - c) * (K @ K)


def _broadcast(ctx: _Ctx, field: str, x: np.ndarray, T: int) -> np.ndarray:
  if x.shape[0] == 1:
    return np.repeat(x, T, axis=0)
  if x.shape[0] != T:
    raise ctx.error(field, f"expected 1 (static) or {T} frames, got {x.shape[0]}")
  return x


def _poses(ctx: _Ctx, field: str, spec: Any, T: int, fps: float = FPS) -> tuple[np.ndarray, np.ndarray]:
  """(rotation f64[T, 3, 3], translation f64[T, 3]) from a poses spec (default: identity, origin).

  Tracks at another frame rate (the spec's `fps`, else the file's `fps`) are resampled to
  T frames at 30 fps: translations linearly, rotations by slerp."""
  if spec is None:
    return np.repeat(np.eye(3)[None], T, 0), np.zeros((T, 3))
  fmt = None
  if isinstance(spec, str):
    spec = {"file": spec}
  if not isinstance(spec, dict):
    raise ctx.error(field, f"expected a file path or a mapping with rotation / translation, got {spec!r}")
  unknown = set(spec) - {"file", "rotation", "translation", "rotation_format", "fps"}
  if unknown:
    raise ctx.error(field, f"unknown keys {sorted(unknown)}; expected file, rotation, translation, rotation_format, "
                    f"fps")
  if "fps" in spec:
    fps = _positive(ctx, f"{field}.fps", spec["fps"])
  fmt = spec.get("rotation_format")
  if "file" in spec:
    full = ctx.resolve(f"{field}.file", spec["file"])
    if full.endswith(".npy"):
      h = np.load(full)
      if h.shape[-2:] != (4, 4) or h.ndim not in (2, 3):
        raise ctx.error(f"{field}.file", f"{full}: expected a .npy of rigid transforms f32[T, 4, 4] (or [4, 4]), "
                        f"got shape {h.shape}; use a .npz with 'rotation' and 'translation' otherwise")
      h = h.reshape(-1, 4, 4)
      rot_v, trans_v = h[:, :3, :3], h[:, :3, 3]
      fmt = "matrix"
    elif full.endswith(".npz"):
      with np.load(full) as z:
        names = set(z.files)
        rk = next((k for k in ("rotation", "rotations", "obj_rot_mat") if k in names), None)
        tk = next((k for k in ("translation", "translations", "obj_trans") if k in names), None)
        if rk is None or tk is None:
          raise ctx.error(f"{field}.file", f"{full}: expected keys 'rotation' and 'translation', got {sorted(names)}")
        rot_v, trans_v = z[rk], z[tk]
    else:
      raise ctx.error(f"{field}.file", f"expected a .npz (rotation, translation) or .npy (f32[T, 4, 4]), got {full}")
  else:
    rot_v = spec.get("rotation", np.eye(3))
    trans_v = spec.get("translation", [0.0, 0.0, 0.0])
  rot = _rotations(ctx, f"{field}.rotation", rot_v, fmt)
  try:
    trans = np.asarray(trans_v, np.float64)
  except (TypeError, ValueError):
    raise ctx.error(f"{field}.translation", f"expected [x, y, z] or [T, 3] numbers, got {trans_v!r}") from None
  if trans.ndim not in (1, 2) or trans.shape[-1] != 3 or not np.all(np.isfinite(trans)):
    raise ctx.error(f"{field}.translation", f"expected finite [x, y, z] or [T, 3] (metres), got shape {trans.shape}")
  trans = trans.reshape(-1, 3)
  if fps != FPS:
    rot = _resampled(ctx, f"{field}.rotation", rot, fps, T, resample.resample_rotations)
    trans = _resampled(ctx, f"{field}.translation", trans, fps, T, resample.resample_positions)
  return _broadcast(ctx, f"{field}.rotation", rot, T), _broadcast(ctx, f"{field}.translation", trans, T)


def _resampled(ctx: _Ctx, field: str, x: np.ndarray, fps: float, T: int, fn) -> np.ndarray:
  """A track at `fps` on T frames at 30 fps (a single frame is static and stays as it is)."""
  if x.shape[0] == 1:
    return x
  try:
    return fn(x, fps, FPS, T, name="the track")
  except ValueError as e:
    raise ctx.error(field, f"a track at {fps:g} fps resampled to {FPS:g}: {e}") from None


# ---------------------------------------------------------------------- entities

def _objects(ctx: _Ctx, spec: Any, T: int, rng: np.random.Generator, fps: float = FPS) -> list[PosedMesh | Any]:
  if not isinstance(spec, list):
    raise ctx.error("objects", f"expected a list of objects, got {type(spec).__name__}")
  out = []
  for i, o in enumerate(spec):
    f = f"objects[{i}]"
    if not isinstance(o, dict):
      raise ctx.error(f, f"expected a mapping with mesh (and name, points, poses), got {o!r}")
    unknown = set(o) - {"name", "mesh", "points", "poses"}
    if unknown:
      raise ctx.error(f, f"unknown keys {sorted(unknown)}; expected name, mesh, points, poses")
    if "mesh" not in o:
      raise ctx.error(f"{f}.mesh", "required: a mesh file path or a primitive ({box: [ex, ey, ez]}, ...)")
    name = str(o.get("name", f"object{i}"))
    mesh = _mesh(ctx, f"{f}.mesh", o["mesh"])
    n = _count(ctx, f"{f}.points", o.get("points", DEFAULT_OBJECT_POINTS))
    rot, trans = _poses(ctx, f"{f}.poses", o.get("poses"), T, fps)
    rest = _sample_surface(mesh, n, rng)
    pts = np.einsum("tij,nj->tni", rot, rest) + trans[:, None, :]
    out.append((PosedMesh(name, mesh, rot.astype(np.float32), trans.astype(np.float32)),
                Entity(pts.astype(np.float32), None, name)))
  return out


PARTNER_KEYS = ("joints", "humanml3d", "amass", "body_model", "up", "fps", "points", "name")


def _partner(ctx: _Ctx, spec: Any, T: int, seed: int, fps: float = FPS) -> tuple[np.ndarray, Entity]:
  """The partner's joints f32[T, 22, 3] at 30 fps (from joints in this implementation's frame, HumanML3D new_joints or an
  AMASS-style .npz posed with the user's body model, at any frame rate) and its points."""
  from uniinter_jax.data import motion_files
  if isinstance(spec, str):
    spec = {"joints": spec}
  sources = [k for k in ("joints", "humanml3d", "amass") if isinstance(spec, dict) and k in spec]
  if not isinstance(spec, dict) or len(sources) != 1:
    raise ctx.error("partner", f"expected a joints file path or a mapping with exactly one of joints, humanml3d or "
                    f"amass (and fps, points, name), got {spec!r}")
  unknown = set(spec) - set(PARTNER_KEYS)
  if unknown:
    raise ctx.error("partner", f"unknown keys {sorted(unknown)}; expected some of {PARTNER_KEYS}")
  kind = sources[0]
  field = f"partner.{kind}"
  full = ctx.resolve(field, spec[kind])
  src_fps = _positive(ctx, "partner.fps", spec["fps"]) if "fps" in spec else None
  if kind == "amass":
    if "body_model" not in spec:
      raise ctx.error("partner.body_model", "required with amass: your SMPL / SMPL+H / SMPL-X model file "
                      "(.npz or .pkl), relative to the scene file")
    body = ctx.resolve("partner.body_model", spec["body_model"])
    up = spec.get("up", "z")
    try:
      j, src = motion_files.read_amass(full, body, fps=src_fps, up=up)
    except (ValueError, FileNotFoundError) as e:
      raise ctx.error(field, str(e)) from None
  elif kind == "humanml3d":
    try:
      j, src = motion_files.read_humanml3d(full)
    except (ValueError, FileNotFoundError) as e:
      raise ctx.error(field, str(e)) from None
    src = src_fps or src
  else:
    if full.endswith(".npz"):
      with np.load(full) as z:
        if "joints" not in z.files:
          raise ctx.error(field, f"{full}: expected key 'joints', got {sorted(z.files)}")
        j = np.asarray(z["joints"], np.float64)
    elif full.endswith(".npy"):
      j = np.asarray(np.load(full), np.float64)
    else:
      raise ctx.error(field, f"expected a .npz (key 'joints') or .npy of f32[T, 22, 3], got {full}")
    src = src_fps or fps
  if j.ndim == 2:
    j = j[None]
  if j.ndim != 3 or j.shape[1:] != (sk.NUM_JOINTS, 3) or not np.all(np.isfinite(j)):
    raise ctx.error(field, f"{full}: expected finite f32[T, 22, 3] world metres, got shape {j.shape}")
  if j.shape[0] == 1:
    j = np.repeat(j, T, 0)
  elif src != FPS:
    try:
      j = resample.resample_positions(j, src, FPS, T, name=full)
    except ValueError as e:
      raise ctx.error(field, f"a track at {src:g} fps resampled to {FPS:g}: {e}") from None
  elif j.shape[0] < T:
    raise ctx.error(field, f"{full}: expected at least {T} frames (or 1, static), got {j.shape[0]}")
  j = j[:T]
  n = _count(ctx, "partner.points", spec.get("points", DEFAULT_PARTNER_POINTS))
  from uniinter_jax.body.surrogate import surrogate_points
  pts = surrogate_points(j, n, seed=seed)
  return j.astype(np.float32), Entity(pts.astype(np.float32), None, str(spec.get("name", "partner")))


def _scene(ctx: _Ctx, spec: Any, rng: np.random.Generator) -> tuple[list, Entity]:
  """World-frame scene meshes and their static point set."""
  tm = _trimesh()
  n = DEFAULT_SCENE_POINTS
  if isinstance(spec, (str, list)):
    spec = {"meshes": spec}
  if not isinstance(spec, dict):
    raise ctx.error("scene", f"expected a mesh path, a list of meshes or a mapping with meshes/points, got {spec!r}")
  unknown = set(spec) - {"mesh", "meshes", "points", "name"}
  if unknown:
    raise ctx.error("scene", f"unknown keys {sorted(unknown)}; expected meshes (or mesh), points, name")
  items = spec.get("meshes", spec.get("mesh"))
  if items is None:
    raise ctx.error("scene.meshes", "required: a mesh path or a list of {mesh, position, facing}")
  if not isinstance(items, list):
    items = [items]
  if not items:
    raise ctx.error("scene.meshes", "expected at least one mesh")
  n = _count(ctx, "scene.points", spec.get("points", n))
  meshes = []
  for i, it in enumerate(items):
    f = f"scene.meshes[{i}]"
    if isinstance(it, str) or (isinstance(it, dict) and any(k in it for k in PRIMITIVES)):
      it = {"mesh": it}
    if not isinstance(it, dict) or "mesh" not in it:
      raise ctx.error(f, f"expected a mesh path, a primitive or {{mesh, position, facing}}, got {it!r}")
    unknown = set(it) - {"mesh", "position", "facing"}
    if unknown:
      raise ctx.error(f, f"unknown keys {sorted(unknown)}; expected mesh, position, facing")
    m = _mesh(ctx, f"{f}.mesh", it["mesh"]).copy()
    h = np.eye(4)
    h[:3, :3] = _yaw_deg(_number(ctx, f"{f}.facing", it.get("facing", 0.0)))
    h[:3, 3] = _vector(ctx, f"{f}.position", it.get("position", [0.0, 0.0, 0.0]))
    m.apply_transform(h)
    meshes.append(m)
  # Points spread over the pieces by area (point clouds count as their share by vertices).
  areas = np.array([float(getattr(m, "area", 0.0)) if isinstance(m, tm.Trimesh) else 0.0 for m in meshes])
  if areas.sum() <= 0:
    areas = np.array([float(len(m.vertices)) for m in meshes])
  share = np.floor(n * areas / areas.sum()).astype(int)
  share[np.argmax(areas)] += n - share.sum()
  pts = [_sample_surface(m, k, rng) for m, k in zip(meshes, share) if k > 0]
  return meshes, Entity(np.concatenate(pts).astype(np.float32), None, str(spec.get("name", "scene")))


def placeholder_joints(start: np.ndarray, facing_deg: float, num_frames: int) -> np.ndarray:
  """The rest pose with its pelvis at `start` (world metres), turned by `facing_deg`
  about +y (0: facing +z, 90: facing +x), repeated: f32[num_frames, 22, 3]."""
  rest = sk.rest_pose()
  rest = (rest - rest[sk.PELVIS]) @ _yaw_deg(facing_deg).T + np.asarray(start, np.float64)
  return np.repeat(rest[None].astype(np.float32), int(num_frames), 0)


def read_scene(path: str, *, num_frames: int) -> LoadedScene:
  """Reads a scene file (JSON or YAML): the Sample and the meshes behind it.

  Args:
    path: a .json / .yaml / .yml scene file (mesh and pose paths are relative to it).
    num_frames: the model's window T; the file's `frames` (default T) must be >= T.
  Returns:
    LoadedScene(sample, objects, scene_meshes, path). The sample's `joints`
    f32[frames, 22, 3] is a placeholder (see the module docstring); its
    `partner_joints` is set when there is a partner (for display; the test-time
    second-subject swap of the pipeline does not apply to scene files: drop it
    before `Generator.prepare`, as experiments/sample.py does).
  Raises:
    ValueError naming the file and the field; FileNotFoundError for a missing
    scene file; ImportError naming pyyaml for YAML without it.
  """
  path = os.fspath(path)
  data = _read_mapping(path)
  ctx = _Ctx(path)
  unknown = set(data) - set(TOP_LEVEL)
  if unknown:
    raise ctx.error(", ".join(sorted(unknown)), f"unknown field(s); expected some of {TOP_LEVEL}")
  if int(num_frames) < 1:
    raise ValueError(f"num_frames: expected >= 1, got {num_frames}")
  text = data.get("text")
  if not isinstance(text, str) or not text.strip():
    raise ctx.error("text", f"required: a non-empty caption string, got {text!r}")
  if "start" not in data:
    raise ctx.error("start", "required: the subject's first-frame pelvis [x, y, z] in world metres "
                    "(it fixes the grid origin)")
  start = _vector(ctx, "start", data["start"])
  facing = _number(ctx, "facing", data.get("facing", 0.0))
  fps = _positive(ctx, "fps", data.get("fps", FPS))  # the tracks' frame rate; each track may set its own
  T = _count(ctx, "frames", data.get("frames", int(num_frames)))
  if T < int(num_frames):
    raise ctx.error("frames", f"expected >= num_frames = {num_frames} (the model's window), got {T}")
  seed = data.get("seed", 0)
  if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
    raise ctx.error("seed", f"expected an integer >= 0 (point sampling), got {seed!r}")
  rng = np.random.default_rng(seed)
  name = data.get("name", os.path.splitext(os.path.basename(path))[0])
  if not isinstance(name, str) or not name:
    raise ctx.error("name", f"expected a non-empty string, got {name!r}")

  objects = _objects(ctx, data["objects"], T, rng, fps) if data.get("objects") is not None else []
  partner = _partner(ctx, data["partner"], T, seed, fps) if data.get("partner") is not None else None
  scene = _scene(ctx, data["scene"], rng) if data.get("scene") is not None else None
  goal = _vector(ctx, "goal", data["goal"]).astype(np.float32) if data.get("goal") is not None else None

  present = [t for t, ok in (("hoi", objects), ("hhi", partner is not None), ("hsi", scene is not None or
                                                                               goal is not None)) if ok]
  task = data.get("task")
  if task is None:
    if not present:
      raise ctx.error("task", "cannot infer the task: give objects, partner or scene (or set task)")
    task = present[0] if len(present) == 1 else "compound"
  elif task not in TASKS:
    raise ctx.error("task", f"expected one of {TASKS}, got {task!r}")

  sample = Sample(
      joints=placeholder_joints(start, facing, T), text=text.strip(), task=task, dataset=DATASET, name=name,
      humans=(partner[1],) if partner else (), objects=tuple(e for _, e in objects),
      scenes=(scene[1],) if scene else (), partner_joints=partner[0] if partner else None, goal=goal,
      body_source="surrogate" if partner else "")
  try:
    sample.validate()
  except ValueError as e:
    raise ValueError(f"scene file {path}: {e}") from e
  return LoadedScene(sample=sample, objects=tuple(p for p, _ in objects),
                     scene_meshes=tuple(scene[0]) if scene else (), path=path)


def load_scene(path: str, *, num_frames: int) -> Sample:
  """A scene file as a `Sample` (see `read_scene`; the meshes are dropped)."""
  return read_scene(path, num_frames=num_frames).sample
