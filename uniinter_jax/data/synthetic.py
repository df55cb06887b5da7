"""A procedural, seeded synthetic interaction benchmark (numpy only).

The default data source for training tiny models on CPU. Each sample is a
whole sequence in world metres (y up, 30 fps) produced by forward kinematics
of the SMPL-22 rest skeleton (constant bone lengths), a walk cycle along a
floor path, and simple two-bone arm IK for reaching, carrying and hand
contact. Tasks:

- "hoi": walk to a box / stick / chair-like object, pick it up, carry it;
- "hhi": a partner acts (offers a hand, beckons, approaches, walks past) and
  the subject responds; the partner's body is `humans[0]`;
- "hsi": walk around 1-3 furniture boxes to a floor goal and stop;
- "compound": carry an object towards a partner standing inside a scene.

Multimodal probes (`PROBES`, the "probe" split): conditions whose ground truth has two
modes with known probabilities, the same text and the same UIV for every mode:

- hsi: an obstacle straight ahead, passed on the subject's left or right (1/2, 1/2);
- hoi: a long table in front; the subject side-steps to its left or right and touches its
  top with that hand (1/2, 1/2);
- hhi: the partner pushes; the subject steps back or steps aside to its left (1/2, 1/2).

Every mode diverges from the first frame on, and the condition (the scene, object or
partner, and the first-frame pelvis that frames the grid) is the same for every mode, so
no window of the sequence gives the mode away. In the train and test splits a fraction
`PROBE_FRACTION` of the groups of len(modes) consecutive samples (2j, 2j + 1) are one probe
condition shown once in every mode, in a random order (a separate random stream, so the other
samples are unchanged): the data itself then holds the condition's modes at their (equal)
probabilities, as a multimodal conditional should, instead of one arbitrary mode per
condition that a model can only memorise. The probe split holds the probe conditions only
(`probe_modes(config, task, i)` gives every mode of condition i, `ds[i]` one mode drawn at
its probability; `split_probe_conditions(config, task, split)` every mode of a split's probe
conditions, the train split's included). The rules that tell the modes apart from
joints are in `uniinter_jax.eval.probes`.

Contact labels: HOI/compound `contact` is "wrist within 0.10 m of an object
point"; HHI `contact` is "wrist within 0.08 m of a partner body point".

Sample i of (split, task) is a pure function of
`np.random.SeedSequence([seed, split_id, task_id, i])`: random access,
deterministic, train and test disjoint.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from uniinter_jax import contact
from uniinter_jax import skeleton as sk
from uniinter_jax.body.surrogate import body_points
from uniinter_jax.data import _motion as mo
from uniinter_jax.data.sample import TASKS, Entity, Sample

SPLITS = {"train": 0, "test": 1, "probe": 2}
_TASK_IDS = {t: i for i, t in enumerate(TASKS)}


@dataclasses.dataclass(frozen=True)
class SyntheticConfig:
  """Synthetic benchmark settings.

  sequences_per_task: samples per task; None = 64 for train, 16 for test.
  num_frames: T (>= 40) frames per sequence at 30 fps.
  points_per_entity: (object, human, scene) points per entity: object
    surface, partner/subject body surrogate, static scene surface; an int
    sets all three.
  seed: non-negative master seed.
  tasks: which tasks exist (subset of `sample.TASKS`).
  """
  sequences_per_task: int | None = None
  num_frames: int = 60
  points_per_entity: tuple[int, int, int] = (256, 512, 1024)
  seed: int = 0
  tasks: tuple[str, ...] = TASKS

  def __post_init__(self):
    if self.sequences_per_task is not None and (
        not isinstance(self.sequences_per_task, (int, np.integer)) or self.sequences_per_task < 1):
      raise ValueError(f"sequences_per_task: expected a positive int or None, got {self.sequences_per_task!r}")
    if not isinstance(self.num_frames, (int, np.integer)) or self.num_frames < 40:
      raise ValueError(f"num_frames: expected an int >= 40, got {self.num_frames!r}")
    ppe = self.points_per_entity
    if isinstance(ppe, (int, np.integer)):
      ppe = (int(ppe),) * 3
    try:
      ppe = tuple(ppe)
    except TypeError:
      ppe = ()
    if len(ppe) != 3 or not all(isinstance(v, (int, np.integer)) and v >= 8 for v in ppe):
      raise ValueError(f"points_per_entity: expected an int or 3 ints >= 8, got {self.points_per_entity!r}")
    object.__setattr__(self, "points_per_entity", tuple(int(v) for v in ppe))
    if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
      raise ValueError(f"seed: expected a non-negative int, got {self.seed!r}")
    tasks = tuple(self.tasks)
    if not tasks or any(t not in TASKS for t in tasks) or len(set(tasks)) != len(tasks):
      raise ValueError(f"tasks: expected distinct names from {TASKS}, got {self.tasks!r}")

  @property
  def object_points(self) -> int:
    return self.points_per_entity[0]

  @property
  def human_points(self) -> int:
    return self.points_per_entity[1]

  @property
  def scene_points(self) -> int:
    return self.points_per_entity[2]

  def num_sequences(self, split: str) -> int:
    if self.sequences_per_task is not None:
      return int(self.sequences_per_task)
    return 64 if split == "train" else 16


@dataclasses.dataclass(frozen=True)
class ProbeSpec:
  """A multimodal probe: mode names and their probabilities (summing to 1)."""
  modes: tuple[str, ...]
  probs: tuple[float, ...]

  def __post_init__(self):
    if len(self.modes) != len(self.probs) or len(self.modes) < 2:
      raise ValueError(f"ProbeSpec: expected >= 2 modes with one probability each, got {self.modes}, {self.probs}")
    if not np.allclose(self.probs, 1.0 / len(self.probs)):
      # the train / test splits realise the probabilities by showing a condition once per mode
      raise ValueError(f"ProbeSpec: probs must be equal (1 / {len(self.probs)} each), got {self.probs}")


PROBES = {
    "hsi": ProbeSpec(("left", "right"), (0.5, 0.5)),
    "hoi": ProbeSpec(("left_hand", "right_hand"), (0.5, 0.5)),
    "hhi": ProbeSpec(("step_back", "step_aside"), (0.5, 0.5)),
}
PROBE_FRACTION = 0.25  # of the train / test samples of a task with a probe


class SyntheticDataset:
  """Random-access synthetic samples of one task and split (memoised).

  `ds[i]` -> `Sample` (validated); `len(ds)` = config.num_sequences(split).
  """
  dataset = "synthetic"

  def __init__(self, config: SyntheticConfig | None = None, split: str = "train", task: str = "hoi"):
    config = SyntheticConfig() if config is None else config
    if split not in SPLITS:
      raise ValueError(f"split: expected one of {tuple(SPLITS)}, got {split!r}")
    if task not in config.tasks:
      raise ValueError(f"task: expected one of {config.tasks}, got {task!r}")
    self.config, self.split, self.task = config, split, task
    self._cache: dict[int, Sample] = {}

  def __len__(self) -> int:
    return self.config.num_sequences(self.split)

  def __getitem__(self, i: int) -> Sample:
    i = int(i)
    if i < 0:
      i += len(self)
    if not 0 <= i < len(self):
      raise IndexError(f"index {i} out of range for {len(self)} samples")
    if i not in self._cache:
      probe = self._probe(i)
      if probe is not None:
        ss, mode = probe
        s = _PROBE_GENERATORS[self.task](np.random.default_rng(ss), self.config, mode)
      else:
        ss = np.random.SeedSequence([int(self.config.seed), SPLITS[self.split], _TASK_IDS[self.task], i])
        s = _GENERATORS[self.task](np.random.default_rng(ss), self.config)
      self._cache[i] = dataclasses.replace(s, name=f"{self.task}_{self.split}_{i:05d}").validate()
    return self._cache[i]

  def _probe(self, i: int):
    """(the probe condition's SeedSequence, mode index) of sample i, or None (not a probe)."""
    if self.task not in PROBES:
      return None
    spec, head = PROBES[self.task], [int(self.config.seed), SPLITS[self.split], _TASK_IDS[self.task]]
    if self.split == "probe":  # condition i, one mode drawn at its probability
      coin = np.random.default_rng(np.random.SeedSequence(head + [int(i), 1]))
      return np.random.SeedSequence(head + [int(i)]), int(coin.choice(len(spec.modes), p=spec.probs))
    n = len(spec.modes)
    g = int(i) // n  # samples g n .. g n + n - 1: one condition, every mode once
    coin = np.random.default_rng(np.random.SeedSequence(head + [g, 2]))
    if (g + 1) * n > len(self) or not coin.uniform() < PROBE_FRACTION:
      return None
    return np.random.SeedSequence(head + [g, 3]), int(coin.permutation(n)[int(i) % n])

  def hsi_episode(self, i: int) -> HsiEpisode:
    """The walk of HSI sample i (`hsi_episode`): its joints, path, furniture, goal and the
    walker's hidden draws. Not for a probe condition (`probe_mode(i)` is not None)."""
    if self.task != "hsi":
      raise ValueError(f"hsi_episode: the dataset's task is {self.task!r}, expected 'hsi'")
    i = int(i)
    if not 0 <= i < len(self):
      raise IndexError(f"index {i} out of range for {len(self)} samples")
    if self._probe(i) is not None:
      raise ValueError(f"hsi_episode: sample {i} of the {self.split} split is a probe condition, not a walk "
                       f"of the HSI generator")
    ss = np.random.SeedSequence([int(self.config.seed), SPLITS[self.split], _TASK_IDS[self.task], i])
    return hsi_episode(np.random.default_rng(ss), self.config)

  def probe_mode(self, i: int) -> int | None:
    """The mode index of sample i when it is a probe condition, else None."""
    probe = self._probe(int(i))
    return None if probe is None else probe[1]

  def __iter__(self):
    for i in range(len(self)):
      yield self[i]


def probe_modes(config: SyntheticConfig | None, task: str, i: int) -> tuple[Sample, ...]:
  """Every mode of probe condition i of `task` (the probe split's condition i), in the order
  of `PROBES[task].modes`: the same text and entities, different motions."""
  config = SyntheticConfig() if config is None else config
  if task not in PROBES:
    raise ValueError(f"task: expected one of {tuple(PROBES)} (the tasks with a probe), got {task!r}")
  ss = np.random.SeedSequence([int(config.seed), SPLITS["probe"], _TASK_IDS[task], int(i)])
  return tuple(dataclasses.replace(_PROBE_GENERATORS[task](np.random.default_rng(ss), config, m),
                                   name=f"{task}_probe_{int(i):05d}_{name}").validate()
               for m, name in enumerate(PROBES[task].modes))


def split_probe_conditions(config: SyntheticConfig | None, task: str, split: str,
                           limit: int | None = None) -> list[tuple[Sample, ...]]:
  """The probe conditions of `split`, each as every one of its modes (the order of
  `PROBES[task].modes`).

  "probe": conditions 0, 1, ... of the probe split (`probe_modes`), `limit` of them (required).
  "train" / "test": the split's own probe conditions, in index order (at most `limit`). These are the
  groups (n g, ..., n g + n - 1) of n = len(modes) samples that show one condition once in
  every mode, so a model trained on "train" has seen each of its conditions in both modes.
  """
  config = SyntheticConfig() if config is None else config
  if task not in PROBES:
    raise ValueError(f"task: expected one of {tuple(PROBES)} (the tasks with a probe), got {task!r}")
  if split not in SPLITS:
    raise ValueError(f"split: expected one of {tuple(SPLITS)}, got {split!r}")
  if split == "probe":
    if limit is None or int(limit) < 1:
      raise ValueError(f"limit: the probe split needs a number of conditions >= 1, got {limit!r}")
    return [probe_modes(config, task, i) for i in range(int(limit))]
  ds = SyntheticDataset(config, split, task)
  spec, out = PROBES[task], []
  n = len(spec.modes)
  for g in range(len(ds) // n):
    if limit is not None and len(out) >= int(limit):
      break
    probe = ds._probe(g * n)  # (the stream every sample of group g is drawn from, its mode)
    if probe is None:
      continue
    out.append(tuple(dataclasses.replace(_PROBE_GENERATORS[task](np.random.default_rng(probe[0]), config, m),
                                         name=f"{task}_{split}_probe_group{g:05d}_{name}").validate()
                     for m, name in enumerate(spec.modes)))
  return out


def make_datasets(config: SyntheticConfig | None = None, split: str = "train") -> dict[str, SyntheticDataset]:
  """One `SyntheticDataset` per task of `config` (default config when None)."""
  config = SyntheticConfig() if config is None else config
  return {t: SyntheticDataset(config, split, t) for t in config.tasks}


# --------------------------------------------------------------------------- objects and scenes

def _mesh_points(mesh: trimesh.Trimesh, n: int, rng: np.random.Generator) -> np.ndarray:
  pts = mesh.sample(int(n), seed=int(rng.integers(2 ** 31 - 1)))
  return np.asarray(pts, np.float64)


def _box_mesh(extents, center) -> trimesh.Trimesh:
  return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))


