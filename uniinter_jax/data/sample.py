"""One sample schema for every data source (synthetic and the official layouts).

A `Sample` holds one whole sequence in world coordinates (metres, y up,
30 fps), before any cropping, augmentation or grid framing; the pipeline
(`uniinter_jax.data.pipeline`) turns it into model inputs with the core
library. Entities are kept per instance so that compound interactions (two
objects, a partner and a scene) need no special case.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from uniinter_jax import skeleton

TASKS = ("hoi", "hhi", "hsi", "compound")
FPS = 30
BODY_SOURCES = ("", "smplx", "surrogate")


@dataclasses.dataclass(frozen=True)
class Entity:
  """One interacting entity as a (possibly padded) point set.

  points: f32[T, N, 3] per frame, or f32[N, 3] static (scenes only), metres, world frame.
  mask: optional bool[T, N] / bool[N]; False marks padding.
  name: a label such as "partner", "largebox" or "scene".
  """
  points: np.ndarray
  mask: np.ndarray | None = None
  name: str = ""

  @property
  def static(self) -> bool:
    return self.points.ndim == 2


@dataclasses.dataclass(frozen=True)
class Sample:
  """A whole interaction sequence.

  joints: f32[T, 22, 3] the subject's SMPL joints, metres, y up, 30 fps.
  text: the caption.
  task: "hoi" | "hhi" | "hsi" | "compound".
  dataset, name: where it came from (e.g. "manip", "sub3_largebox_003").
  humans: other humans' body points per frame (channel 0 of the UIV).
  objects: objects' points per frame (channel 1).
  scenes: static f32[N, 3] or per-frame scene points (channel 2).
  partner_joints: f32[T, 22, 3] the partner's joints for two-person data (HHI),
    so the pipeline can swap which person is the subject; None otherwise.
  subject_body: f32[T, N, 3] the subject's own body points when the partner's
    are in `humans[0]` (needed for the swap); None otherwise.
  goal: f32[3] the HSI goal position (world metres) where there is one.
  contact: bool[T, 2] ground-truth (left, right) hand contact per frame where
    it can be derived, else None.
  body_source: where other humans' body points come from: "smplx" (real
    SMPL-X vertices, the official two-person data), "surrogate" (capsule
    points around the joints, `uniinter_jax.body.surrogate_points`), or ""
    when the sample has no other human.
  max_start: the last frame a crop may start at (None: any). The multimodal probes
    (`data.synthetic.PROBES`) set 0: their modes share a condition only from frame 0.
  """
  joints: np.ndarray
  text: str
  task: str
  dataset: str
  name: str
  humans: tuple[Entity, ...] = ()
  objects: tuple[Entity, ...] = ()
  scenes: tuple[Entity, ...] = ()
  partner_joints: np.ndarray | None = None
  subject_body: np.ndarray | None = None
  goal: np.ndarray | None = None
  contact: np.ndarray | None = None
  body_source: str = ""
  max_start: int | None = None

  @property
  def num_frames(self) -> int:
    return int(self.joints.shape[0])

  def validate(self) -> "Sample":
    """Checks shapes and values; returns self. Raises ValueError naming the field."""
    where = f"sample {self.dataset}/{self.name}"
    j = np.asarray(self.joints)
    if j.ndim != 3 or j.shape[1:] != (skeleton.NUM_JOINTS, 3):
      raise ValueError(f"{where}: joints: expected shape (T, 22, 3), got {j.shape}")
    if not np.all(np.isfinite(j)):
      raise ValueError(f"{where}: joints: expected finite values, got NaN/inf")
    if self.task not in TASKS:
      raise ValueError(f"{where}: task: expected one of {TASKS}, got {self.task!r}")
    T = j.shape[0]
    for field in ("humans", "objects", "scenes"):
      for i, e in enumerate(getattr(self, field)):
        p = np.asarray(e.points)
        ok_static = field == "scenes" and p.ndim == 2
        if not (p.shape[-1:] == (3,) and (ok_static or (p.ndim == 3 and p.shape[0] == T))):
          want = "(T, N, 3) or (N, 3)" if field == "scenes" else "(T, N, 3)"
          raise ValueError(f"{where}: {field}[{i}].points: expected {want} with T = {T}, got {p.shape}")
        if e.mask is not None and np.shape(e.mask) != p.shape[:-1]:
          raise ValueError(f"{where}: {field}[{i}].mask: expected shape {p.shape[:-1]}, got {np.shape(e.mask)}")
    for field, shape in (("partner_joints", (T, 22, 3)), ("goal", (3,)), ("contact", (T, 2))):
      v = getattr(self, field)
      if v is not None and np.shape(v) != shape:
        raise ValueError(f"{where}: {field}: expected shape {shape}, got {np.shape(v)}")
    if self.max_start is not None and not (isinstance(self.max_start, (int, np.integer)) and self.max_start >= 0):
      raise ValueError(f"{where}: max_start: expected None or an int >= 0, got {self.max_start!r}")
    if self.body_source not in BODY_SOURCES:
      raise ValueError(f"{where}: body_source: expected one of {BODY_SOURCES}, got {self.body_source!r}")
    if self.humans and not self.body_source:
      raise ValueError(f"{where}: body_source: samples with other humans must say where their body points come from")
    if self.subject_body is not None:
      s = np.shape(self.subject_body)
      if len(s) != 3 or s[0] != T or s[2] != 3:
        raise ValueError(f"{where}: subject_body: expected shape ({T}, N, 3), got {s}")
    return self
