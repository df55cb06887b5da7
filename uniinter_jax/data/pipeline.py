"""From a whole-sequence `Sample` to fixed-shape model inputs.

Host side (`prepare`, numpy, per sample): choose the subject (two-person data),
rotate everything about the vertical axis (training augmentation), crop T
frames, move to the grid frame (minus the subject's first-frame pelvis) and
pad each UIV channel's points to a fixed count with masks. Device side
(`model_inputs`, pure JAX, jit/vmap-able): build the UIV and the validity mask
from those padded points; the heatmap targets are made inside the training
step with `heatmap.gaussian_heatmap` (389 MB per sample at paper size: never
worth shipping from the host).

Protocol details follow the official loaders: crop start 0 for
manip/behave/trumans and the centre crop `L // 2 - T // 2` for ntu/chi3d
(random crops are an option for training); yaw theta ~ U[0, 2 pi) with
R = [[c, 0, s], [0, 1, 0], [-s, 0, c]]; for two-person data the subject is
chosen at random in training and the second person at test.

A deviation, off by default (`PipelineConfig.mirror_prob`, docs/deviations.md): training
may also reflect a sample left-right (x -> -x after the yaw, every entity with it), relabel
the subject's joints (`skeleton.MIRROR`), swap the hand-contact labels and the words "left" /
"right" in the text, as HumanML3D's mirrored copies do.

A second deviation, off by default (`PipelineConfig.canonical_heading`, docs/deviations.md):
rotate every sample, in training and at test, so that the subject faces +z in the window's
first frame (`first_frame_heading`, from the hips and shoulders, as HumanML3D canonicalises its
motions), instead of the official random yaw. The grid's x axis is then the subject's left-right
axis, so the mirror above is a permutation of the grid's voxel columns (x -> -x about the
origin column) and "left of the subject" is one direction of the grid for every sample. The
rotation is stored in "yaw" like the official one, so `Generator.to_world` undoes it.
"""
from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np

from uniinter_jax import heatmap, skeleton, uiv
from uniinter_jax.data.official import CENTRE_CROP_CLASSES
from uniinter_jax.data.sample import TASKS, Entity, Sample
from uniinter_jax.grid import Grid
TASK_IDS = {t: i for i, t in enumerate(TASKS)}


def official_start_frame(dataset: str, sequence_length: int, num_frames: int = 40) -> int:
  """The official crop start for any dataset name (synthetic included): the centre
  crop for ntu/chi3d (`official.CENTRE_CROP_CLASSES`), 0 for every other one."""
  if dataset in CENTRE_CROP_CLASSES:
    return int(sequence_length) // 2 - int(num_frames) // 2
  return 0


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
  """Host-side preparation settings.

  num_frames: T, frames per training window (paper: 40).
  random_crop: training crops start uniformly in [0, L - T] (else the official start).
  yaw_augment: training rotates every entity by a random yaw (official: on).
  swap_prob: training probability that the second person is the subject (official 0.5).
  test_second_subject: at test the second person is the subject (official: True).
  mirror_prob: training probability of a left-right reflection (`mirror_text`; official 0:
    none). At 0 no random number is drawn for it, so the other draws are the official ones.
  canonical_heading: rotate each sample (train and test) so that the subject faces +z in the
    window's first frame (`first_frame_heading`), in place of the random training yaw
    (`yaw_augment` is then unused and draws nothing). Official: False.
  max_*_points: padded point counts per UIV channel (per frame for humans,
    objects and dynamic scenes, in all for the static scene). A sample with
    more points raises an error naming the field: nothing is dropped silently.
  """
  num_frames: int = 40
  random_crop: bool = False
  yaw_augment: bool = True
  swap_prob: float = 0.5
  test_second_subject: bool = True
  mirror_prob: float = 0.0
  canonical_heading: bool = False
  max_human_points: int = 10475
  max_object_points: int = 8192
  max_scene_points: int = 65536
  max_dynamic_scene_points: int = 0

  def __post_init__(self):
    if self.num_frames < 2:
      raise ValueError(f"num_frames: expected >= 2, got {self.num_frames}")
    if not 0.0 <= self.swap_prob <= 1.0:
      raise ValueError(f"swap_prob: expected in [0, 1], got {self.swap_prob}")
    if not 0.0 <= self.mirror_prob <= 1.0:
      raise ValueError(f"mirror_prob: expected in [0, 1], got {self.mirror_prob}")
    for f in ("max_human_points", "max_object_points", "max_scene_points", "max_dynamic_scene_points"):
      if getattr(self, f) < 0:
        raise ValueError(f"{f}: expected >= 0, got {getattr(self, f)}")


