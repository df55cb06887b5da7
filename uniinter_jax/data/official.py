"""Readers for the data layout the official Uni-Inter PyTorch code expects.

A user who prepared data for the official code (github: Darkdawner/Uni-Inter)
points this module at the same folder (`data_root`, or the environment
variable `UNIINTER_DATA_ROOT`, as the official `configs/config.py`). Each
reader returns whole-sequence `Sample`s in world metres, y up, with the
official loaders' axis swaps, left/right relabelling and floor fixes applied,
and nothing else: cropping, yaw augmentation, the subject swap of two-person
data and the grid framing belong to `uniinter_jax.data.pipeline`.

Layout under the data root (details, fields and shapes: docs/data_official.md
and `expected_layout`):

  data_splits/{manip,behave,ntu,chi3d,trumans}_{train,test}.json
      copied from the official repository's data_splits/ folder
  processed_data/                         MANIP (OMOMO), task "hoi"
  behave_t2m/                             BEHAVE, task "hoi"
  ntu/{train,test}/                       NTU120 two-person, task "hhi"
  chi3d/{train,test}/                     CHI3D two-person, task "hhi"
  trumans/                                TRUMANS, task "hsi" (objects + scene)

Conventions (each matches the official loader; deviations are keyword
switches, listed in docs/data_official.md):
- manip: joints = window `motion[:, :66]` as (T, 22, 3); joints and object
  points swap y and z (OMOMO is z up); joints then swap left/right labels
  (`skeleton.MIRROR`), because the swap is a reflection.
- ntu, chi3d: joints swap left/right labels only (the files were reflected in
  preprocessing); SMPL-X vertices are used as stored.
- chi3d: floor fix. Official: each person's vertices are lowered by that
  person's own lowest vertex, the joints are left alone (a bug: the partner's
  body moves against the subject's joints). Default: one floor (the lowest
  vertex of both bodies) is subtracted from joints and vertices of both.
- trumans: when the scene's lowest point is exactly y = 0 the human joints are
  raised by 1 m (objects and scene are not moved, as official).
- Object points are returned in full: the UIV is voxelised from all points, as
  official; the official random subsampling to `OFFICIAL_MAX_OBJECT_POINTS`
  only feeds a side array that the model never sees.

Errors: a missing file raises FileNotFoundError naming the exact path and the
expected layout of its dataset; a malformed file raises ValueError naming the
path, the field, what was expected and what was found.

This module does I/O; it is host-side numpy only (no JAX).
"""
from __future__ import annotations

import dataclasses
import json
import os
import pickle
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from uniinter_jax import skeleton
from uniinter_jax.data.sample import Entity, Sample
from uniinter_jax import contact as contact_lib
from uniinter_jax.contact import hand_contact  # noqa: F401  (re-exported: the readers' contact labels)

# ---------------------------------------------------------------------------
# Protocol constants (official Uni-Inter code unless stated otherwise)
# ---------------------------------------------------------------------------
DATASET_CLASSES: tuple[str, ...] = ("manip", "behave", "ntu", "chi3d", "trumans")
SPLITS: tuple[str, ...] = ("train", "test")
TASK_OF_DATASET: dict[str, str] = {
    "manip": "hoi", "behave": "hoi", "ntu": "hhi", "chi3d": "hhi", "trumans": "hsi"}
DATA_ROOT_ENV = "UNIINTER_DATA_ROOT"  # configs/config.py: data_root
SPLITS_DIRNAME = "data_splits"  # <data_root>/data_splits/<class>_<split>.json

OFFICIAL_NUM_FRAMES = 40  # configs/config.py: max_frames
OFFICIAL_MAX_OBJECT_POINTS = 1000  # configs/config.py: max_object_points (side array only)
# datasets/mixed_dataset.py: ntu and chi3d windows are centre crops of the
# sequence, every other dataset starts at frame 0.
CENTRE_CROP_CLASSES: tuple[str, ...] = ("ntu", "chi3d")
# datasets/mixed_dataset.py: how often each split list is repeated in training.
OFFICIAL_REPEATS: dict[str, int] = {"manip": 1, "behave": 1, "ntu": 3, "chi3d": 3, "trumans": 30}
# datasets/ntu.py, chi3d.py: in training the subject is person1 when
# random.random() < 0.5, else person2; at test the code forces dice = 1, so the
# subject is always person2.
OFFICIAL_TEST_SUBJECT = "person2"
PERSONS: tuple[str, ...] = ("person1", "person2")

# Hand-object contact ground truth: a hand is in contact in a frame when the
# minimum distance from its wrist joint (20 left / 21 right of the 22-joint
# skeleton) to the object's points is below 0.10 m. Source: the OMOMO / CHOIS
# evaluation code's rule for 22-joint skeletons without finger joints (with
# finger joints they use the middle fingers and 0.05 m; lijiaman/omomo_release, lijiaman/chois_release).
CONTACT_THRESHOLD_M = contact_lib.CONTACT_THRESHOLD_WRIST  # 0.10 m (OMOMO / CHOIS), one definition in uniinter_jax.contact
CONTACT_JOINTS: tuple[int, int] = skeleton.WRISTS

# MANIP: OMOMO window `motion` is T x (24*3 global joint positions + 24*3
# joint velocities + 22*6 rotations) = T x 276; the official loader keeps the
# first 66 columns = the 22 body joints' positions.
MANIP_MOTION_COLUMNS = 66
MANIP_WINDOW_FILE = "cano_{split}_diffusion_manip_window_120_joints24.p"

# TRUMANS floor fix: the human is raised by this much when the scene's lowest
# point is (exactly, officially) at y = 0.
TRUMANS_FLOOR_SHIFT_M = 1.0