def _make_object(rng: np.random.Generator, n: int):
  """A random object in its local frame (floor y = 0, +z = away from the subject).

  Returns (name, points f64[n, 3], half_depth, grasp_ys, grasp_z): grasp_ys
  are candidate grasp heights, preferred first.
  """
  kind = rng.choice(["box", "stick", "chair"])
  if kind == "box":
    w, h, d = rng.uniform(0.3, 0.5), rng.uniform(0.45, 0.7), rng.uniform(0.25, 0.45)
    mesh = _box_mesh((w, h, d), (0.0, h / 2, 0.0))
    name = "box" if h < 0.6 else "largebox"
    gy, gz, half_d = (h - 0.1, h - 0.06, h - 0.03), 0.0, d / 2
  elif kind == "stick":
    r, h = rng.uniform(0.02, 0.035), rng.uniform(1.0, 1.3)
    mesh = trimesh.creation.cylinder(radius=r, height=h, sections=16)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    mesh.apply_translation((0.0, h / 2, 0.0))
    name, gy, gz, half_d = "stick", (0.8 * h, 0.85 * h, 0.9 * h), 0.0, r
  else:
    s = rng.uniform(0.4, 0.5)
    seat = _box_mesh((s, 0.08, s), (0.0, 0.41, 0.0))
    legs = [_box_mesh((0.05, 0.37, 0.05), (x * (s / 2 - 0.025), 0.185, z * (s / 2 - 0.025)))
            for x in (-1, 1) for z in (-1, 1)]
    back = _box_mesh((s, 0.45, 0.05), (0.0, 0.675, -(s / 2 - 0.025)))  # backrest towards the subject
    mesh = trimesh.util.concatenate([seat, back] + legs)
    name, gy, gz, half_d = "chair", (0.8, 0.85, 0.88), -(s / 2 - 0.025), s / 2
  return str(name), _mesh_points(mesh, n, rng), half_d, gy, gz