def first_frame_heading(joints) -> float:
  """The yaw (radians, `yaw_matrix`'s convention: yaw_matrix(h) maps +z to the facing
  direction) that a body faces, from one frame's joints f[22, 3]: the floor normal of
  the left-to-right axis averaged over the hips and the shoulders (HumanML3D's rule); with the
  subject's left at +x when it faces +z."""
  j = np.asarray(joints, np.float64)
  if j.shape != (skeleton.NUM_JOINTS, 3):
    raise ValueError(f"joints: expected shape ({skeleton.NUM_JOINTS}, 3) (one frame), got {j.shape}")
  across = skeleton.left_right_axis(j)
  lx, lz = float(across[0]), float(across[2])
  if not np.isfinite(lx + lz) or np.hypot(lx, lz) < 1e-6:
    raise ValueError(f"joints: the hips and shoulders give no left-right direction on the floor "
                     f"(horizontal extent {np.hypot(lx, lz):.2e} m)")
  # left = (cos h, 0, -sin h) for forward (sin h, 0, cos h)
  return float(np.arctan2(-lz, lx))


def yaw_matrix(theta: float) -> np.ndarray:
  """Rotation about +y by theta (radians), the official augmentation's matrix."""
  c, s = np.cos(theta), np.sin(theta)
  return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], np.float64)


_LEFT_RIGHT = re.compile(r"\b(left|right)\b", re.IGNORECASE)


def mirror_text(text: str) -> str:
  """The caption of a left-right mirrored motion: every whole word "left" <-> "right" (case
  kept for a capitalised or upper-case word); "leftover" or "righteous" stay."""
  def swap(m):
    w = m.group(0)
    new = "right" if w.lower() == "left" else "left"
    return new.upper() if w.isupper() else new.capitalize() if w[0].isupper() else new
  return _LEFT_RIGHT.sub(swap, text)


def _pad(name: str, field: str, entities, limit: int, T: int, static: bool, where: str):
  """Concatenates entities' points (and masks) along N and pads to `limit`."""
  shape = (limit, 3) if static else (T, limit, 3)
  pts = np.zeros(shape, np.float32)
  mask = np.zeros(shape[:-1], bool)
  n = 0
  for e in entities:
    p = np.asarray(e.points, np.float32)
    m = np.ones(p.shape[:-1], bool) if e.mask is None else np.asarray(e.mask, bool)
    k = p.shape[-2]
    if n + k > limit:
      total = sum(np.shape(x.points)[-2] for x in entities)
      raise ValueError(f"{where}: {name} has {total} points per {'scene' if static else 'frame'}, more than "
                       f"PipelineConfig.{field} = {limit}; raise it")
    pts[..., n:n + k, :] = p
    mask[..., n:n + k] = m
    n += k
  return pts, mask


def window_starts(sequence_length: int, num_frames: int) -> list[int]:
  """Start frames of the evaluation windows that tile a sequence: stride num_frames from 0,
  plus one window ending on the last frame when the stride leaves a remainder (OMOMO
  evaluates long test sequences window by window in the same way)."""
  L, T = int(sequence_length), int(num_frames)
  if T < 1 or L < T:
    raise ValueError(f"sequence_length: expected >= num_frames = {T}, got {L}")
  starts = list(range(0, L - T + 1, T))
  if starts[-1] + T < L:
    starts.append(L - T)
  return starts