# NTU120 two-person action captions as the official loader words them, indexed
# by (the last three digits of the sequence name) - 1. The preprocessed names
# end in A001..A026, a renumbering of NTU120's mutual actions A050-A060 and
# A106-A120 in order.
NTU_CAPTIONS: tuple[str, ...] = (
    "punching or slapping other person",
    "kicking other person",
    "pushing other person",
    "pat on back of other person",
    "point finger at the other person",
    "hugging other person",
    "giving something to other person",
    "touch other person's pocket",
    "handshaking",
    "walking towards each other",
    "walking apart from each other",
    "hit other person with something",
    "wield knife towards other person",
    "knock over other person (hit with body)",
    "grab other person's stuff",
    "shoot at other person with a gun",
    "step on foot",
    "high-five",
    "cheers and drink",
    "carry something with other person",
    "take a photo of other person",
    "follow other person",
    "whisper in other person's ear",
    "exchange things with other person",
    "support somebody with hand",
    "finger-guessing game (playing rock-paper-scissors)",
)

# ---------------------------------------------------------------------------
# Expected layouts (used in every FileNotFoundError)
# ---------------------------------------------------------------------------
_LAYOUTS: dict[str, str] = {
    "splits": (
        "Split index: <data_root>/data_splits/<class>_<split>.json for class in manip, behave, ntu, chi3d, "
        "trumans and split in train, test; copy the official repository's data_splits/ folder there. Each file "
        "is a JSON list of {\"name\": str | int, \"dataset_class\": <class>, \"sequence_length\": int}."),
    "manip": (
        "MANIP (OMOMO) layout under <data_root>:\n"
        "  processed_data/cano_{train,test}_diffusion_manip_window_120_joints24.p   joblib/pickle dict: "
        "window id (int) -> {'seq_name': str, 'motion': float[T, 276] (first 66 columns = 22 joints x 3, "
        "metres, z up), ...}\n"
        "  processed_data/object_motion/{train,test}/<window id>.npy                float[T, N, 3] object "
        "points per frame, metres, z up\n"
        "  processed_data/omomo_text_anno_json_data/<seq_name>.json                 {\"<seq_name>\": caption}"),
    "behave": (
        "BEHAVE layout under <data_root> (one folder for both splits; the split json picks the names):\n"
        "  behave_t2m/new_joints_local/<name>.npy      float[1, T, 22, 3] joints, metres, y up\n"
        "  behave_t2m/object_joints_local/<name>.npy   float[T, N, 3] object points per frame, metres, y up\n"
        "  behave_t2m/texts/<name>.txt                 one caption per line, 'caption#tokens#start#end'"),
    "ntu": (
        "NTU layout under <data_root>:\n"
        "  ntu/{train,test}/person1/<name>.npy         float[T, J >= 22, 3] joints, metres, y up, left/right "
        "labels swapped (the loader swaps them back)\n"
        "  ntu/{train,test}/person2/<name>.npy         the same for the second person\n"
        "  ntu/{train,test}/person1_smplx/<name>.npy   float[T, V, 3] SMPL-X vertices of person1, metres\n"
        "  ntu/{train,test}/person2_smplx/<name>.npy   float[T, V, 3] SMPL-X vertices of person2\n"
        "  <name> ends in A001..A026, the action id of the caption table."),
    "chi3d": (
        "CHI3D layout under <data_root>:\n"
        "  chi3d/{train,test}/person1/<name>.npy       float[T, J >= 22, 3] joints, metres, y up, left/right "
        "labels swapped (the loader swaps them back)\n"
        "  chi3d/{train,test}/person2/<name>.npy       the same for the second person\n"
        "  chi3d/{train,test}/person1_smplx/<name>.npy float[T, V, 3] SMPL-X vertices of person1, metres, y up\n"
        "  chi3d/{train,test}/person2_smplx/<name>.npy float[T, V, 3] SMPL-X vertices of person2\n"
        "  <name> is like s02_Grab12_0; the caption is the letters of the middle part (\"Grab\")."),
    "trumans": (
        "TRUMANS layout under <data_root> (one folder for both splits; the split json picks the names):\n"
        "  trumans/subject/<name>.npy          float[T, 22, 3] joints, metres, y up\n"
        "  trumans/object/object/<name>.npy    float[T, N, 3] object points per frame, metres, y up\n"
        "  trumans/object/scene/<name>.npy     float[1, N, 3] static scene points, metres, y up\n"
        "  <name> is like scene9_Sit down_0; the caption is the middle part (\"Sit down\")."),
}


def expected_layout(dataset_class: str) -> str:
  """The expected directory layout of one dataset class (or "splits"), as printed in errors."""
  if dataset_class not in _LAYOUTS:
    raise ValueError(f"dataset_class: expected one of {tuple(_LAYOUTS)}, got {dataset_class!r}")
  return _LAYOUTS[dataset_class]


def _missing(path: Path, layout: str, what: str, hint: str = "") -> FileNotFoundError:
  msg = f"{path}: file not found; expected {what}.{(' ' + hint) if hint else ''}\n{expected_layout(layout)}"
  return FileNotFoundError(msg)


def _malformed(path: Path, field: str, expected: str, found: str) -> ValueError:
  return ValueError(f"{path}: {field}: expected {expected}, found {found}")


# ---------------------------------------------------------------------------
# Small public helpers
# ---------------------------------------------------------------------------
def _check_class(dataset_class: str) -> str:
  if dataset_class not in DATASET_CLASSES:
    raise ValueError(f"dataset_class: expected one of {DATASET_CLASSES}, got {dataset_class!r}")
  return dataset_class