def _furniture(rng: np.random.Generator):
  """(name, extents (w, h, d)) of a table / chair / bed-sized box."""
  kind = rng.choice(["table", "chair", "bed"], p=[0.45, 0.35, 0.2])
  if kind == "table":
    return "table", (rng.uniform(0.6, 1.0), rng.uniform(0.7, 0.78), rng.uniform(0.5, 0.8))
  if kind == "chair":
    return "chair", (rng.uniform(0.4, 0.5), rng.uniform(0.42, 0.5), rng.uniform(0.4, 0.5))
  return "bed", (rng.uniform(0.9, 1.2), rng.uniform(0.4, 0.55), rng.uniform(1.4, 1.7))


@dataclasses.dataclass
class _Box:
  """An axis-aligned floor box: centre (x, z), half sizes (hx, hz), height, name."""
  cx: float
  cz: float
  hx: float
  hz: float
  h: float
  name: str

  def fits(self, center_xz, radius: float = 2.3) -> bool:
    """Whether all four footprint corners lie within `radius` of center_xz."""
    corners = np.array([[self.cx + sx * self.hx, self.cz + sz * self.hz] for sx in (-1, 1) for sz in (-1, 1)])
    return bool(np.linalg.norm(corners - np.asarray(center_xz), axis=-1).max() <= radius)

  def contains(self, xz: np.ndarray, margin: float = 0.0) -> np.ndarray:
    xz = np.asarray(xz)
    return ((np.abs(xz[..., 0] - self.cx) < self.hx + margin) &
            (np.abs(xz[..., 1] - self.cz) < self.hz + margin))


def _scene_points(boxes: list[_Box], n: int, rng: np.random.Generator) -> np.ndarray:
  """Static f32[n, 3] surface points of the boxes (area-weighted; no floor)."""
  meshes = [_box_mesh((2 * b.hx, b.h, 2 * b.hz), (b.cx, b.h / 2, b.cz)) for b in boxes]
  return _mesh_points(trimesh.util.concatenate(meshes), n, rng).astype(np.float32)


# --------------------------------------------------------------------------- shared helpers

def _subject_start(rng):
  """Random start (x, z) and yaw of the subject."""
  return rng.uniform(-1.0, 1.0, 2), float(rng.uniform(-np.pi, np.pi))


def _contact(joints: np.ndarray, points: np.ndarray, radius: float = 0.10) -> np.ndarray:
  """bool[T, 2] (left, right) wrist within `radius` of any point f[T, N, 3]."""
  return contact.hand_contact(joints, points, threshold=radius)


def _world(xz, yaw, local):
  """World points f64[..., 3] of body/object-local points at floor pose (xz, yaw)."""
  R = mo.rot_y(yaw)
  out = np.einsum("...ij,...j->...i", R, local)
  xz = np.asarray(xz, np.float64)
  while xz.ndim < out.ndim:
    xz = xz[..., None, :]
  out[..., 0] += xz[..., 0]
  out[..., 2] += xz[..., 1]
  return out


