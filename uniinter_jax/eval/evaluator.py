"""The motion evaluator: a small motion-recognition network for FID / Diversity /
MultiModality (the ACTOR / ReGenNet protocol, `uniinter_jax.eval.metrics`).

The peers score generated motion on the features of a recognition network
trained on their real data (T2M's, ReGenNet's). No such network exists for
the synthetic benchmark, so this module trains one on the synthetic benchmark
(`uniinter_jax.data.synthetic`): a 1-D temporal conv encoder over
canonicalised joint features, with a 64-d embedding (the FID / diversity
features) and a linear head over action classes derived from the captions
(`action_label`). Numbers from it are comparable with each other, not with the
published ones.

Inputs are joints f32[N, T, 22, 3] in metres, y up, SMPL-22 order, in any
frame that differs from the pipeline's grid frame by a yaw and a translation:
`motion_features` removes both.

Public API:
- `action_label(text)`: caption -> action class name.
- `motion_features(joints)`: f32[N, T, 22, 3] -> f32[N, T, NUM_FEATURES].
- `MotionEncoder`: the Flax module (features -> (embedding, logits)).
- `EvaluatorConfig`, `train_evaluator(config)`, `Evaluator` (`embed`,
  `classify`, `save`), `load_evaluator(path)`,
  `get_or_train_evaluator(cache_dir, num_frames)`.
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import time
import uuid
from typing import Callable, ClassVar

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from uniinter_jax import skeleton as sk

VERSION = 6  # bump when features, architecture, labels or training data change meaning

METADATA_FILE = "metadata.json"
PARAMS_DIR = "params"

# -- action classes -------------------------------------------------------------------------

# Every caption template of `uniinter_jax.data.synthetic`, nouns abstracted to
# `[a-z]+` (objects: box / largebox / stick / chair; furniture: table / chair /
# bed), with its action class. The classes differ in motion: carrying (arms
# held in front), carrying to a partner (shorter approach, longer carry),
# shaking hands (right arm forward at waist height), being beckoned (walking up
# to a waving partner and stopping), being pushed (stepping back or aside),
# waving (right arm raised over the head), walking past a person (a walk with a
# small sidestep), walking around furniture (a detour) and
# walking straight past furniture to a goal (a straight walk, then standing).
_NOUN = r"[a-z]+"
ACTION_TEMPLATES: tuple[tuple[str, str, str], ...] = (
    # (task, caption regex, class)
    ("hoi", rf"a person walks to the {_NOUN}, picks it up and carries it", "carry_object"),
    ("hoi", rf"a person steps along the {_NOUN} and touches it with one hand", "touch_object"),
    ("compound", rf"a person picks up the {_NOUN} and carries it past the {_NOUN} to another person",
     "carry_to_person"),
    ("hhi", r"two people walk up to each other and shake hands", "shake_hands"),
    ("hhi", r"a person beckons and the other walks over to them", "beckoned_walk_over"),
    ("hhi", r"a person approaches and the other waves at them", "wave"),
    ("hhi", r"a person pushes the other, who gets out of the way", "pushed_get_away"),
    ("hhi", r"two people walk past each other", "walk_past_person"),
    ("hsi", rf"a person walks around the {_NOUN} to a spot beyond it and stops", "walk_around_furniture"),
    ("hsi", rf"a person walks past the {_NOUN} to a spot on the floor and stops", "walk_past_furniture"),
)
CLASS_NAMES: tuple[str, ...] = tuple(c for _, _, c in ACTION_TEMPLATES)
_COMPILED = tuple((re.compile(p), c) for _, p, c in ACTION_TEMPLATES)


def action_label(text: str) -> str:
  """The action class of a synthetic-benchmark caption.

  The caption is lower-cased, stripped, its runs of whitespace collapsed to
  one space and one trailing "." dropped; it must then match one template of
  `ACTION_TEMPLATES` in full (object / furniture nouns are any single
  lower-case word). Deterministic.

  Args:
    text: the caption (`Sample.text`).
  Returns:
    one of `CLASS_NAMES`.
  Raises:
    ValueError: naming the caption when it matches no template.
  """
  if not isinstance(text, str):
    raise ValueError(f"text: expected a caption string, got {type(text).__name__}")
  t = " ".join(text.lower().split())
  if t.endswith("."):
    t = t[:-1]
  for pattern, name in _COMPILED:
    if pattern.fullmatch(t):
      return name
  raise ValueError(f"text: expected a caption of the synthetic benchmark's templates "
                   f"(see ACTION_TEMPLATES), got {text!r}")


# -- features -------------------------------------------------------------------------------

NUM_FEATURES = 21 * 3 + 3 + 22 * 3  # pelvis-relative joints, root trajectory, joint velocities


def motion_features(joints) -> np.ndarray:
  """Yaw- and translation-invariant per-frame features of joint motion.

  Canonicalisation, per sequence: everything is translated so the first
  frame's pelvis is the origin and rotated about y so the first frame's
  facing direction is +z. The facing direction is the horizontal part of
  cross(across, up), across = (left hip - right hip) + (left shoulder - right
  shoulder) (an SMPL rest body, left side at +x, faces +z); when that is
  degenerate (< 1e-8 m) no rotation is applied. Per frame t the features are:
  - the 21 non-pelvis joints relative to the pelvis at t (63 values);
  - the pelvis relative to the first frame's pelvis (3), the root trajectory;
  - the velocities of all 22 joints, x[t] - x[t - 1] in m/frame (66); frame 0
    repeats frame 1's.
  Computed in float64 with numpy; pure (the input is not modified).

  Args:
    joints: f[N, T, 22, 3] metres, y up, T >= 2.
  Returns:
    f32[N, T, NUM_FEATURES] (NUM_FEATURES = 132).
  """
  j = np.asarray(joints, np.float64)
  if j.ndim != 4 or j.shape[2] != sk.NUM_JOINTS or j.shape[3] != 3 or j.shape[1] < 2:
    raise ValueError(f"joints: expected shape (N, T >= 2, {sk.NUM_JOINTS}, 3), got {j.shape}")
  if not np.all(np.isfinite(j)):
    raise ValueError("joints: expected finite values")
  c = j - j[:, :1, sk.PELVIS:sk.PELVIS + 1]
  f0 = c[:, 0]
  across = sk.left_right_axis(f0)
  fwd = np.stack([-across[:, 2], across[:, 0]], -1)  # (x, z) of cross(across, +y)
  norm = np.linalg.norm(fwd, axis=-1)
  ok = norm > 1e-8
  s = np.where(ok, fwd[:, 0] / np.where(ok, norm, 1.0), 0.0)[:, None, None]
  co = np.where(ok, fwd[:, 1] / np.where(ok, norm, 1.0), 1.0)[:, None, None]
  x, y, z = c[..., 0], c[..., 1], c[..., 2]
  canon = np.stack([co * x - s * z, y, s * x + co * z], -1)  # R_y(-yaw): the facing goes to +z
  pelvis = canon[:, :, sk.PELVIS]
  local = canon[:, :, 1:] - pelvis[:, :, None]
  vel = canon[:, 1:] - canon[:, :-1]
  vel = np.concatenate([vel[:, :1], vel], 1)
  N, T = j.shape[:2]
  out = np.concatenate([local.reshape(N, T, (sk.NUM_JOINTS - 1) * 3), pelvis,
                        vel.reshape(N, T, sk.NUM_JOINTS * 3)], -1)
  return out.astype(np.float32)


# -- model ----------------------------------------------------------------------------------

class MotionEncoder(nn.Module):
  """Temporal conv encoder: normalised features -> (embedding, class logits).

  Dense(widths[0]) then, per width, a conv of `kernel_size` frames with
  LayerNorm and GELU (residual where the width is unchanged); mean and max
  pooling over time, concatenated; Dense(embed_dim) = the embedding (the
  FID / diversity features); a linear head on the embedding gives the logits.

  Call: x f32[N, T, F] -> (embedding f32[N, embed_dim], logits f32[N, num_classes]).
  """
  widths: tuple[int, ...] = (64, 128)
  kernel_size: int = 5
  embed_dim: int = 64
  num_classes: int = len(CLASS_NAMES)

  @nn.compact
  def __call__(self, x):
    h = nn.Dense(self.widths[0], name="input")(x)
    for i, w in enumerate(self.widths):
      y = nn.Conv(w, (self.kernel_size,), padding="SAME", name=f"conv{i}")(h)
      y = nn.gelu(nn.LayerNorm(name=f"norm{i}")(y))
      h = h + y if h.shape[-1] == w else y
    pooled = jnp.concatenate([h.mean(axis=1), h.max(axis=1)], -1)
    emb = nn.Dense(self.embed_dim, name="embed")(pooled)
    logits = nn.Dense(self.num_classes, name="head")(emb)
    return emb, logits


# -- config ---------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class EvaluatorConfig:
  """Settings of the motion evaluator and its training.

  num_frames: T, the window length the evaluator scores (16 tiny, 40 paper).
  widths / kernel_size / embed_dim: the `MotionEncoder`.
  class_names: the action classes, in logit order (default `CLASS_NAMES`).
  seed: parameter init and batch sampling.
  steps / batch_size / learning_rate / weight_decay: AdamW with cosine decay;
    batches draw a class uniformly, then a sequence of it, then a random
    crop of T frames.
  train_sequences_per_task / test_sequences_per_task: synthetic samples per
    task for the train and the test split (data seed `data_seed`).
  test_crops: windows per sequence, evenly spaced starts, for the accuracies.
  """
  VERSION: ClassVar[int] = VERSION
  num_frames: int = 16
  widths: tuple[int, ...] = (64, 128)
  kernel_size: int = 5
  embed_dim: int = 64
  class_names: tuple[str, ...] = CLASS_NAMES
  seed: int = 0
  steps: int = 1500
  batch_size: int = 64
  learning_rate: float = 2e-3
  weight_decay: float = 1e-4
  train_sequences_per_task: int = 128
  test_sequences_per_task: int = 16
  data_seed: int = 0
  test_crops: int = 5

  def __post_init__(self):
    object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))
    object.__setattr__(self, "class_names", tuple(str(c) for c in self.class_names))
    positive = ("num_frames", "kernel_size", "embed_dim", "batch_size", "train_sequences_per_task",
                "test_sequences_per_task", "test_crops")
    for name in positive:
      v = getattr(self, name)
      if not isinstance(v, (int, np.integer)) or v < 1:
        raise ValueError(f"{name}: expected a positive int, got {v!r}")
    if self.num_frames < 2:
      raise ValueError(f"num_frames: expected an int >= 2, got {self.num_frames!r}")
    if not self.widths or any(w < 1 for w in self.widths):
      raise ValueError(f"widths: expected a non-empty tuple of positive ints, got {self.widths!r}")
    if not self.class_names or len(set(self.class_names)) != len(self.class_names):
      raise ValueError(f"class_names: expected distinct names, got {self.class_names!r}")
    for name in ("seed", "steps", "data_seed"):
      v = getattr(self, name)
      if not isinstance(v, (int, np.integer)) or v < 0:
        raise ValueError(f"{name}: expected a non-negative int, got {v!r}")
    if not self.learning_rate > 0 or not self.weight_decay >= 0:
      raise ValueError(f"learning_rate / weight_decay: expected > 0 / >= 0, got "
                       f"{self.learning_rate!r} / {self.weight_decay!r}")

  def to_dict(self) -> dict:
    d = dataclasses.asdict(self)
    d["widths"], d["class_names"] = list(self.widths), list(self.class_names)
    return d

  @classmethod
  def from_dict(cls, d: dict) -> EvaluatorConfig:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
      raise ValueError(f"config: unknown EvaluatorConfig fields {unknown}")
    return cls(**d)

  def encoder(self) -> MotionEncoder:
    return MotionEncoder(self.widths, self.kernel_size, self.embed_dim, len(self.class_names))


# -- the evaluator --------------------------------------------------------------------------

class Evaluator:
  """A trained motion encoder: embeddings (FID / diversity features) and classes.

  Attributes: config (`EvaluatorConfig`), class_names, num_frames, embed_dim,
  params (the encoder's), feature_mean / feature_std f32[NUM_FEATURES] (the
  training features' statistics; inputs are normalised with them), report
  (the training report: accuracies, steps, wall time).
  """

  def __init__(self, config: EvaluatorConfig, params, feature_mean, feature_std, report: dict | None = None):
    self.config = config
    self.params = params
    self.feature_mean = np.asarray(feature_mean, np.float32)
    self.feature_std = np.asarray(feature_std, np.float32)
    if self.feature_mean.shape != (NUM_FEATURES,) or self.feature_std.shape != (NUM_FEATURES,):
      raise ValueError(f"feature_mean / feature_std: expected shape ({NUM_FEATURES},), got "
                       f"{self.feature_mean.shape} / {self.feature_std.shape}")
    self.report = dict(report or {})
    module = config.encoder()
    self._apply = jax.jit(lambda p, x: module.apply({"params": p}, x))

  @property
  def class_names(self) -> tuple[str, ...]:
    return self.config.class_names

  @property
  def num_frames(self) -> int:
    return self.config.num_frames

  @property
  def embed_dim(self) -> int:
    return self.config.embed_dim

  def _features(self, joints) -> np.ndarray:
    shape = np.shape(joints)
    if len(shape) != 4 or shape[2:] != (sk.NUM_JOINTS, 3):
      raise ValueError(f"joints: expected shape (N, T, {sk.NUM_JOINTS}, 3), got {shape}")
    if shape[1] != self.num_frames:
      raise ValueError(f"joints: expected T = {self.num_frames} frames (the evaluator's num_frames), "
                       f"got {shape[1]} (shape {shape})")
    return (motion_features(joints) - self.feature_mean) / self.feature_std

  def _run(self, joints, batch_size: int):
    if not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
      raise ValueError(f"batch_size: expected a positive int, got {batch_size!r}")
    x = self._features(joints)
    N = x.shape[0]
    embs, logits = [], []
    chunk = min(int(batch_size), 1 << max(0, int(N - 1).bit_length()))  # few distinct shapes
    for s in range(0, N, chunk):
      xb = x[s:s + chunk]
      n = xb.shape[0]
      if n < chunk:
        xb = np.concatenate([xb, np.zeros((chunk - n,) + xb.shape[1:], xb.dtype)], 0)
      e, lg = self._apply(self.params, jnp.asarray(xb))
      embs.append(np.asarray(e)[:n])
      logits.append(np.asarray(lg)[:n])
    if not embs:
      return (np.zeros((0, self.embed_dim), np.float32), np.zeros((0, len(self.class_names)), np.float32))
    return np.concatenate(embs, 0).astype(np.float32), np.concatenate(logits, 0).astype(np.float32)

  def embed(self, joints, batch_size: int = 256) -> np.ndarray:
    """Embeddings for FID / diversity / multimodality.

    Args:
      joints: f[N, T, 22, 3] metres, y up, T = `num_frames`.
      batch_size: windows per jit call (the last chunk is zero-padded).
    Returns:
      np f32[N, embed_dim].
    """
    return self._run(joints, batch_size)[0]

  def logits(self, joints, batch_size: int = 256) -> np.ndarray:
    """Class logits f32[N, len(class_names)] of joints f[N, T, 22, 3]."""
    return self._run(joints, batch_size)[1]

  def classify(self, joints, batch_size: int = 256) -> np.ndarray:
    """Predicted class indices int64[N] (into `class_names`) of joints f[N, T, 22, 3]."""
    return np.argmax(self.logits(joints, batch_size), axis=-1).astype(np.int64)

  def save(self, path: str) -> str:
    """Writes `path/params` (Orbax) and `path/metadata.json`; returns the absolute path.

    Written into a temporary sibling directory and renamed, so a reader never
    sees a partial evaluator. Raises ValueError if `path` exists.
    """
    import orbax.checkpoint as ocp
    path = os.path.abspath(path)
    if os.path.exists(path):
      raise ValueError(f"path: expected a path that does not exist yet, got existing {path!r}")
    parent = os.path.dirname(path)
    os.makedirs(parent, exist_ok=True)
    tmp = os.path.join(parent, f".{os.path.basename(path)}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    os.makedirs(tmp)
    try:
      tree = {"params": self.params, "feature_mean": self.feature_mean, "feature_std": self.feature_std}
      ckptr = ocp.StandardCheckpointer()
      ckptr.save(os.path.join(tmp, PARAMS_DIR), tree)
      ckptr.wait_until_finished()
      ckptr.close()
      meta = {"version": VERSION, "config": self.config.to_dict(), "class_names": list(self.class_names),
              "num_features": NUM_FEATURES, "report": jsonable(self.report)}
      with open(os.path.join(tmp, METADATA_FILE), "w") as f:
        json.dump(meta, f, indent=2, sort_keys=True)
      os.rename(tmp, path)
    except BaseException:
      shutil.rmtree(tmp, ignore_errors=True)
      raise
    return path


def jsonable(x):
  """x with numpy scalars / arrays as Python numbers / lists and dict keys as strings."""
  if isinstance(x, dict):
    return {str(k): jsonable(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [jsonable(v) for v in x]
  if isinstance(x, np.ndarray):
    return x.tolist()
  if isinstance(x, np.generic):
    return x.item()
  return x


def init_evaluator_params(config: EvaluatorConfig, key):
  x = jnp.zeros((1, config.num_frames, NUM_FEATURES), jnp.float32)
  return config.encoder().init(key, x)["params"]


def load_evaluator(path: str) -> Evaluator:
  """Loads an evaluator written by `Evaluator.save`.

  Raises:
    ValueError: naming the path when it is missing, lacks metadata.json, or
      was saved by another VERSION (expected `VERSION`, got the saved one).
  """
  import orbax.checkpoint as ocp
  path = os.path.abspath(path)
  meta_path = os.path.join(path, METADATA_FILE)
  if not os.path.isdir(path):
    raise ValueError(f"path: expected an evaluator directory, got missing {path!r}")
  if not os.path.isfile(meta_path):
    raise ValueError(f"path: expected {METADATA_FILE} in the evaluator directory {path!r}; it is missing")
  with open(meta_path) as f:
    meta = json.load(f)
  if meta.get("version") != VERSION:
    raise ValueError(f"path: evaluator {path!r} has version {meta.get('version')!r}, expected VERSION = "
                     f"{VERSION}; retrain it (e.g. python -m experiments.train_evaluator)")
  if meta.get("num_features") != NUM_FEATURES:
    raise ValueError(f"path: evaluator {path!r} expects {meta.get('num_features')!r} features, "
                     f"expected {NUM_FEATURES}")
  config = EvaluatorConfig.from_dict(meta["config"])
  abstract = {"params": jax.eval_shape(lambda: init_evaluator_params(config, jax.random.PRNGKey(0))),
              "feature_mean": jax.ShapeDtypeStruct((NUM_FEATURES,), jnp.float32),
              "feature_std": jax.ShapeDtypeStruct((NUM_FEATURES,), jnp.float32)}
  ckptr = ocp.StandardCheckpointer()
  tree = ckptr.restore(os.path.join(path, PARAMS_DIR), abstract)
  ckptr.close()
  return Evaluator(config, tree["params"], np.asarray(tree["feature_mean"]), np.asarray(tree["feature_std"]),
                   meta.get("report"))


def evaluator_path(cache_dir: str, num_frames: int) -> str:
  """`cache_dir/evaluator_T{num_frames}_v{VERSION}`."""
  return os.path.join(cache_dir, f"evaluator_T{int(num_frames)}_v{VERSION}")


def get_or_train_evaluator(cache_dir: str, num_frames: int, config: EvaluatorConfig | None = None,
                           log: Callable[[str], None] | None = print) -> Evaluator:
  """Loads `evaluator_path(cache_dir, num_frames)` if present, else trains one and saves it there.

  Args:
    cache_dir: the cache directory (created if needed).
    num_frames: T.
    config: training settings; default `EvaluatorConfig(num_frames=num_frames)`.
      Its num_frames must equal `num_frames`. A cached evaluator whose
      config differs raises ValueError (delete it or use another cache_dir).
    log: progress messages (None: silent).
  """
  config = EvaluatorConfig(num_frames=int(num_frames)) if config is None else config
  if config.num_frames != int(num_frames):
    raise ValueError(f"config: expected num_frames = {num_frames}, got {config.num_frames}")
  path = evaluator_path(cache_dir, num_frames)
  if os.path.isdir(path):
    ev = load_evaluator(path)
    if ev.config != config:
      raise ValueError(f"cache_dir: the cached evaluator {path!r} was trained with {ev.config}, expected "
                       f"{config}; delete it or use another cache_dir")
    if log:
      log(f"loaded the motion evaluator from {path}")
    return ev
  if log:
    log(f"training the motion evaluator (T = {config.num_frames}, {config.steps} steps) for {path}")
  ev, report = train_evaluator(config, log=log)
  try:
    ev.save(path)
  except (ValueError, OSError):
    if not os.path.isdir(path):  # a concurrent writer that won the rename is fine
      raise
  if log:
    log(f"saved the motion evaluator to {path}: test accuracy {report['test_accuracy']:.3f}")
  return ev


# -- training -------------------------------------------------------------------------------

def load_sequences(config: EvaluatorConfig, split: str) -> tuple[np.ndarray, np.ndarray]:
  """Labelled whole synthetic sequences of one split.

  Args:
    config: the evaluator config (sequences per task, data seed, class names).
    split: "train" or "test".
  Returns:
    (joints f32[S, L, 22, 3] world metres, labels int64[S] into config.class_names),
    L = max(60, num_frames) frames.
  """
  from uniinter_jax.data import synthetic
  if split not in ("train", "test"):
    raise ValueError(f"split: expected 'train' or 'test', got {split!r}")
  n = config.train_sequences_per_task if split == "train" else config.test_sequences_per_task
  # Human / scene point counts do not change the joints (they are drawn after them): keep them small.
  syn = synthetic.SyntheticConfig(sequences_per_task=int(n), num_frames=max(60, config.num_frames),
                                  points_per_entity=(256, 8, 8), seed=int(config.data_seed))
  index = {c: i for i, c in enumerate(config.class_names)}
  joints, labels = [], []
  for task in syn.tasks:
    for s in synthetic.SyntheticDataset(syn, split, task):
      name = action_label(s.text)
      if name not in index:
        raise ValueError(f"config.class_names: expected to contain {name!r} (caption {s.text!r}), "
                         f"got {config.class_names}")
      joints.append(np.asarray(s.joints, np.float32))
      labels.append(index[name])
  return np.stack(joints), np.asarray(labels, np.int64)


def crop_windows(joints: np.ndarray, num_frames: int, crops: int) -> tuple[np.ndarray, np.ndarray]:
  """`crops` windows per sequence at evenly spaced starts in [0, L - T].

  Args:
    joints: f[S, L, 22, 3]; num_frames: T <= L; crops: windows per sequence.
  Returns:
    (windows f32[S * crops, T, 22, 3], sequence index int64[S * crops]).
  """
  S, L = joints.shape[:2]
  if num_frames > L:
    raise ValueError(f"num_frames: expected <= the sequences' {L} frames, got {num_frames}")
  starts = np.unique(np.round(np.linspace(0, L - num_frames, crops)).astype(np.int64))
  idx = np.arange(num_frames)
  win = joints[:, starts[:, None] + idx[None]]  # S, C, T, 22, 3
  seq = np.repeat(np.arange(S), len(starts))
  return win.reshape((-1, num_frames) + joints.shape[2:]).astype(np.float32), seq


def _accuracies(ev: Evaluator, windows, labels, num_classes) -> tuple[float, float]:
  pred = ev.classify(windows)
  acc = float(np.mean(pred == labels))
  per = [np.mean(pred[labels == k] == k) for k in range(num_classes) if np.any(labels == k)]
  return acc, float(np.mean(per))


def train_evaluator(config: EvaluatorConfig | None = None,
                    log: Callable[[str], None] | None = None) -> tuple[Evaluator, dict]:
  """Trains the motion evaluator on the synthetic benchmark's train split.

  Batches: a class uniformly, a train sequence of that class, a random crop
  of T frames (the features are yaw / translation invariant, so no yaw
  augmentation is needed); cross-entropy, AdamW with cosine decay. The
  feature statistics come from `test_crops` windows of every train sequence.

  Returns:
    (Evaluator, report) with report keys train_accuracy / test_accuracy
    (windows of `crop_windows(..., test_crops)`), train_/test_balanced_accuracy
    (mean per-class recall), test_majority_accuracy (always predicting the most
    frequent test class), chance_accuracy (1 / classes), final_loss, steps,
    wall_time_s, num_train_sequences, num_test_windows, train_class_counts.
  """
  config = EvaluatorConfig() if config is None else config
  t0 = time.perf_counter()
  T, K = config.num_frames, len(config.class_names)
  train_j, train_y = load_sequences(config, "train")
  test_j, test_y = load_sequences(config, "test")
  train_w, train_seq = crop_windows(train_j, T, config.test_crops)
  test_w, test_seq = crop_windows(test_j, T, config.test_crops)
  feats = motion_features(train_w).reshape(-1, NUM_FEATURES)
  mean = feats.mean(0)
  std = np.maximum(feats.std(0), 1e-3)
  module = config.encoder()
  params = init_evaluator_params(config, jax.random.PRNGKey(config.seed))
  sched = optax.cosine_decay_schedule(config.learning_rate, max(1, config.steps), alpha=0.05)
  opt = optax.adamw(sched, weight_decay=config.weight_decay)
  opt_state = opt.init(params)

  @jax.jit
  def step(params, opt_state, x, y):
    def loss_fn(p):
      _, logits = module.apply({"params": p}, x)
      return optax.softmax_cross_entropy_with_integer_labels(logits, y).mean()
    loss, grads = jax.value_and_grad(loss_fn)(params)
    updates, opt_state = opt.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss

  rng = np.random.default_rng([config.seed, 1])
  present = [k for k in range(K) if np.any(train_y == k)]
  by_class = {k: np.flatnonzero(train_y == k) for k in present}
  L = train_j.shape[1]
  loss = float("nan")
  for i in range(config.steps):
    cls = rng.choice(present, size=config.batch_size)
    seq = np.array([by_class[k][rng.integers(by_class[k].size)] for k in cls])
    starts = rng.integers(0, L - T + 1, size=config.batch_size)
    win = train_j[seq[:, None], starts[:, None] + np.arange(T)[None]]
    x = (motion_features(win) - mean) / std
    params, opt_state, loss_j = step(params, opt_state, jnp.asarray(x), jnp.asarray(cls))
    if log and (i + 1) % max(1, config.steps // 5) == 0:
      loss = float(loss_j)
      log(f"evaluator step {i + 1}/{config.steps}: loss {loss:.4f}")
    elif i == config.steps - 1:
      loss = float(loss_j)
  ev = Evaluator(config, params, mean, std)
  train_acc, train_bal = _accuracies(ev, train_w, train_y[train_seq], K)
  test_acc, test_bal = _accuracies(ev, test_w, test_y[test_seq], K)
  counts = np.bincount(test_y[test_seq], minlength=K)
  report = {"train_accuracy": train_acc, "test_accuracy": test_acc, "train_balanced_accuracy": train_bal,
            "test_balanced_accuracy": test_bal, "test_majority_accuracy": float(counts.max() / counts.sum()),
            "chance_accuracy": 1.0 / K, "final_loss": loss, "steps": int(config.steps),
            "wall_time_s": time.perf_counter() - t0, "num_train_sequences": int(train_j.shape[0]),
            "num_test_windows": int(test_w.shape[0]),
            "train_class_counts": {c: int(n) for c, n in zip(config.class_names, np.bincount(train_y, minlength=K))}}
  ev.report = report
  return ev, report