def _check_split(split: str) -> str:
  if split not in SPLITS:
    raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
  return split


def resolve_data_root(data_root: str | os.PathLike | None = None) -> Path:
  """The data root: `data_root` if given, else `$UNIINTER_DATA_ROOT`.

  Unlike the official config there is no silent default ('../../datasets').

  Raises:
    ValueError: neither is set.
    FileNotFoundError: the folder does not exist.
  """
  if data_root is None:
    env = os.environ.get(DATA_ROOT_ENV)
    if not env:
      raise ValueError(f"data_root: not given and ${DATA_ROOT_ENV} is not set; pass the folder that holds "
                       "processed_data/, behave_t2m/, ntu/, chi3d/, trumans/ and data_splits/")
    data_root = env
  root = Path(data_root).expanduser()
  if not root.is_dir():
    raise FileNotFoundError(f"{root}: data root not found (expected a folder holding processed_data/, "
                            "behave_t2m/, ntu/, chi3d/, trumans/ and data_splits/)")
  return root


def official_start_frame(dataset_class: str, sequence_length: int, num_frames: int = OFFICIAL_NUM_FRAMES) -> int:
  """The official crop start (datasets/mixed_dataset.py).

  0 for manip, behave and trumans; the centre crop
  `sequence_length // 2 - num_frames // 2` for ntu and chi3d.

  Args:
    dataset_class: one of DATASET_CLASSES.
    sequence_length: frames in the whole sequence (the split json's value).
    num_frames: frames per window (official 40).
  Raises:
    ValueError: an unknown class, or a sequence shorter than `num_frames`
      (the official loaders assert the same).
  """
  _check_class(dataset_class)
  L, T = int(sequence_length), int(num_frames)
  if T < 1:
    raise ValueError(f"num_frames: expected >= 1, got {num_frames}")
  if L < T:
    raise ValueError(f"sequence_length: expected >= num_frames = {T} (the official loaders assert it), got {L}")
  return L // 2 - T // 2 if dataset_class in CENTRE_CROP_CLASSES else 0


def official_subject(split: str, rng: np.random.Generator | None = None) -> str:
  """Which person the official two-person loaders make the subject.

  Test: always "person2". Train: "person1" with probability 0.5, else
  "person2" (needs `rng`).
  """
  _check_split(split)
  if split == "test":
    return OFFICIAL_TEST_SUBJECT
  if rng is None:
    raise ValueError("rng: required for split='train' (the official choice is random)")
  return "person1" if rng.uniform() < 0.5 else "person2"


def ntu_caption(name: str) -> str:
  """The official NTU caption: NTU_CAPTIONS[int(name[-3:]) - 1]."""
  s = str(name)
  try:
    idx = int(s[-3:]) - 1
  except ValueError:
    idx = -1
  if not 0 <= idx < len(NTU_CAPTIONS):
    raise ValueError(f"ntu name {s!r}: expected a name ending in a 3-digit action id 001..{len(NTU_CAPTIONS):03d} "
                     f"(e.g. S001C001P001R001A005), found {s[-3:]!r}")
  return NTU_CAPTIONS[idx]


def chi3d_caption(name: str) -> str:
  """The official CHI3D caption: the letters of `name.split('_')[1]` before its first digit.

  "s02_Grab12_0" -> "Grab". Raises ValueError for a name without that part.
  """
  parts = str(name).split("_")
  if len(parts) < 2:
    raise ValueError(f"chi3d name {name!r}: expected '<subject>_<Action><index>_<k>' (e.g. s02_Grab12_0)")
  text = ""
  for ch in parts[1]:
    if ch.isdigit():
      break
    text += ch
  return text


def trumans_caption(name: str) -> str:
  """The official TRUMANS caption: `name.split('_')[1]` ("scene9_Sit down_0" -> "Sit down")."""
  parts = str(name).split("_")
  if len(parts) < 2:
    raise ValueError(f"trumans name {name!r}: expected '<scene>_<caption>_<k>' (e.g. scene9_Sit down_0)")
  return parts[1]


def read_behave_captions(path: str | os.PathLike) -> tuple[str, ...]:
  """The captions of one BEHAVE text file: each non-empty line's part before '#'.

  The official loader draws one of them at random on every access (in
  training and at test). Raises FileNotFoundError / ValueError naming the path.
  """
  path = Path(path)
  if not path.is_file():
    raise _missing(path, "behave", "a caption file")
  try:
    lines = path.read_text(encoding="utf-8").splitlines()
  except UnicodeDecodeError as e:
    raise _malformed(path, "text", "UTF-8 text", f"undecodable bytes ({e})") from e
  caps = tuple(line.strip().split("#")[0].strip() for line in lines if line.strip())
  caps = tuple(c for c in caps if c)
  if not caps:
    raise _malformed(path, "captions", "at least one line 'caption#tokens#start#end'", "no caption")
  return caps


def official_prediction_frame(dataset_class: str, joints: np.ndarray) -> np.ndarray:
  """Maps joints from this implementation's frame into the frame the official scripts/gen_*.py save predictions in.

  manip (gen_manip.py): swap left/right labels, then y and z (back to OMOMO's z up).
  ntu (gen_ntu.py): swap left/right labels, then negate y.
  trumans (gen_trumans.py): unchanged.
  behave, chi3d: the official code ships no generation script; ValueError.
  (Translation is untouched: the official scripts save grid-frame joints,
  i.e. minus the subject's first-frame pelvis.)

  Args:
    joints: f32[..., 22, 3].
  Returns:
    f32[..., 22, 3] (a new array).
  """
  _check_class(dataset_class)
  j = np.asarray(joints)
  if j.ndim < 2 or j.shape[-2:] != (skeleton.NUM_JOINTS, 3):
    raise ValueError(f"joints: expected shape (..., 22, 3), got {j.shape}")
  if dataset_class == "manip":
    return j[..., skeleton.MIRROR, :][..., [0, 2, 1]]
  if dataset_class == "ntu":
    out = j[..., skeleton.MIRROR, :].copy()
    out[..., 1] *= -1
    return out
  if dataset_class == "trumans":
    return j.copy()
  raise ValueError(f"dataset_class {dataset_class!r}: the official code has no prediction script for it "
                   "(gen_manip.py, gen_ntu.py and gen_trumans.py exist)")