def _grasp_pose(scale: float, half_w_targets, gys, half_d: float, gz: float):
  """Chooses squat/bend angles, stand-off distance and grasp height for a two-hand grasp.

  Args:
    scale: subject scale; half_w_targets: half the wrist separation (metres);
    gys: candidate grasp heights (metres, preferred first); half_d: the
    object's half depth; gz: the grasp's offset along the object's depth axis.
  Returns:
    (alpha, beta, z_obj, gy): squat and bend angles (radians), the object
    centre's distance ahead of the pelvis (metres, body frame) and the grasp height.
  """
  grid = np.array([(al, be) for al in (0.0, 0.2, 0.4, 0.55, 0.7, 0.85, 1.0, 1.15, 1.3)
                   for be in (0.0, 0.2, 0.4, 0.6, 0.8, 0.95, 1.1, 1.25, 1.4)])
  poses = mo.forward_kinematics(mo.Plan.standing(len(grid), (0.0, 0.0), 0.0), scale, grid[:, 0], grid[:, 1])
  front = np.maximum(poses[:, [sk.LEFT_KNEE, sk.RIGHT_KNEE, sk.LEFT_FOOT, sk.RIGHT_FOOT], 2].max(-1), 0.25)
  z_obj = front + half_d + 0.10
  arm = np.linalg.norm(poses[0, sk.LEFT_ELBOW] - poses[0, sk.LEFT_SHOULDER]) + np.linalg.norm(
      poses[0, sk.LEFT_WRIST] - poses[0, sk.LEFT_ELBOW])
  best, best_excess = None, None
  for k, gy in enumerate(gys):
    excess = np.zeros(len(grid))
    for side, sj in ((1.0, sk.LEFT_SHOULDER), (-1.0, sk.RIGHT_SHOULDER)):
      tgt = np.stack([np.full(len(grid), side * half_w_targets), np.full(len(grid), gy), z_obj + gz], -1)
      excess = np.maximum(excess, np.linalg.norm(tgt - poses[:, sj], axis=-1) - 0.95 * arm)
    cost = grid.sum(-1) + 1.5 * k
    for i in np.nonzero(excess < 0)[0]:
      if best is None or cost[i] < best[0]:
        best = (cost[i], i, gy)
    i = int(np.argmin(excess))
    if best_excess is None or excess[i] < best_excess[0]:
      best_excess = (excess[i], i, gy)
  _, i, gy = best if best is not None else best_excess
  return float(grid[i, 0]), float(grid[i, 1]), float(z_obj[i]), float(gy)


def _hold_pose(stand, arm, half_sep, m_local, half_d, stick):
  """Body-frame wrists' midpoint f64[3] for carrying: reachable, clear of torso and knees.

  Args:
    stand: f[22, 3] standing joints (body frame, yaw 0, feet on the floor).
    arm: arm length (metres).
    half_sep: f[3] half the left-minus-right wrist offset (body frame).
    m_local: f[3] grasp midpoint in the object's local frame.
    half_d: the object's half depth; stick: whether it is a thin stick.
  """
  sh_l, sh_r = stand[sk.LEFT_SHOULDER], stand[sk.RIGHT_SHOULDER]
  y_pref = sh_l[1] - 0.38
  ys = np.arange(0.6, 1.6, 0.04)
  zs = np.arange(0.15, 0.75, 0.03)
  Y, Z = np.meshgrid(ys, zs, indexing="ij")
  mid = np.stack([np.zeros_like(Y), Y, Z], -1)
  reach = np.maximum(np.linalg.norm(mid + half_sep - sh_l, axis=-1), np.linalg.norm(mid - half_sep - sh_r, axis=-1))
  ok = (reach < 0.92 * arm) & (Z - half_d - m_local[2] > 0.12) & (Z >= (0.45 if stick else 0.0))
  for clearance in ((0.05,) if stick else (0.5, 0.35, 0.2, 0.05)):
    good = ok & (Y - m_local[1] >= clearance)
    if good.any():
      score = np.where(good, np.abs(Y - y_pref) + 0.5 * Z, np.inf)
      k = np.unravel_index(np.argmin(score), score.shape)
      return mid[k]
  score = reach + 10.0 * np.maximum(0.0, m_local[1] + 0.02 - Y)
  return mid[np.unravel_index(np.argmin(score), score.shape)]


def _snap_grasp(points_local: np.ndarray, side: float, gy: float, gz: float, half_w: float):
  """The object point (local) nearest the desired grasp on one side, plus 2 cm outwards."""
  want = np.array([side * half_w, gy, gz])
  cand = points_local[np.sign(points_local[:, 0]) == side]
  if len(cand) == 0:
    cand = points_local
  p = cand[np.argmin(np.linalg.norm(cand - want, axis=-1))].copy()
  p[0] += side * 0.02
  return p


