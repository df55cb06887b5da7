"""Motion files from other datasets -> SMPL-22 joints in this implementation's frame (world metres, y up, 30 fps).

- HumanML3D `new_joints/<id>.npy`: f32[T, 22, 3], 20 fps, y up, metres, SMPL-22 order
  (`read_humanml3d`).
- AMASS-style `.npz` (`poses` f[T, 3 K] axis-angle, root first; `trans` f[T, 3];
  `betas` f[B]; `mocap_framerate` or `mocap_frame_rate`), posed with the user's SMPL /
  SMPL+H / SMPL-X model file through `uniinter_jax.body.smpl` (`read_amass`). AMASS is z up;
  the joints are turned into y up by the rotation (x, y, z) -> (x, z, -y) (a quarter turn
  about x, so handedness and left / right are kept).

`read_motion(path, ...)` picks the reader from the file and resamples to `fps` (default
the model's 30) with `resample.resample_positions` (linear: joints are positions).
`MotionDataset` serves a folder of such files in the HumanML3D layout (`list_motion_files`)
as training or test samples (`config.data.source = "motion"`).
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np

from uniinter_jax import skeleton as sk
from uniinter_jax.data import resample
from uniinter_jax.data.sample import FPS

HUMANML3D_FPS = 20.0
FORMATS = ("joints", "humanml3d", "amass")
# AMASS (z up) -> ours (y up): (x, y, z) -> (x, z, -y), a quarter turn about x taking +z to +y.
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _check_joints(path: str, j: np.ndarray, what: str) -> np.ndarray:
  if j.ndim != 3 or j.shape[1:] != (sk.NUM_JOINTS, 3):
    raise ValueError(f"path: {path}: expected {what} f32[T, 22, 3] (SMPL-22 joints, metres), got shape {j.shape}")
  if j.shape[0] < 1 or not np.all(np.isfinite(j)):
    raise ValueError(f"path: {path}: expected at least one frame of finite joints, got shape {j.shape}")
  return j


def read_humanml3d(path: str | os.PathLike) -> tuple[np.ndarray, float]:
  """A HumanML3D `new_joints` file: (joints f64[T, 22, 3] metres y up, 20.0 fps)."""
  path = os.fspath(path)
  if not os.path.isfile(path):
    raise FileNotFoundError(f"path: no such HumanML3D joints file {path!r}")
  if not path.endswith(".npy"):
    raise ValueError(f"path: expected a HumanML3D new_joints .npy f32[T, 22, 3], got {path!r}")
  j = np.asarray(np.load(path), np.float64)
  return _check_joints(path, j, "HumanML3D new_joints"), HUMANML3D_FPS


def _amass_fps(path: str, z) -> float:
  for key in ("mocap_framerate", "mocap_frame_rate"):
    if key in z.files:
      v = float(np.asarray(z[key]).reshape(-1)[0])
      if np.isfinite(v) and v > 0:
        return v
      raise ValueError(f"path: {path}: key {key!r}: expected a frame rate > 0, got {v}")
  raise ValueError(f"path: {path}: expected key 'mocap_framerate' (or 'mocap_frame_rate'), got {sorted(z.files)}; "
                   f"give fps= instead")


def read_amass(path: str | os.PathLike, body_model, *, fps: float | None = None,
               up: str = "z") -> tuple[np.ndarray, float]:
  """An AMASS-style .npz posed with a body model: (joints f64[T, 22, 3] metres y up, fps).

  Args:
    path: .npz with `poses` f[T, 3 K] (K >= 22 joints' axis-angle, root orientation first),
      `trans` f[T, 3], optional `betas` f[B] and `mocap_framerate` / `mocap_frame_rate`.
    body_model: the user's SMPL / SMPL+H / SMPL-X model file (or a loaded
      `uniinter_jax.body.smpl.BodyModel`); only its first 22 joints are used, so hand and
      face poses do not matter.
    fps: the file's frame rate when it does not store one (or to override it).
    up: the file's up axis, "z" (AMASS; turned into y up) or "y" (kept).
  """
  from uniinter_jax.body import smpl
  path = os.fspath(path)
  if up not in ("y", "z"):
    raise ValueError(f"up: expected 'y' or 'z', got {up!r}")
  if not os.path.isfile(path):
    raise FileNotFoundError(f"path: no such AMASS-style .npz {path!r}")
  with np.load(path, allow_pickle=False) as z:
    for key in ("poses", "trans"):
      if key not in z.files:
        raise ValueError(f"path: {path}: expected keys 'poses', 'trans' (and 'betas', 'mocap_framerate'), "
                         f"got {sorted(z.files)}")
    poses = np.asarray(z["poses"], np.float64)
    trans = np.asarray(z["trans"], np.float64)
    betas = np.asarray(z["betas"], np.float64).reshape(-1) if "betas" in z.files else np.zeros(0)
    rate = float(fps) if fps is not None else _amass_fps(path, z)
  if poses.ndim != 2 or poses.shape[1] % 3 or poses.shape[1] < 3 * sk.NUM_JOINTS:
    raise ValueError(f"path: {path}: key 'poses': expected f[T, 3 K] axis-angle with K >= 22 joints, "
                     f"got shape {poses.shape}")
  T = poses.shape[0]
  if trans.shape != (T, 3):
    raise ValueError(f"path: {path}: key 'trans': expected shape ({T}, 3) like 'poses', got {trans.shape}")
  if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(trans)) and np.all(np.isfinite(betas))):
    raise ValueError(f"path: {path}: expected finite poses, trans and betas")
  if not np.isfinite(rate) or rate <= 0:
    raise ValueError(f"fps: expected a frame rate > 0, got {fps!r}")
  model = body_model if isinstance(body_model, smpl.BodyModel) else smpl.load_model(body_model)
  if model.num_joints < sk.NUM_JOINTS:
    raise ValueError(f"body_model: expected a model with >= 22 joints, got {model.num_joints}")
  nb = min(len(betas), model.num_betas)
  pose = poses.reshape(T, -1, 3)[:, :sk.NUM_JOINTS].astype(np.float32)
  import jax
  import jax.numpy as jnp
  fj = jax.jit(jax.vmap(lambda p, t: smpl.forward_joints(model, jnp.asarray(betas[:nb], jnp.float32), p, t)))
  joints = np.asarray(fj(jnp.asarray(pose), jnp.asarray(trans, jnp.float32)), np.float64)[:, :sk.NUM_JOINTS]
  if up == "z":
    joints = joints @ Z_UP_TO_Y_UP.T
  return joints, rate


def read_motion(path: str | os.PathLike, *, format: str | None = None, fps: float | None = None,
                body_model=None, up: str | None = None, num_frames: int | None = None,
                target_fps: float = FPS) -> np.ndarray:
  """Any supported motion file -> joints f64[F, 22, 3] (metres, y up) at `target_fps`.

  Args:
    path: .npy (HumanML3D new_joints, or joints in this implementation's frame f32[T, 22, 3]) or .npz (key `joints`, or
      AMASS-style `poses` / `trans`).
    format: joints | humanml3d | amass; default from the file: an .npz with `poses` is AMASS,
      an .npz with `joints` or an .npy is joints (at `fps`, default 30).
    fps: the file's frame rate (default: 20 for humanml3d, the file's for AMASS, 30 otherwise).
    body_model: the body-model file for AMASS.
    up: AMASS's up axis (default z).
    num_frames: output frames (default: all the file covers at target_fps).
  """
  path = os.fspath(path)
  if format is not None and format not in FORMATS:
    raise ValueError(f"format: expected one of {FORMATS}, got {format!r}")
  if not os.path.isfile(path):
    raise FileNotFoundError(f"path: no such motion file {path!r}")
  if format is None:
    if path.endswith(".npz"):
      with np.load(path) as z:
        format = "amass" if "poses" in z.files else "joints"
    elif path.endswith(".npy"):
      format = "joints"
    else:
      raise ValueError(f"path: expected a .npy (joints f32[T, 22, 3]) or .npz (joints, or AMASS poses / trans), "
                       f"got {path!r}")
  if format == "amass":
    if body_model is None:
      raise ValueError(f"body_model: required to pose the AMASS-style file {path}: the SMPL / SMPL+H / SMPL-X "
                       f"model file (.npz or .pkl)")
    joints, src = read_amass(path, body_model, fps=fps, up=up or "z")
  elif format == "humanml3d":
    joints, src = read_humanml3d(path)
    src = float(fps) if fps is not None else src
  else:
    if path.endswith(".npz"):
      with np.load(path) as z:
        if "joints" not in z.files:
          raise ValueError(f"path: {path}: expected key 'joints' (f32[T, 22, 3]), got {sorted(z.files)}")
        joints = np.asarray(z["joints"], np.float64)
    else:
      joints = np.asarray(np.load(path), np.float64)
    joints = _check_joints(path, joints, "joints")
    src = float(fps) if fps is not None else FPS
  if src == float(target_fps) and (num_frames is None or num_frames == joints.shape[0]):
    return joints
  return resample.resample_positions(joints, src, target_fps, num_frames, name=f"path: {path}")


@dataclasses.dataclass(frozen=True)
class MotionFile:
  """One motion file and its caption (`MotionDataset`)."""
  path: str
  text: str
  name: str = ""


MOTION_FORMATS = ("humanml3d", "amass")


def _first_caption(path: str) -> str:
  """HumanML3D texts/<id>.txt: one 'caption#tokens#start#end' per line; the first caption."""
  with open(path) as f:
    for line in f:
      caption = line.split("#", 1)[0].strip()
      if caption:
        return caption
  raise ValueError(f"path: {path}: expected at least one caption line ('caption#tokens#start#end')")


def list_motion_files(root: str | os.PathLike, split: str, format: str = "humanml3d") -> list[MotionFile]:
  """The files of one split of a motion-capture corpus in the HumanML3D layout.

  Layout (HumanML3D's own; AMASS-style files take the place of new_joints):
    <root>/<split>.txt             one motion id per line (train.txt, val.txt, test.txt)
    <root>/new_joints/<id>.npy     format humanml3d: f32[T, 22, 3], 20 fps, y up
    <root>/amass/<id>.npz          format amass: poses, trans, betas, mocap_framerate
    <root>/texts/<id>.txt          captions, 'caption#tokens#start#end' per line (the first is used)
  """
  if format not in MOTION_FORMATS:
    raise ValueError(f"format: expected one of {MOTION_FORMATS}, got {format!r}")
  root = os.fspath(root)
  split_file = os.path.join(root, f"{split}.txt")
  if not os.path.isfile(split_file):
    raise FileNotFoundError(f"data.root: no split file {split_file} (expected <root>/{split}.txt listing motion ids; "
                            f"the HumanML3D layout, docs/data.md)")
  with open(split_file) as f:
    ids = [line.strip() for line in f if line.strip()]
  sub, ext = ("new_joints", ".npy") if format == "humanml3d" else ("amass", ".npz")
  out = []
  for i in ids:
    path = os.path.join(root, sub, i + ext)
    text = os.path.join(root, "texts", i + ".txt")
    for p in (path, text):
      if not os.path.isfile(p):
        raise FileNotFoundError(f"data.root: {split_file} lists {i!r} but {p} is missing")
    out.append(MotionFile(path, _first_caption(text), i))
  if not out:
    raise ValueError(f"data.root: {split_file} lists no motion ids")
  return out


class MotionDataset:
  """Motion files as training / test samples: `len`, `[i] -> Sample`, `dataset`, `task`.

  Each file is one subject's motion (read by `read_motion` and resampled to 30 fps) with its
  caption and no other entity: an empty UIV, text-to-motion. `task` labels it for the
  task mixing (default "hsi": a person in an empty scene).
  """

  def __init__(self, files, *, format: str = "humanml3d", body_model=None, task: str = "hsi",
               dataset: str = "motion", min_frames: int = 1):
    from uniinter_jax.data.sample import TASKS
    if format not in MOTION_FORMATS:
      raise ValueError(f"format: expected one of {MOTION_FORMATS}, got {format!r}")
    if task not in TASKS:
      raise ValueError(f"task: expected one of {TASKS}, got {task!r}")
    if format == "amass" and body_model is None:
      raise ValueError("body_model: required for AMASS-style files: the SMPL / SMPL+H / SMPL-X model file")
    self.files = list(files)
    self.format, self.task, self.dataset, self.min_frames = format, task, dataset, int(min_frames)
    if format == "amass" and not hasattr(body_model, "num_joints"):
      from uniinter_jax.body import smpl
      body_model = smpl.load_model(body_model)
    self.body_model = body_model

  def __len__(self) -> int:
    return len(self.files)

  def __getitem__(self, i: int):
    from uniinter_jax.data.sample import Sample
    f = self.files[int(i)]
    joints = read_motion(f.path, format=self.format, body_model=self.body_model)
    if joints.shape[0] < self.min_frames:
      raise ValueError(f"path: {f.path}: {joints.shape[0]} frames at 30 fps, expected at least {self.min_frames} "
                       f"(the model's window)")
    return Sample(joints=joints.astype(np.float32), text=f.text, task=self.task, dataset=self.dataset,
                  name=f.name or os.path.splitext(os.path.basename(f.path))[0]).validate()