def prepare(sample: Sample, config: PipelineConfig, rng: np.random.Generator | None, *, train: bool,
            start: int | None = None) -> dict:
  """One sample -> fixed-shape numpy arrays in the grid frame.

  Args:
    sample: a whole sequence (world metres).
    config: the preparation settings.
    rng: randomness for the training augmentations (required when train).
    train: apply the training augmentations (subject swap, yaw, mirror when
      `config.mirror_prob` > 0, random crop).
    start: test mode only: crop from this frame instead of the official start frame
      (e.g. the evaluation windows of `window_starts`).
  Returns:
    dict of numpy arrays: joints f32[T, 22, 3]; human_points f32[T, Nh, 3] and
    human_mask bool[T, Nh]; object_points / object_mask likewise; scene_points
    f32[Ns, 3] / scene_mask bool[Ns] (static); dyn_scene_points f32[T, Nd, 3] /
    dyn_scene_mask; goal f32[3] and has_goal bool; contact bool[T, 2] and
    has_contact bool; task int32; origin f32[3] (world position of the grid
    origin, after the yaw and any mirror); yaw f32 (radians applied before the crop);
    start int32 (crop start). Plus "text", "dataset", "name" and "body_source"
    (`Sample.body_source`) strings.
  """
  where = f"sample {sample.dataset}/{sample.name}"
  if train and rng is None:
    raise ValueError("rng: required when train=True")
  T = config.num_frames
  L = sample.num_frames
  if L < T:
    raise ValueError(f"{where}: has {L} frames, fewer than num_frames = {T}")
  joints = np.asarray(sample.joints, np.float64)
  humans = list(sample.humans)
  if sample.partner_joints is not None:
    swap = (rng.uniform() < config.swap_prob) if train else config.test_second_subject
    if swap:
      if sample.subject_body is None or not humans:
        raise ValueError(f"{where}: a subject swap needs subject_body and humans[0] (the partner's body)")
      joints = np.asarray(sample.partner_joints, np.float64)
      humans = [Entity(np.asarray(sample.subject_body), None, "partner")] + humans[1:]
  canonical = config.canonical_heading
  theta = float(rng.uniform(0.0, 2.0 * np.pi)) if (train and config.yaw_augment and not canonical) else 0.0
  mirrored = bool(train and config.mirror_prob > 0 and rng.uniform() < config.mirror_prob)
  if start is not None:
    if train:
      raise ValueError("start: only for test-mode preparation (train=False)")
    start = int(start)
    if not 0 <= start <= L - T:
      raise ValueError(f"{where}: start: expected a frame in [0, {L - T}] for {T} frames of {L}, got {start}")
  elif train and config.random_crop:
    last = L - T if sample.max_start is None else min(L - T, int(sample.max_start))
    start = int(rng.integers(0, last + 1))
  else:
    start = official_start_frame(sample.dataset, L, T)
    if sample.max_start is not None:
      start = min(start, int(sample.max_start))
    if not 0 <= start <= L - T:
      raise ValueError(f"{where}: official start frame {start} does not fit {T} frames in {L}")
  sl = slice(start, start + T)
  if canonical:  # the first frame of the window faces +z
    theta = -first_frame_heading(joints[start])
  R = yaw_matrix(theta)
  if mirrored:
    R = np.diag([-1.0, 1.0, 1.0]) @ R  # the yaw, then x -> -x
  rot = (lambda p: np.asarray(p, np.float64) @ R.T) if (theta or mirrored) else (lambda p: np.asarray(p, np.float64))
  joints = rot(joints)[sl]
  if mirrored:
    joints = joints[:, skeleton.MIRROR]  # the reflected left wrist is the new right wrist
  origin = joints[0, 0].copy()

  def frame(e: Entity) -> Entity:
    p = rot(e.points)
    if p.ndim == 3:
      p = p[sl]
      m = None if e.mask is None else np.asarray(e.mask)[sl]
    else:
      m = e.mask
    return Entity((p - origin).astype(np.float32), m, e.name)

  humans = [frame(e) for e in humans]
  objects = [frame(e) for e in sample.objects]
  scenes = [frame(e) for e in sample.scenes]
  out = {"joints": (joints - origin).astype(np.float32)}
  out["human_points"], out["human_mask"] = _pad("humans", "max_human_points", humans, config.max_human_points,
                                                T, False, where)
  out["object_points"], out["object_mask"] = _pad("objects", "max_object_points", objects,
                                                  config.max_object_points, T, False, where)
  out["scene_points"], out["scene_mask"] = _pad("static scenes", "max_scene_points",
                                                [e for e in scenes if e.static], config.max_scene_points, T, True,
                                                where)
  out["dyn_scene_points"], out["dyn_scene_mask"] = _pad(
      "dynamic scenes", "max_dynamic_scene_points", [e for e in scenes if not e.static],
      config.max_dynamic_scene_points, T, False, where)
  has_goal = sample.goal is not None
  out["goal"] = ((rot(sample.goal) - origin) if has_goal else np.zeros(3)).astype(np.float32)
  out["has_goal"] = np.bool_(has_goal)
  has_contact = sample.contact is not None
  out["contact"] = np.asarray(sample.contact, bool)[sl] if has_contact else np.zeros((T, 2), bool)
  if mirrored:
    out["contact"] = out["contact"][:, ::-1].copy()  # (left, right) hands relabelled with the joints
  out["has_contact"] = np.bool_(has_contact)
  out["task"] = np.int32(TASK_IDS[sample.task])
  out["origin"] = origin.astype(np.float32)
  out["yaw"] = np.float32(theta)
  out["start"] = np.int32(start)
  out["text"], out["dataset"], out["name"] = (mirror_text(sample.text) if mirrored else sample.text), \
      sample.dataset, sample.name
  out["body_source"] = sample.body_source
  return out