def _carry(rng, cfg, T, start_xz, yaw0, scale, speed, carry_dir=None, carry_len=None, arrive_frac=0.4):
  """Walk to an object, pick it up, carry it. Returns a dict of arrays and metadata."""
  name, obj_local, half_d, gy, gz = _make_object(rng, cfg.object_points)
  half_w = float(np.abs(obj_local[:, 0]).max())
  alpha, beta, z_obj, gy = _grasp_pose(scale, half_w + 0.02, gy, half_d, gz)
  # path to the stop point (a gentle curve), short enough to leave time to reach, lift and carry
  n_reach, n_lift = (12, 9) if T >= 60 else (9, 7)
  t_want = min(arrive_frac * T, T - n_reach - n_lift - 10)
  d_walk = float(np.clip(speed * (t_want - 8) / mo.FPS, 0.3, 1.4))
  fwd0 = np.array([np.sin(yaw0), np.cos(yaw0)])
  lat0 = np.array([np.cos(yaw0), -np.sin(yaw0)])
  bend = rng.uniform(-0.25, 0.25)
  while True:
    stop = start_xz + fwd0 * d_walk + lat0 * bend * d_walk * 0.8
    mid = start_xz + fwd0 * d_walk * 0.5 + lat0 * bend * d_walk
    plan = mo.Plan.standing(T, start_xz, yaw0)
    t_arr = mo.walk(plan, [start_xz, mid, stop], 0, speed)
    if t_arr + n_reach + n_lift + 6 <= T or d_walk < 0.2:
      break
    d_walk *= 0.8
  yaw_g = float(plan.yaw[t_arr])
  obj_xz = plan.root_xz[t_arr] + z_obj * np.array([np.sin(yaw_g), np.cos(yaw_g)])
  t_reach = t_arr + n_reach
  t_lift = t_reach + n_lift
  # grasp targets (object local) -> world
  g_l = _snap_grasp(obj_local, 1.0, gy, gz, half_w)
  g_r = _snap_grasp(obj_local, -1.0, gy, gz, half_w)
  m_local = 0.5 * (g_l + g_r)
  half_sep = 0.5 * (g_l - g_r)
  # hold pose in the body frame (standing), reachable and clear of the body
  stand = mo.forward_kinematics(mo.Plan.standing(1, (0.0, 0.0), 0.0), scale)[0]
  arm = np.linalg.norm(stand[sk.LEFT_ELBOW] - stand[sk.LEFT_SHOULDER]) + np.linalg.norm(
      stand[sk.LEFT_WRIST] - stand[sk.LEFT_ELBOW])
  hold_mid = _hold_pose(stand, arm, half_sep, m_local, half_d, name == "stick")
  grasp_mid_body = np.array([m_local[0], m_local[1], z_obj + m_local[2]])
  # carry path
  t_go = t_lift + 3
  here = plan.root_xz[t_arr].copy()
  if carry_len is None:
    carry_len = min(1.2, 0.8 * speed * max(T - t_go - 8, 0) / mo.FPS)
  if carry_dir is None:  # any direction that keeps the carried object near the start
    for _ in range(20):
      turn = rng.uniform(-np.pi, np.pi)
      carry_dir = np.array([np.sin(yaw_g + turn), np.cos(yaw_g + turn)])
      if np.linalg.norm(here + (carry_len + 0.5) * carry_dir - start_xz) < 1.6:
        break
    else:
      carry_dir = (start_xz - here) / max(np.linalg.norm(start_xz - here), 1e-6)
  if carry_len > 0.05 and t_go < T - 5:
    # first turn on the spot-ish: a short step, then along carry_dir
    wp = [here, here + 0.15 * np.array([np.sin(yaw_g), np.cos(yaw_g)]) + 0.1 * carry_dir,
          here + carry_len * carry_dir]
    mo.walk(plan, wp, t_go, 0.85 * speed)
  squat = alpha * (mo.ramp(T, t_arr, t_reach) - mo.ramp(T, t_reach, t_lift))
  bendv = beta * (mo.ramp(T, t_arr, t_reach) - mo.ramp(T, t_reach, t_lift))
  joints = mo.forward_kinematics(plan, scale, squat, bendv)
  # object pose per frame: static until grasp, then rigid with the wrists' midpoint
  u_lift = mo.ramp(T, t_reach, t_lift)
  mid_body = (1 - u_lift)[:, None] * grasp_mid_body + u_lift[:, None] * hold_mid
  mid_world = _world(plan.root_xz, plan.yaw, mid_body)
  # height of the grasp mid is absolute (floor relative), not pelvis relative
  mid_world[:, 1] = mid_body[:, 1]
  yaw_obj = np.where(np.arange(T) < t_reach, yaw_g, plan.yaw)
  obj_pts = _world(obj_xz[None].repeat(T, 0), np.full(T, yaw_g)[:, None], obj_local[None])
  carry = np.arange(T) >= t_reach
  moving = _world(np.zeros((T, 2)), yaw_obj[:, None], (obj_local - m_local)[None]) + mid_world[:, None]
  obj_pts[carry] = moving[carry]
  hs = _world(np.zeros((T, 2)), yaw_obj, np.broadcast_to(half_sep, (T, 3)))
  w_reach = mo.ramp(T, t_arr, t_reach)
  tgt_l = np.where(carry[:, None], mid_world + hs, _world(obj_xz, yaw_g, g_l)[None])
  tgt_r = np.where(carry[:, None], mid_world - hs, _world(obj_xz, yaw_g, g_r)[None])
  joints = mo.arm_ik(joints, 0, tgt_l, w_reach, plan.yaw)
  joints = mo.arm_ik(joints, 1, tgt_r, w_reach, plan.yaw)
  return dict(joints=joints, plan=plan, name=name, obj=obj_pts, t_arrive=t_arr, t_grasp=t_reach,
              obj_xz0=obj_xz)


def _subject_scale_speed(rng):
  return float(rng.uniform(0.9, 1.1)), float(rng.uniform(1.0, 1.3))


# --------------------------------------------------------------------------- tasks

def _gen_hoi(rng: np.random.Generator, cfg: SyntheticConfig) -> Sample:
  T = cfg.num_frames
  scale, speed = _subject_scale_speed(rng)
  start, yaw0 = _subject_start(rng)
  c = _carry(rng, cfg, T, start, yaw0, scale, speed)
  obj = c["obj"].astype(np.float32)
  text = f"a person walks to the {c['name']}, picks it up and carries it"
  return Sample(joints=c["joints"].astype(np.float32), text=text, task="hoi", dataset="synthetic",
                name="", objects=(Entity(obj, name=c["name"]),), contact=_contact(c["joints"], obj))