# ---------------------------------------------------------------------------
# Split index
# ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SplitEntry:
  """One row of an official data_splits/*.json file.

  name: the sequence name (int window ids for manip, str otherwise).
  dataset_class: one of DATASET_CLASSES.
  sequence_length: frames in the whole sequence (drives the official centre crop).
  """
  name: str | int
  dataset_class: str
  sequence_length: int


def split_path(data_root: str | os.PathLike, dataset_class: str, split: str) -> Path:
  """`<data_root>/data_splits/<dataset_class>_<split>.json`."""
  _check_class(dataset_class)
  _check_split(split)
  return Path(data_root) / SPLITS_DIRNAME / f"{dataset_class}_{split}.json"


def read_split(path_or_root: str | os.PathLike, dataset_class: str, split: str) -> list[SplitEntry]:
  """Reads an official split index.

  Args:
    path_or_root: the json file itself, the data root (looks in
      `<root>/data_splits/`), or the data_splits folder itself.
    dataset_class: one of DATASET_CLASSES (every row must have it).
    split: "train" or "test".
  Returns:
    the rows in file order.
  Raises:
    FileNotFoundError naming `<root>/data_splits/<class>_<split>.json`;
    ValueError naming the path, the row and the field for a malformed file.
  """
  _check_class(dataset_class)
  _check_split(split)
  p = Path(path_or_root)
  fname = f"{dataset_class}_{split}.json"
  if p.is_file():
    path = p
  elif (p / SPLITS_DIRNAME / fname).is_file():
    path = p / SPLITS_DIRNAME / fname
  elif p.is_dir() and (p / fname).is_file():
    path = p / fname
  else:
    want = p if p.suffix == ".json" else p / SPLITS_DIRNAME / fname
    raise _missing(want, "splits", f"the official split index {fname}")
  try:
    rows = json.loads(path.read_text(encoding="utf-8"))
  except (json.JSONDecodeError, UnicodeDecodeError) as e:
    raise _malformed(path, "json", "a JSON list of {name, dataset_class, sequence_length}",
                     f"invalid JSON ({e})") from e
  if not isinstance(rows, list):
    raise _malformed(path, "top level", "a JSON list", type(rows).__name__)
  out = []
  for i, row in enumerate(rows):
    if not isinstance(row, dict):
      raise _malformed(path, f"row {i}", "an object {name, dataset_class, sequence_length}", repr(row)[:80])
    for key in ("name", "dataset_class", "sequence_length"):
      if key not in row:
        raise _malformed(path, f"row {i}", f"key {key!r}", f"keys {sorted(row)}")
    name, cls, length = row["name"], row["dataset_class"], row["sequence_length"]
    if isinstance(name, bool) or not isinstance(name, (str, int)):
      raise _malformed(path, f"row {i}.name", "a string or an integer", repr(name))
    if cls != dataset_class:
      raise _malformed(path, f"row {i}.dataset_class", repr(dataset_class), repr(cls))
    if isinstance(length, bool) or not isinstance(length, int) or length < 1:
      raise _malformed(path, f"row {i}.sequence_length", "an integer >= 1", repr(length))
    out.append(SplitEntry(name, cls, length))
  return out


# ---------------------------------------------------------------------------
# File loading with clear errors
# ---------------------------------------------------------------------------
def _load_npy(path: Path, layout: str, what: str) -> np.ndarray:
  if not path.is_file():
    raise _missing(path, layout, what)
  try:
    arr = np.load(path, allow_pickle=False)
  except (ValueError, OSError, EOFError) as e:
    raise _malformed(path, "file", f"a NumPy .npy array ({what})", f"an unreadable file ({e})") from e
  if not isinstance(arr, np.ndarray):  # an .npz archive
    arr.close()
    raise _malformed(path, "file", f"a single .npy array ({what})", "an .npz archive")
  if arr.dtype.kind not in "fiu":
    raise _malformed(path, "dtype", "a numeric array", f"dtype {arr.dtype}")
  return arr


def _check_shape(arr: np.ndarray, path: Path, field: str, pattern: tuple, desc: str) -> None:
  """pattern: per-axis size, None = any, (">=", k) = at least k."""
  ok = arr.ndim == len(pattern)
  if ok:
    for d, p in zip(arr.shape, pattern):
      if p is None:
        continue
      if isinstance(p, tuple):
        ok = ok and d >= p[1]
      else:
        ok = ok and d == p
  if not ok:
    raise _malformed(path, field, f"shape {desc}", f"shape {arr.shape}")


def _check_finite(arr: np.ndarray, path: Path, field: str) -> None:
  if not np.all(np.isfinite(arr)):
    raise _malformed(path, field, "finite values", f"{int(np.sum(~np.isfinite(arr)))} NaN/inf values")