ARRAY_KEYS = ("joints", "human_points", "human_mask", "object_points", "object_mask", "scene_points", "scene_mask",
              "dyn_scene_points", "dyn_scene_mask", "goal", "has_goal", "contact", "has_contact", "task", "origin",
              "yaw", "start")


def collate(items: list[dict]) -> dict:
  """Stacks prepared samples: arrays gain a leading batch axis, strings become lists."""
  if not items:
    raise ValueError("items: expected at least one prepared sample")
  out = {k: np.stack([it[k] for it in items]) for k in ARRAY_KEYS}
  for k in ("text", "dataset", "name", "body_source"):
    out[k] = [it[k] for it in items]
  return out


def sample_uiv(grid: Grid, item: dict, *, exclusive: bool = True) -> jax.Array:
  """UIV f32[T, X, Y, Z, 3] of one prepared sample (pure; vmap for a batch)."""
  scenes = [item["scene_points"]]
  masks = [item["scene_mask"]]
  if item["dyn_scene_points"].shape[-2] > 0:
    scenes.append(item["dyn_scene_points"])
    masks.append(item["dyn_scene_mask"])
  return uiv.build_uiv(grid, human=item["human_points"], object=item["object_points"], scene=scenes,
                       human_mask=item["human_mask"], object_mask=item["object_mask"], scene_mask=masks,
                       exclusive=exclusive)


def model_inputs(grid: Grid, batch: dict, *, exclusive: bool = True) -> dict:
  """Device side of the pipeline for a collated batch (pure, jit-able).

  Returns:
    {"uiv": f32[B, T, X, Y, Z, 3], "joints": f32[B, T, 22, 3],
     "mask": bool[B, T, 22] (targets inside the grid, `heatmap.valid_mask`)}.
  """
  arrays = {k: batch[k] for k in ("human_points", "human_mask", "object_points", "object_mask", "scene_points",
                                  "scene_mask", "dyn_scene_points", "dyn_scene_mask")}
  volume = jax.vmap(lambda it: sample_uiv(grid, it, exclusive=exclusive))(arrays)
  joints = jnp.asarray(batch["joints"])
  return {"uiv": volume, "joints": joints, "mask": heatmap.valid_mask(joints, grid)}