def _gen_hhi(rng: np.random.Generator, cfg: SyntheticConfig) -> Sample:
  T = cfg.num_frames
  scale, speed = _subject_scale_speed(rng)
  p_scale, p_speed = _subject_scale_speed(rng)
  start, yaw0 = _subject_start(rng)
  fwd = np.array([np.sin(yaw0), np.cos(yaw0)])
  lat = np.array([np.cos(yaw0), -np.sin(yaw0)])
  action = rng.choice(["shake hands", "beckon", "approach", "walk past"])
  sub = mo.Plan.standing(T, start, yaw0)
  par_yaw = yaw0 + np.pi
  targets_s, targets_p = {}, {}
  if action == "shake hands":
    gap = rng.uniform(0.6, 0.68) * 0.5 * (scale + p_scale)
    d_par = rng.uniform(0.0, 0.4)
    d_sub = min(1.2, speed * (T - 28) / mo.FPS, 1.9 - gap - d_par)
    par_start = start + fwd * (d_sub + gap + d_par) + lat * rng.uniform(-0.3, 0.3)
    par = mo.Plan.standing(T, par_start, par_yaw)
    par_end = par_start - fwd * d_par
    if d_par > 0.05:
      mo.walk(par, [par_start, par_end], 0, p_speed * 0.8)
    sub_end = par_end - fwd * gap
    t_a = mo.walk(sub, [start, 0.5 * (start + sub_end) + lat * rng.uniform(-0.1, 0.1), sub_end], 0, speed)
    meet_xz = 0.5 * (sub_end + par_end)
    h = 1.1 * 0.5 * (scale + p_scale)
    shake = 0.03 * np.sin(np.arange(T) * 2 * np.pi / 12.0) * mo.ramp(T, t_a + 12, t_a + 14)
    meet = np.stack([np.full(T, meet_xz[0]), h + shake, np.full(T, meet_xz[1])], 1)
    d3 = np.array([fwd[0], 0.0, fwd[1]])
    w = mo.ramp(T, t_a - 8, t_a + 8)
    targets_s[1] = (meet - 0.035 * d3, w)
    targets_p[1] = (meet + 0.035 * d3, w)
    text = "two people walk up to each other and shake hands"
  elif action == "beckon":
    # the partner stands ahead and waves the subject over with its raised right hand; the subject
    # walks up to it and stops (evaluator v5 / benchmark v5: this replaced v4's non-probe push,
    # whose partner motion and caption were the HHI probe's, with one mode only)
    t0 = int(rng.integers(4, 10))
    stop = rng.uniform(0.8, 1.0)
    d_sub = min(rng.uniform(0.6, 0.9), speed * (T - t0 - 5) / mo.FPS)
    par_start = start + fwd * (stop + d_sub) + lat * rng.uniform(-0.2, 0.2)
    par = mo.Plan.standing(T, par_start, par_yaw)
    t_a = mo.walk(sub, [start, par_start - fwd * stop], t0, speed)
    t = np.arange(T)
    loc = np.stack([-0.3 * p_scale + 0.1 * np.sin(t * 2 * np.pi / 12.0), np.full(T, 1.6 * p_scale),
                    np.full(T, 0.15)], 1)
    targets_p[1] = (_world(par.root_xz, par.yaw, loc), mo.ramp(T, 0, 5) * (1 - mo.ramp(T, t_a - 4, t_a + 4)))
    text = "a person beckons and the other walks over to them"
  elif action == "approach":
    stop = rng.uniform(0.9, 1.2)
    d_par = min(1.3, p_speed * (T - 25) / mo.FPS, 1.9 - stop)
    par_start = start + fwd * (stop + d_par) + lat * rng.uniform(-0.4, 0.4)
    par = mo.Plan.standing(T, par_start, par_yaw)
    t_a = mo.walk(par, [par_start, start + fwd * stop], 0, p_speed)
    t = np.arange(T)
    loc = np.stack([-0.35 * scale + 0.08 * np.sin(t * 2 * np.pi / 15.0), np.full(T, 1.75 * scale),
                    np.full(T, 0.1)], 1)
    targets_s[1] = (_world(sub.root_xz, sub.yaw, loc), mo.ramp(T, t_a - 15, t_a - 3))
    text = "a person approaches and the other waves at them"
  else:  # walk past
    side = rng.choice([-1.0, 1.0])
    off = rng.uniform(0.8, 1.0)
    d_par = min(2.4, p_speed * (T - 6) / mo.FPS)
    par_start = start + fwd * (0.6 * d_par) + lat * side * off
    par = mo.Plan.standing(T, par_start, par_yaw)
    mo.walk(par, [par_start, par_start - fwd * d_par], 0, p_speed)
    d_sub = min(1.2, speed * (T - 10) / mo.FPS)
    mo.walk(sub, [start, start + fwd * d_sub * 0.5 - lat * side * 0.15, start + fwd * d_sub], 0, speed)
    text = "two people walk past each other"
  joints = mo.forward_kinematics(sub, scale)
  pj = mo.forward_kinematics(par, p_scale)
  for side, (tg, w) in targets_s.items():
    joints = mo.arm_ik(joints, side, tg, w, sub.yaw)
  for side, (tg, w) in targets_p.items():
    pj = mo.arm_ik(pj, side, tg, w, par.yaw)
  partner = body_points(pj, cfg.human_points, rng)
  subject_body = body_points(joints, cfg.human_points, rng)
  return Sample(joints=joints.astype(np.float32), text=text, task="hhi", dataset="synthetic", name="",
                humans=(Entity(partner, name="partner"),), partner_joints=pj.astype(np.float32),
                subject_body=subject_body, contact=_contact(joints, partner, 0.08), body_source="surrogate")


def _detour_path(start, goal, boxes, margin=0.35):
  """Waypoints f[K, 2] from start to goal around the boxes' footprints, or None."""
  cands = [[start, goal]]
  d = goal - start
  n = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
  for b in boxes:
    c = np.array([b.cx, b.cz])
    r = np.hypot(b.hx, b.hz) + margin
    for side in (1.0, -1.0):  # pass beside the box, on either side of the straight line
      cands.append([start, c + n * side * r, goal])
  best = None
  for wps in cands:
    dense = mo.smooth_polyline(np.asarray(wps))
    if any(b.contains(dense, 0.22).any() for b in boxes):
      continue
    L = mo.path_length(np.asarray(wps))
    if best is None or L < best[0]:
      best = (L, wps)
  return None if best is None else best[1]


@dataclasses.dataclass(frozen=True)
class HsiEpisode:
  """The walk of one HSI sequence (`hsi_episode`), before its scene's points are drawn.

  joints: f64[T, 22, 3] the subject's joints, world metres (the sample's, in float64).
  root_xz: f64[T, 2] the pelvis's floor path; yaw: f64[T] its heading (radians; the subject
    faces (sin yaw, cos yaw) in the (x, z) floor plane).
  boxes: the furniture, each with centre (cx, cz), half sizes (hx, hz), height h and name.
  goal: f64[2] the floor goal (x, z). detour: whether the path bends around a box (the
    caption then says "walks around"). speed (m/s) and scale (bone scale): the walker's own
    draws, which no part of the condition shows.
  """
  joints: np.ndarray
  root_xz: np.ndarray
  yaw: np.ndarray
  boxes: tuple
  goal: np.ndarray
  detour: bool
  speed: float
  scale: float


def hsi_episode(rng: np.random.Generator, cfg: SyntheticConfig) -> HsiEpisode:
  """The walk of an HSI sample: the draws of `SyntheticDataset(cfg, split, "hsi")[i]` up to
  its scene's points, from the same stream (so `ds.hsi_episode(i)` is sample i's walk)."""
  T = cfg.num_frames
  scale, speed = _subject_scale_speed(rng)
  start, yaw0 = _subject_start(rng)
  max_len = speed * (T - 18) / mo.FPS
  fwd = np.array([np.sin(yaw0), np.cos(yaw0)])
  lat = np.array([np.cos(yaw0), -np.sin(yaw0)])
  path = None
  for attempt in range(60):
    n_box = int(rng.integers(1, 4))
    dist = rng.uniform(0.6, 0.95) * min(max_len, 2.0)
    goal = start + fwd * dist + lat * rng.uniform(-0.3, 0.3) * dist
    boxes = []
    for k in range(n_box):
      name, (w, h, d) = _furniture(rng)
      if k == 0 and attempt < 40:  # the first piece stands in the way
        c = start + (goal - start) * rng.uniform(0.4, 0.6) + lat * rng.uniform(-0.15, 0.15)
      else:
        c = start + fwd * rng.uniform(-0.5, dist + 0.5) + lat * rng.choice([-1, 1]) * rng.uniform(0.7, 1.5)
      if rng.uniform() < 0.5:
        w, d = d, w
      b = _Box(float(c[0]), float(c[1]), w / 2, d / 2, h, name)
      if not b.fits(start) or b.contains(start, 0.4) or b.contains(goal, 0.4) or any(
          abs(b.cx - o.cx) < b.hx + o.hx + 0.05 and abs(b.cz - o.cz) < b.hz + o.hz + 0.05 for o in boxes):
        continue
      boxes.append(b)
    if not boxes:
      continue
    path = _detour_path(start, goal, boxes)
    if path is not None and mo.path_length(np.asarray(path)) <= max_len:
      break
    path = None
  if path is None:  # fallback: a single box well to the side
    goal = start + fwd * 1.2
    boxes = [_Box(float(start[0] + lat[0] * 1.2), float(start[1] + lat[1] * 1.2), 0.3, 0.3, 0.75, "table")]
    path = [start, goal]
  plan = mo.Plan.standing(T, start, yaw0)
  mo.walk(plan, [np.asarray(p) for p in path], 0, speed)
  joints = mo.forward_kinematics(plan, scale)
  return HsiEpisode(joints=joints, root_xz=plan.root_xz.copy(), yaw=plan.yaw.copy(), boxes=tuple(boxes),
                    goal=np.asarray(goal, np.float64), detour=len(path) > 2, speed=speed, scale=scale)