def _load_pickle(path: Path, layout: str, what: str):
  """joblib.load when joblib is importable (it reads joblib's own format and plain
  pickles), else the standard library's pickle (plain pickles only)."""
  if not path.is_file():
    raise _missing(path, layout, what)
  try:
    import joblib  # optional: the official code writes/reads these files with joblib
  except ImportError:
    joblib = None
  if joblib is not None:
    try:
      return joblib.load(path)
    except Exception as e:  # joblib raises a variety of errors for corrupt files
      raise _malformed(path, "file", f"a joblib/pickle file ({what})", f"an unreadable file ({e!r})") from e
  try:
    with open(path, "rb") as f:
      return pickle.load(f)
  except ModuleNotFoundError as e:
    if (e.name or "").split(".")[0] == "joblib":
      raise _malformed(path, "file", f"a plain pickle ({what}), or joblib installed",
                       "a file written by joblib.dump; install joblib (pip install joblib) to read it") from e
    raise _malformed(path, "file", f"a pickle ({what}) of numpy arrays and builtins",
                     f"a pickle that needs module {e.name!r}") from e
  except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError) as e:
    raise _malformed(path, "file", f"a plain pickle ({what}); a compressed joblib file needs joblib installed",
                     f"an unreadable file ({e!r})") from e


def _same_length(arrays: Sequence[tuple[np.ndarray, Path]], truncate: bool, what: str) -> list[np.ndarray]:
  """Checks the per-frame arrays share T (axis 0); with `truncate`, cuts all to the shortest."""
  lengths = [a.shape[0] for a, _ in arrays]
  if len(set(lengths)) <= 1:
    return [a for a, _ in arrays]
  if not truncate:
    found = ", ".join(f"{p} has {n}" for (_, p), n in zip(arrays, lengths))
    raise ValueError(f"{arrays[0][1]}: frames: expected every per-frame array of {what} to have the same number "
                     f"of frames, found {found} (pass truncate_to_shortest=True to cut all to the shortest; the "
                     "official loaders only read the first frames of each)")
  T = min(lengths)
  return [a[:T] for a, _ in arrays]


# ---------------------------------------------------------------------------
# Readers
# ---------------------------------------------------------------------------
class OfficialReader:
  """Base reader: one dataset class, one split, under one data root.

  Iterating yields the split's sequences as `Sample`s, in split order; `read`
  loads one by name or by `SplitEntry`. Samples are whole sequences in world
  metres, y up, float32, validated (`Sample.validate`).

  Common options:
    splits_dir: where the split jsons live (default <data_root>/data_splits).
    contact: compute `Sample.contact` where objects are present.
    check_length: when reading a `SplitEntry`, require the file's frame count
      to equal its `sequence_length` (the pipeline's centre crop uses the
      Sample's length, the official one the json's; this keeps them equal).
    truncate_to_shortest: cut a sequence's per-frame arrays to the shortest
      instead of raising when their frame counts differ.
  """
  dataset_class: str = ""

  def __init__(self, data_root: str | os.PathLike | None = None, split: str = "train", *,
               splits_dir: str | os.PathLike | None = None, contact: bool = True, check_length: bool = True,
               truncate_to_shortest: bool = False):
    self.data_root = resolve_data_root(data_root)
    self.split = _check_split(split)
    self.splits_dir = Path(splits_dir) if splits_dir is not None else self.data_root / SPLITS_DIRNAME
    self.contact = bool(contact)
    self.check_length = bool(check_length)
    self.truncate_to_shortest = bool(truncate_to_shortest)
    self._entries: list[SplitEntry] | None = None

  @property
  def task(self) -> str:
    return TASK_OF_DATASET[self.dataset_class]

  @property
  def entries(self) -> list[SplitEntry]:
    """The split index rows (read lazily from `splits_dir`)."""
    if self._entries is None:
      self._entries = read_split(self.splits_dir, self.dataset_class, self.split)
    return self._entries

  def __len__(self) -> int:
    return len(self.entries)

  def __iter__(self) -> Iterator[Sample]:
    for e in self.entries:
      yield self.read(e)

  def entry(self, name: str | int) -> SplitEntry:
    """The split row of `name` (matched as given, then as str / int)."""
    for e in self.entries:
      if e.name == name or str(e.name) == str(name):
        return e
    raise KeyError(f"{self.dataset_class}/{self.split}: no sequence named {name!r} in the split index")

  def start_frame(self, item: str | int | SplitEntry, num_frames: int = OFFICIAL_NUM_FRAMES) -> int:
    """The official crop start of a sequence (from its split row)."""
    e = item if isinstance(item, SplitEntry) else self.entry(item)
    return official_start_frame(self.dataset_class, e.sequence_length, num_frames)

  def read(self, item: str | int | SplitEntry) -> Sample:
    """Loads one whole sequence as a validated `Sample`."""
    if isinstance(item, SplitEntry):
      if item.dataset_class != self.dataset_class:
        raise ValueError(f"entry {item.name!r}: dataset_class: expected {self.dataset_class!r}, "
                         f"found {item.dataset_class!r}")
      name, want = item.name, item.sequence_length
    else:
      name, want = item, None
    sample, first_path = self._read(name)
    if want is not None and self.check_length and sample.num_frames != want:
      raise ValueError(f"{first_path}: frames: expected sequence_length = {want} from "
                       f"{self.splits_dir / (self.dataset_class + '_' + self.split + '.json')}, found "
                       f"{sample.num_frames} (pass check_length=False to accept it)")
    return sample.validate()

  def _read(self, name) -> tuple[Sample, Path]:
    raise NotImplementedError

  def _contact(self, joints: np.ndarray, points: np.ndarray) -> np.ndarray | None:
    return hand_contact(joints, points) if self.contact else None