def _gen_hsi(rng: np.random.Generator, cfg: SyntheticConfig) -> Sample:
  ep = hsi_episode(rng, cfg)
  scene = _scene_points(list(ep.boxes), cfg.scene_points, rng)
  if ep.detour:
    text = f"a person walks around the {ep.boxes[0].name} to a spot beyond it and stops"
  else:
    text = f"a person walks past the {ep.boxes[0].name} to a spot on the floor and stops"
  goal3 = np.array([ep.goal[0], 0.0, ep.goal[1]], np.float32)
  return Sample(joints=ep.joints.astype(np.float32), text=text, task="hsi", dataset="synthetic", name="",
                scenes=(Entity(scene, name="scene"),), goal=goal3)


def _gen_compound(rng: np.random.Generator, cfg: SyntheticConfig) -> Sample:
  T = cfg.num_frames
  scale, speed = _subject_scale_speed(rng)
  p_scale, _ = _subject_scale_speed(rng)
  start, yaw0 = _subject_start(rng)
  c = _carry(rng, cfg, T, start, yaw0, scale, speed, arrive_frac=0.35)
  plan = c["plan"]
  end = plan.root_xz[-1]
  yaw_end = float(plan.yaw[-1])
  fwd_end = np.array([np.sin(yaw_end), np.cos(yaw_end)])
  par_xz = end + fwd_end * rng.uniform(0.8, 1.0)
  if np.linalg.norm(par_xz - start) > 2.0:  # keep the partner inside the grid
    par_xz = end + fwd_end * 0.7
  par = mo.Plan.standing(T, par_xz, yaw_end + np.pi)
  pj = mo.forward_kinematics(par, p_scale)
  # the partner holds out both hands towards the arriving object
  w = mo.ramp(T, T * 0.5, T * 0.8)
  for side, off in ((0, 0.18), (1, -0.18)):
    loc = np.broadcast_to(np.array([off * p_scale, 1.0 * p_scale, 0.4 * p_scale]), (T, 3))
    pj = mo.arm_ik(pj, side, _world(par.root_xz, par.yaw, loc), w, par.yaw)
  # scene boxes beside the route, clear of every pelvis position and the partner
  route = np.concatenate([plan.root_xz, par_xz[None]], 0)
  lat = np.array([np.cos(yaw0), -np.sin(yaw0)])
  boxes = []
  for _ in range(40):
    if len(boxes) >= int(rng.integers(1, 3)) and boxes:
      break
    name, (bw, bh, bd) = _furniture(rng)
    if name == "bed":
      continue
    anchor = route[int(rng.integers(len(route)))]
    cxz = anchor + lat * rng.choice([-1, 1]) * rng.uniform(0.8, 1.3)
    b = _Box(float(cxz[0]), float(cxz[1]), bw / 2, bd / 2, bh, name)
    if not b.fits(start) or b.contains(route, 0.45).any() or b.contains(c["obj_xz0"], 0.6):
      continue
    if any(abs(b.cx - o.cx) < b.hx + o.hx and abs(b.cz - o.cz) < b.hz + o.hz for o in boxes):
      continue
    boxes.append(b)
  if not boxes:
    back = start - np.array([np.sin(yaw0), np.cos(yaw0)]) * 1.0
    boxes = [_Box(float(back[0]), float(back[1]), 0.3, 0.25, 0.75, "table")]
  scene = _scene_points(boxes, cfg.scene_points, rng)
  obj = c["obj"].astype(np.float32)
  joints = c["joints"]
  text = f"a person picks up the {c['name']} and carries it past the {boxes[0].name} to another person"
  return Sample(joints=joints.astype(np.float32), text=text, task="compound", dataset="synthetic", name="",
                humans=(Entity(body_points(pj, cfg.human_points, rng), name="partner"),),
                objects=(Entity(obj, name=c["name"]),), scenes=(Entity(scene, name="scene"),),
                partner_joints=pj.astype(np.float32), subject_body=body_points(joints, cfg.human_points, rng),
                contact=_contact(joints, obj), body_source="surrogate")


# --------------------------------------------------------------------------- probes

def _probe_hsi(rng: np.random.Generator, cfg: SyntheticConfig, mode: int) -> Sample:
  """An obstacle centred on the way to the goal, passed on the left (mode 0) or right (1)."""
  T = cfg.num_frames
  scale, speed = _subject_scale_speed(rng)
  start, yaw0 = _subject_start(rng)
  fwd = np.array([np.sin(yaw0), np.cos(yaw0)])
  left = np.array([np.cos(yaw0), -np.sin(yaw0)])  # the subject's left (+x when facing +z)
  name, (w, h, d) = str(rng.choice(["table", "chair"])), (rng.uniform(0.4, 0.6), rng.uniform(0.45, 0.75),
                                                          rng.uniform(0.3, 0.45))
  ahead = rng.uniform(0.5, 0.6)
  c = start + fwd * (ahead + d / 2)
  # square footprint, axis-aligned in the subject's frame: equal detours on both sides
  box = _Box(float(c[0]), float(c[1]), max(w, d) / 2, max(w, d) / 2, h, name)
  goal = start + fwd * rng.uniform(1.45, 1.6)
  side = 1.0 if mode == 0 else -1.0
  r = max(w, d) / 2 + 0.45
  plan = mo.Plan.standing(T, start, yaw0)
  # frame 0 stands facing the obstacle in both modes (benchmark v6): a window's first frame then
  # tells nothing of the mode, also where it sets the grid's heading (`canonical_heading`)
  mo.walk(plan, [start, start + fwd * 0.25 + left * side * 0.2 * r, c + left * side * r, goal], 1, speed)
  joints = mo.forward_kinematics(plan, scale)
  scene = _scene_points([box], cfg.scene_points, rng)
  goal3 = np.array([goal[0], 0.0, goal[1]], np.float32)
  return Sample(joints=joints.astype(np.float32), text=f"a person walks around the {name} to a spot beyond it and stops",
                task="hsi", dataset="synthetic", name="", scenes=(Entity(scene, name="scene"),), goal=goal3, max_start=0)


def _probe_hoi(rng: np.random.Generator, cfg: SyntheticConfig, mode: int) -> Sample:
  """A long table in front: the subject side-steps towards its left (mode 0) or right (1) end,
  still facing it, and touches its top with that hand.

  The side step makes the modes as far apart on the grid as the other probes' (the pelvis
  moves 0.30-0.35 m each way): a standing reach alone moves one arm by about a voxel of the
  tiny grid (mean over joints and frames 0.11 voxel, against 0.7-0.9 for hsi / hhi)."""
  T = cfg.num_frames
  scale, speed = _subject_scale_speed(rng)
  start, yaw0 = _subject_start(rng)
  fwd = np.array([np.sin(yaw0), np.cos(yaw0)])
  left = np.array([np.cos(yaw0), -np.sin(yaw0)])  # the subject's left (+x when facing +z)
  length, depth, hgt = rng.uniform(1.2, 1.4), rng.uniform(0.3, 0.4), rng.uniform(0.95, 1.05) * scale
  # a long, high table across the subject (local x = the subject's left when it faces +z): a
  # 4 cm top on four legs, so that most of its points lie on the top, where the hand lands
  # (a solid box would put one point per ~12 cm of its top)
  top, leg = 0.04, 0.04
  parts = [_box_mesh((length, top, depth), (0.0, hgt - top / 2, 0.0))]
  parts += [_box_mesh((leg, hgt - top, leg), (sx * (length - leg) / 2, (hgt - top) / 2, sz * (depth - leg) / 2))
            for sx in (-1, 1) for sz in (-1, 1)]
  local = _mesh_points(trimesh.util.concatenate(parts), cfg.object_points, rng)
  obj_xz = start + fwd * (0.25 * scale + depth / 2)
  obj = _world(obj_xz, yaw0, local)
  side = 1.0 if mode == 0 else -1.0
  plan = mo.Plan.standing(T, start, yaw0)
  step = rng.uniform(0.30, 0.35)
  mo.walk(plan, [start, start + left * side * step], 1, 1.2 * speed)  # frame 0: both modes alike
  plan.yaw[:] = yaw0  # a side step: the subject keeps facing the table,
  plan.amp *= 0.5  # with short strides (the free arm swings clear of the table)
  joints = mo.forward_kinematics(plan, scale)
  # the top face near its edge, just outside the stepping side's shoulder (within reach at every
  # scale), reached from frame t0 to t0 + 12
  target = _world(obj_xz, yaw0, np.array([side * (step + 0.12), hgt + 0.03, -depth / 2 + 0.06]))
  t0 = int(rng.integers(0, 3))
  joints = mo.arm_ik(joints, 0 if mode == 0 else 1, np.broadcast_to(target, (T, 3)), mo.ramp(T, t0, t0 + 12),
                     plan.yaw)
  objs = np.broadcast_to(obj, (T,) + obj.shape).astype(np.float32)
  return Sample(joints=joints.astype(np.float32), text="a person steps along the table and touches it with one hand",
                task="hoi", dataset="synthetic", name="", objects=(Entity(objs, name="table"),),
                contact=_contact(joints, objs), max_start=0)


def _probe_hhi(rng: np.random.Generator, cfg: SyntheticConfig, mode: int) -> Sample:
  """The partner pushes; the subject steps back (mode 0) or steps aside to its left (1)."""
  T = cfg.num_frames
  scale, speed = _subject_scale_speed(rng)
  p_scale, _ = _subject_scale_speed(rng)
  start, yaw0 = _subject_start(rng)
  fwd = np.array([np.sin(yaw0), np.cos(yaw0)])
  left = np.array([np.cos(yaw0), -np.sin(yaw0)])
  gap = 0.5 * 0.5 * (scale + p_scale)
  par_start = start + fwd * (gap + 0.15)
  par = mo.Plan.standing(T, par_start, yaw0 + np.pi)
  mo.walk(par, [par_start, start + fwd * gap], 0, 0.8)
  sub = mo.Plan.standing(T, start, yaw0)
  dist = rng.uniform(0.5, 0.7)
  t_b = int(rng.integers(2, 4))
  if mode == 0:
    mo.walk(sub, [start, start - fwd * dist], t_b, 1.2 * speed, backward=True)
  else:
    mo.walk(sub, [start, start + left * 0.5 * dist, start + left * dist - fwd * 0.1], t_b, 1.2 * speed)
  w = mo.ramp(T, 0, 4) * (1 - mo.ramp(T, t_b + 8, t_b + 16))
  chest = 1.25 * p_scale
  pj = mo.forward_kinematics(par, p_scale)
  for side in (0, 1):
    loc = np.array([0.15 if side == 0 else -0.15, chest, 0.42 * p_scale])
    pj = mo.arm_ik(pj, side, _world(par.root_xz, par.yaw, np.broadcast_to(loc, (T, 3))), w, par.yaw)
  joints = mo.forward_kinematics(sub, scale)
  partner = body_points(pj, cfg.human_points, rng)
  return Sample(joints=joints.astype(np.float32), text="a person pushes the other, who gets out of the way",
                task="hhi", dataset="synthetic", name="", humans=(Entity(partner, name="partner"),),
                partner_joints=pj.astype(np.float32), subject_body=body_points(joints, cfg.human_points, rng),
                contact=_contact(joints, partner, 0.08), body_source="surrogate", max_start=0)


_PROBE_GENERATORS = {"hsi": _probe_hsi, "hoi": _probe_hoi, "hhi": _probe_hhi}

_GENERATORS = {"hoi": _gen_hoi, "hhi": _gen_hhi, "hsi": _gen_hsi, "compound": _gen_compound}