class ManipReader(OfficialReader):
  """MANIP / OMOMO windows (task "hoi").

  Fields read: window pickle `[name]['motion'][:, :66]` (22 joints, z up) and
  `['seq_name']`; object points `object_motion/<split>/<name>.npy` (z up);
  caption `omomo_text_anno_json_data/<seq_name>.json[seq_name]`.
  Conventions (official): y and z swapped for joints and objects, then joint
  labels left/right swapped. The object entity is named after the OMOMO
  object (`seq_name.split('_')[1]`, e.g. "largebox").

  The window pickle is loaded once per reader (it is large) with joblib when
  importable, else with pickle (plain pickles only; OMOMO's own files were
  written by joblib.dump and need joblib).
  """
  dataset_class = "manip"

  def __init__(self, data_root=None, split="train", **kwargs):
    super().__init__(data_root, split, **kwargs)
    base = self.data_root / "processed_data"
    self.window_path = base / MANIP_WINDOW_FILE.format(split=self.split)
    self.object_dir = base / "object_motion" / self.split
    self.text_dir = base / "omomo_text_anno_json_data"
    self._windows: dict | None = None

  @property
  def windows(self) -> dict:
    """The window dict of the pickle (window id -> dict)."""
    if self._windows is None:
      data = _load_pickle(self.window_path, "manip", "the OMOMO window dict")
      if not isinstance(data, dict):
        raise _malformed(self.window_path, "top level", "a dict window id -> window dict", type(data).__name__)
      self._windows = data
    return self._windows

  def _window(self, name):
    w = self.windows
    for key in (name, str(name)) + ((int(name),) if str(name).lstrip("-").isdigit() else ()):
      if key in w:
        return key, w[key]
    raise _malformed(self.window_path, f"window {name!r}", "a key of the window dict (the split json's name)",
                     f"{len(w)} windows without it")

  def _read(self, name):
    key, win = self._window(name)
    wp = self.window_path
    if not isinstance(win, dict):
      raise _malformed(wp, f"[{key!r}]", "a dict with 'motion' and 'seq_name'", type(win).__name__)
    for field in ("motion", "seq_name"):
      if field not in win:
        raise _malformed(wp, f"[{key!r}]", f"key {field!r}", f"keys {sorted(map(str, win))}")
    try:
      motion = np.asarray(win["motion"], np.float64)
    except (TypeError, ValueError) as e:
      raise _malformed(wp, f"[{key!r}]['motion']", "a numeric array (T, 276)", f"{type(win['motion']).__name__}") from e
    if motion.ndim != 2 or motion.shape[1] < MANIP_MOTION_COLUMNS:
      raise _malformed(wp, f"[{key!r}]['motion']", f"shape (T, >= {MANIP_MOTION_COLUMNS}) (OMOMO: (T, 276))",
                       f"shape {motion.shape}")
    _check_finite(motion[:, :MANIP_MOTION_COLUMNS], wp, f"[{key!r}]['motion']")
    seq_name = win["seq_name"]
    if not isinstance(seq_name, str):
      raise _malformed(wp, f"[{key!r}]['seq_name']", "a string such as 'sub3_largebox_003'", repr(seq_name))
    joints = motion[:, :MANIP_MOTION_COLUMNS].reshape(-1, skeleton.NUM_JOINTS, 3)
    joints = joints[:, :, [0, 2, 1]][:, skeleton.MIRROR, :]  # z up -> y up (a reflection), relabel L/R

    op = self.object_dir / f"{key}.npy"
    obj = _load_npy(op, "manip", "object points float[T, N, 3] (z up)")
    _check_shape(obj, op, "object points", (None, None, 3), "(T, N, 3)")
    _check_finite(obj, op, "object points")
    obj = np.asarray(obj, np.float64)[:, :, [0, 2, 1]]
    joints, obj = _same_length([(joints, wp), (obj, op)], self.truncate_to_shortest, f"manip window {key!r}")

    tp = self.text_dir / f"{seq_name}.json"
    if not tp.is_file():
      raise _missing(tp, "manip", f"the caption json of {seq_name!r}")
    try:
      tj = json.loads(tp.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
      raise _malformed(tp, "json", f'{{"{seq_name}": caption}}', f"invalid JSON ({e})") from e
    if not isinstance(tj, dict) or seq_name not in tj:
      raise _malformed(tp, seq_name, f'a JSON object with key "{seq_name}"',
                       f"keys {sorted(tj)[:5]}" if isinstance(tj, dict) else type(tj).__name__)
    text = tj[seq_name]
    if not isinstance(text, str):
      raise _malformed(tp, seq_name, "a caption string", repr(text)[:80])

    parts = seq_name.split("_")
    obj_name = parts[1] if len(parts) > 1 else "object"
    joints = joints.astype(np.float32)
    obj = obj.astype(np.float32)
    sample = Sample(joints=joints, text=text, task=self.task, dataset=self.dataset_class, name=str(key),
                    objects=(Entity(obj, None, obj_name),), contact=self._contact(joints, obj))
    return sample, wp


class BehaveReader(OfficialReader):
  """BEHAVE (behave_t2m layout, task "hoi").

  Fields read: `new_joints_local/<name>.npy` (1, T, 22, 3) -> [0];
  `object_joints_local/<name>.npy` (T, N, 3); `texts/<name>.txt`. No axis
  change (already y up). The object entity is named `name.split('_')[2]`
  ("Date03_Sub03_backpack_back_25" -> "backpack").

  Caption: the official loader picks one line at random on every access, at
  test too. Here the first caption by default (deterministic); pass
  `caption_rng` (a numpy Generator) to draw uniformly as the official does;
  `captions(name)` returns them all.
  """
  dataset_class = "behave"

  def __init__(self, data_root=None, split="train", *, caption_rng: np.random.Generator | None = None, **kwargs):
    super().__init__(data_root, split, **kwargs)
    base = self.data_root / "behave_t2m"
    self.joints_dir = base / "new_joints_local"
    self.object_dir = base / "object_joints_local"
    self.text_dir = base / "texts"
    self.caption_rng = caption_rng

  def captions(self, name) -> tuple[str, ...]:
    return read_behave_captions(self.text_dir / f"{name}.txt")

  def _read(self, name):
    jp = self.joints_dir / f"{name}.npy"
    j = _load_npy(jp, "behave", "joints float[1, T, 22, 3]")
    _check_shape(j, jp, "joints", (1, None, skeleton.NUM_JOINTS, 3), "(1, T, 22, 3) (the loader takes [0])")
    _check_finite(j, jp, "joints")
    joints = np.asarray(j[0], np.float32)
    op = self.object_dir / f"{name}.npy"
    obj = _load_npy(op, "behave", "object points float[T, N, 3]")
    _check_shape(obj, op, "object points", (None, None, 3), "(T, N, 3)")
    _check_finite(obj, op, "object points")
    obj = np.asarray(obj, np.float32)
    joints, obj = _same_length([(joints, jp), (obj, op)], self.truncate_to_shortest, f"behave {name!r}")
    caps = self.captions(name)
    text = caps[int(self.caption_rng.integers(len(caps)))] if self.caption_rng is not None else caps[0]
    parts = str(name).split("_")
    obj_name = parts[2] if len(parts) > 2 else "object"
    sample = Sample(joints=joints, text=text, task=self.task, dataset=self.dataset_class, name=str(name),
                    objects=(Entity(obj, None, obj_name),), contact=self._contact(joints, obj))
    return sample, jp


class _TwoPersonReader(OfficialReader):
  """Shared by NTU and CHI3D: person1/person2 joints and their SMPL-X vertices.

  subject: "person1" (default) or "person2" is `Sample.joints` /
  `subject_body`; the other person is `partner_joints` / `humans[0]`. The
  official code picks at random in training (`official_subject`) and always
  person2 at test; the pipeline's swap reproduces both from this Sample.
  """

  def __init__(self, data_root=None, split="train", *, subject: str = "person1", **kwargs):
    super().__init__(data_root, split, **kwargs)
    if subject not in PERSONS:
      raise ValueError(f"subject: expected one of {PERSONS}, got {subject!r}")
    self.subject = subject
    self.base = self.data_root / self.dataset_class / self.split

  def _load_person(self, person: str, name) -> tuple[np.ndarray, Path, np.ndarray, Path]:
    jp = self.base / person / f"{name}.npy"
    j = _load_npy(jp, self.dataset_class, f"{person} joints float[T, J >= 22, 3]")
    _check_shape(j, jp, "joints", (None, (">=", skeleton.NUM_JOINTS), 3), "(T, J >= 22, 3)")
    j = np.asarray(j, np.float64)[:, skeleton.MIRROR, :]  # relabel L/R (joints beyond 22 dropped, as official)
    _check_finite(j, jp, "joints")
    vp = self.base / f"{person}_smplx" / f"{name}.npy"
    v = _load_npy(vp, self.dataset_class, f"{person} SMPL-X vertices float[T, V, 3]")
    _check_shape(v, vp, "vertices", (None, None, 3), "(T, V, 3)")
    _check_finite(v, vp, "vertices")
    return j, jp, np.asarray(v, np.float64), vp

  def _floor(self, j1, v1, j2, v2):
    return j1, v1, j2, v2

  def _text(self, name) -> str:
    raise NotImplementedError

  def _read(self, name):
    text = self._text(name)
    j1, jp1, v1, vp1 = self._load_person("person1", name)
    j2, jp2, v2, vp2 = self._load_person("person2", name)
    j1, v1, j2, v2 = _same_length([(j1, jp1), (v1, vp1), (j2, jp2), (v2, vp2)], self.truncate_to_shortest,
                                  f"{self.dataset_class} {name!r}")
    j1, v1, j2, v2 = self._floor(j1, v1, j2, v2)
    if self.subject == "person2":
      j1, v1, j2, v2 = j2, v2, j1, v1
    other = "person2" if self.subject == "person1" else "person1"
    f32 = lambda a: np.asarray(a, np.float32)
    sample = Sample(joints=f32(j1), text=text, task=self.task, dataset=self.dataset_class, name=str(name),
                    humans=(Entity(f32(v2), None, other),), partner_joints=f32(j2), subject_body=f32(v1),
                    body_source="smplx")
    return sample, jp1


class NTUReader(_TwoPersonReader):
  """NTU120 two-person actions (task "hhi").

  Fields read: `ntu/<split>/person{1,2}/<name>.npy` (T, J >= 22, 3) and
  `ntu/<split>/person{1,2}_smplx/<name>.npy` (T, V, 3). Conventions
  (official): joints swap left/right labels; vertices as stored; no floor
  fix. Caption: NTU_CAPTIONS[int(name[-3:]) - 1].
  """
  dataset_class = "ntu"

  def _text(self, name) -> str:
    return ntu_caption(name)


class Chi3dReader(_TwoPersonReader):
  """CHI3D two-person interactions (task "hhi").

  Fields read as NTU's under `chi3d/<split>/`. Conventions: joints swap
  left/right labels; caption = letters of the middle name part ("Grab").

  floor_fix:
    "common" (default): floor = the lowest vertex y of both bodies over the
      whole sequence; subtracted from the joints and vertices of both people
      (every relative position kept, floor at y = 0).
    "official": each person's vertices are lowered by that person's own
      lowest vertex, the joints are not moved (as datasets/chi3d.py; this
      shifts the partner's body against the subject's joints by the partner's
      floor height, and the subject's own body against its joints).
    "none": nothing moved.
  """
  dataset_class = "chi3d"
  FLOOR_FIXES = ("common", "official", "none")

  def __init__(self, data_root=None, split="train", *, floor_fix: str = "common", **kwargs):
    super().__init__(data_root, split, **kwargs)
    if floor_fix not in self.FLOOR_FIXES:
      raise ValueError(f"floor_fix: expected one of {self.FLOOR_FIXES}, got {floor_fix!r}")
    self.floor_fix = floor_fix

  def _text(self, name) -> str:
    return chi3d_caption(name)

  def _floor(self, j1, v1, j2, v2):
    def low(v):
      return float(v[..., 1].min()) if v.size else 0.0
    if self.floor_fix == "none":
      return j1, v1, j2, v2
    if self.floor_fix == "official":
      v1, v2 = v1.copy(), v2.copy()
      v1[..., 1] -= low(v1)
      v2[..., 1] -= low(v2)
      return j1, v1, j2, v2
    floor = min(low(v1), low(v2))
    shift = np.array([0.0, floor, 0.0])
    return j1 - shift, v1 - shift, j2 - shift, v2 - shift


class TrumansReader(OfficialReader):
  """TRUMANS (task "hsi"; fills objects and the static scene).

  Fields read: `trumans/subject/<name>.npy` (T, 22, 3);
  `trumans/object/object/<name>.npy` (T, N, 3); `trumans/object/scene/<name>.npy`
  (1, N, 3) (an (N, 3) array is accepted too). Caption: `name.split('_')[1]`.

  Floor fix (official): when the scene's lowest y equals 0 the joints are
  raised by TRUMANS_FLOOR_SHIFT_M (1 m). Switches:
    floor_atol: tolerance of that test (official 0.0: exact equality).
    shift_objects: also raise the object points (official False; see
      docs/data_official.md: unverified whether objects share the human's or
      the scene's frame).
  goal: the pelvis at the last frame of the file (the official windows are 40
  frames long and start at 0, so this is the window's end).
  Contact: from the object points only (not the scene).
  """
  dataset_class = "trumans"

  def __init__(self, data_root=None, split="train", *, floor_atol: float = 0.0, shift_objects: bool = False,
               **kwargs):
    super().__init__(data_root, split, **kwargs)
    if not (floor_atol >= 0.0):
      raise ValueError(f"floor_atol: expected >= 0 (metres), got {floor_atol}")
    self.floor_atol = float(floor_atol)
    self.shift_objects = bool(shift_objects)
    base = self.data_root / "trumans"
    self.joints_dir = base / "subject"
    self.object_dir = base / "object" / "object"
    self.scene_dir = base / "object" / "scene"

  def _read(self, name):
    jp = self.joints_dir / f"{name}.npy"
    j = _load_npy(jp, "trumans", "joints float[T, 22, 3]")
    _check_shape(j, jp, "joints", (None, skeleton.NUM_JOINTS, 3), "(T, 22, 3)")
    _check_finite(j, jp, "joints")
    joints = np.asarray(j, np.float64)
    op = self.object_dir / f"{name}.npy"
    obj = _load_npy(op, "trumans", "object points float[T, N, 3]")
    _check_shape(obj, op, "object points", (None, None, 3), "(T, N, 3)")
    _check_finite(obj, op, "object points")
    obj = np.asarray(obj, np.float64)
    sp = self.scene_dir / f"{name}.npy"
    scene = _load_npy(sp, "trumans", "static scene points float[1, N, 3]")
    if scene.ndim == 2:
      scene = scene[None]
    _check_shape(scene, sp, "scene points", (1, None, 3), "(1, N, 3) (or (N, 3))")
    _check_finite(scene, sp, "scene points")
    joints, obj = _same_length([(joints, jp), (obj, op)], self.truncate_to_shortest, f"trumans {name!r}")
    if scene.shape[1] > 0 and abs(float(scene[..., 1].min())) <= self.floor_atol:
      joints = joints + np.array([0.0, TRUMANS_FLOOR_SHIFT_M, 0.0])
      if self.shift_objects:
        obj = obj + np.array([0.0, TRUMANS_FLOOR_SHIFT_M, 0.0])
    joints = joints.astype(np.float32)
    obj = obj.astype(np.float32)
    scene = np.asarray(scene[0], np.float32)
    objects = (Entity(obj, None, "object"),) if obj.shape[1] > 0 else ()
    scenes = (Entity(scene, None, "scene"),) if scene.shape[0] > 0 else ()
    contact = self._contact(joints, obj)
    sample = Sample(joints=joints, text=trumans_caption(name), task=self.task, dataset=self.dataset_class,
                    name=str(name), objects=objects, scenes=scenes,
                    goal=joints[-1, skeleton.PELVIS].copy(), contact=contact)
    return sample, jp


READERS: dict[str, type[OfficialReader]] = {
    "manip": ManipReader, "behave": BehaveReader, "ntu": NTUReader, "chi3d": Chi3dReader,
    "trumans": TrumansReader}


def make_reader(dataset_class: str, data_root: str | os.PathLike | None = None, split: str = "train",
                **options) -> OfficialReader:
  """The reader of one dataset class (options: see each reader's docstring)."""
  return READERS[_check_class(dataset_class)](data_root, split, **options)


def read_samples(dataset_class: str, data_root: str | os.PathLike | None = None, split: str = "train", *,
                 names: Iterable[str | int] | None = None, **options) -> Iterator[Sample]:
  """Yields the split's Samples (or only `names`, read without the split's length check)."""
  reader = make_reader(dataset_class, data_root, split, **options)
  if names is None:
    yield from reader
  else:
    for n in names:
      yield reader.read(n)
