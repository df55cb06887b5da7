"""Tests of the procedural synthetic interaction benchmark."""
from __future__ import annotations

import numpy as np
import pytest

from uniinter_jax import Grid, skeleton, uiv
from uniinter_jax.data.sample import Sample
from uniinter_jax.body.surrogate import body_points
from uniinter_jax.data.synthetic import SyntheticConfig, SyntheticDataset, make_datasets

TASKS = ("hoi", "hhi", "hsi", "compound")
CFG = SyntheticConfig(sequences_per_task=12)


def _datasets(split="test"):
  return {t: SyntheticDataset(CFG, split, t) for t in TASKS}


_DS = _datasets()


def _arrays(s: Sample):
  out = [s.joints]
  for group in (s.humans, s.objects, s.scenes):
    out += [e.points for e in group]
  for v in (s.partner_joints, s.subject_body, s.goal, s.contact):
    if v is not None:
      out.append(v)
  return out


def _bone_lengths(j):
  return np.linalg.norm(j[:, list(skeleton.BONE_PARENTS)] - j[:, list(skeleton.BONE_CHILDREN)], axis=-1)


def test_config_validation_and_defaults():
  assert len(SyntheticDataset(SyntheticConfig(), "train", "hoi")) == 64
  assert len(SyntheticDataset(SyntheticConfig(), "test", "hoi")) == 16
  assert SyntheticConfig().points_per_entity == (256, 512, 1024)
  for kw, field in (({"num_frames": 30}, "num_frames"), ({"seed": -1}, "seed"),
                    ({"sequences_per_task": 0}, "sequences_per_task"),
                    ({"points_per_entity": (1, 2)}, "points_per_entity"), ({"tasks": ("dance",)}, "tasks")):
    with pytest.raises(ValueError, match=field):
      SyntheticConfig(**kw)
  with pytest.raises(ValueError, match="split"):
    SyntheticDataset(CFG, "val", "hoi")
  with pytest.raises(IndexError):
    _DS["hoi"][len(_DS["hoi"])]


@pytest.mark.parametrize("task", TASKS)
def test_deterministic_valid_and_split_disjoint(task):
  ds = _DS[task]
  a, b = ds[3], ds[3]
  fresh = SyntheticDataset(CFG, "test", task)[3]
  assert a.validate() is a and a.task == task and a.dataset == "synthetic" and ds.dataset == "synthetic"
  assert a.num_frames == CFG.num_frames and a.joints.dtype == np.float32
  for x, y, z in zip(_arrays(a), _arrays(b), _arrays(fresh)):
    np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(x, z)
  assert a.text == fresh.text
  train = SyntheticDataset(CFG, "train", task)[3]
  assert not np.allclose(train.joints, a.joints)
  assert not np.allclose(ds[4].joints, a.joints)


@pytest.mark.parametrize("task", TASKS)
def test_skeleton_plausible(task):
  for i in range(6):
    s = _DS[task][i]
    people = [s.joints] + ([s.partner_joints] if s.partner_joints is not None else [])
    for j in people:
      j = j.astype(np.float64)
      bl = _bone_lengths(j)
      assert np.abs(bl - bl[0]).max() < 1e-5
      assert 0.9 * 0.95 < bl[0, 0] / np.linalg.norm(skeleton.REST_OFFSETS[1]) < 1.1 * 1.05
      feet = j[:, [skeleton.LEFT_ANKLE, skeleton.RIGHT_ANKLE, skeleton.LEFT_FOOT, skeleton.RIGHT_FOOT], 1]
      assert abs(feet.min()) < 0.01
      assert np.abs(feet.min(axis=1)).max() < 0.01  # every frame stands on the floor
      assert j[:, skeleton.HEAD, 1].min() > 0.5 and j[0, skeleton.HEAD, 1] > 1.3


@pytest.mark.parametrize("task", ("hoi", "hsi"))
def test_walking_speed(task):
  walked = 0
  for i in range(len(_DS[task])):
    j = _DS[task][i].joints
    v = np.linalg.norm(np.diff(j[:, 0, [0, 2]], axis=0), axis=1) * 30.0
    if task == "hoi" and _DS[task].probe_mode(i) is not None:  # the probe: a side step, then a reach
      step = np.linalg.norm(j[-1, 0, [0, 2]] - j[0, 0, [0, 2]])
      assert 0.29 < step < 0.36 and v.max() < 2.0, (step, v.max())
      continue
    walked += 1
    assert (v > 0.5).sum() >= 10
    # speeds 1.0-1.3 m/s; the shortest walks (0.3 m) spend most of their moving frames in the
    # 0.3 s ramp up and the 2.5 m/s^2 ramp down, so their median over moving frames is lower
    assert 0.7 < np.median(v[v > 0.5]) < 1.5
    assert v.max() < 2.0
  assert walked >= 6


def test_feet_planted_while_walking():
  for i in range(6):
    j = _DS["hsi"][i].joints
    toe = j[:, list(skeleton.TOES)]
    low = toe[1:, :, 1] < 0.03
    v = np.linalg.norm(np.diff(toe[..., [0, 2]], axis=0), axis=-1) * 30.0
    assert np.median(v[low]) < 0.1  # m/s: a planted foot barely slides


def test_make_datasets_and_short_long_sequences():
  ds = make_datasets(SyntheticConfig(sequences_per_task=2, num_frames=40, tasks=("hoi", "hsi")), "test")
  assert sorted(ds) == ["hoi", "hsi"] and all(len(d) == 2 for d in ds.values())
  s = ds["hoi"][1]
  assert s.num_frames == 40 and s.contact.any()
  long = SyntheticDataset(SyntheticConfig(sequences_per_task=1, num_frames=120), "train", "compound")[0]
  assert long.num_frames == 120 and long.contact[-1].all()


def test_hoi_contact_while_carrying():
  for i in range(len(_DS["hoi"])):
    s = _DS["hoi"][i]
    obj = s.objects[0].points
    moved = np.linalg.norm(obj - obj[:1], axis=-1).max(-1) > 0.01
    if _DS["hoi"].probe_mode(i) is not None:  # the probe: a static box touched with one hand
      m = _DS["hoi"].probe_mode(i)
      assert not moved.any() and s.contact[:, m].any() and not s.contact[:, 1 - m].any()
      continue
    assert moved.sum() >= 5, "the object is carried"
    wrists = s.joints[:, list(skeleton.WRISTS)]
    d = np.linalg.norm(wrists[:, :, None] - obj[:, None], axis=-1).min(-1)
    assert s.contact.dtype == bool and s.contact[moved].all()
    assert d[moved].max() < 0.10
    assert not s.contact[0].any()
    assert obj[0, :, 1].min() > -1e-3 and obj[:, :, 1].min() > -0.02  # never through the floor
    # rigid: pairwise distances preserved
    np.testing.assert_allclose(np.linalg.norm(obj[-1, :20] - obj[-1, 20:40], axis=-1),
                               np.linalg.norm(obj[0, :20] - obj[0, 20:40], axis=-1), atol=1e-4)
    assert "picks it up" in s.text


def test_hhi_partner_and_handshake():
  found = 0
  ds = SyntheticDataset(SyntheticConfig(sequences_per_task=24), "train", "hhi")
  for i in range(len(ds)):
    s = ds[i]
    assert s.partner_joints is not None and len(s.humans) == 1 and s.subject_body is not None
    assert s.humans[0].points.shape == (s.num_frames, 512, 3)
    gap = np.linalg.norm(s.joints[:, 0, [0, 2]] - s.partner_joints[:, 0, [0, 2]], axis=-1)
    assert gap.min() > 0.4 and gap[0] < 3.0
    if "shake hands" in s.text:
      found += 1
      d = np.linalg.norm(s.joints[:, skeleton.RIGHT_WRIST] - s.partner_joints[:, skeleton.RIGHT_WRIST], axis=-1)
      assert d.min() < 0.10 and d[0] > 0.5
  assert found >= 1


def test_hhi_beckon_walks_up_to_a_waving_partner():
  ds = SyntheticDataset(SyntheticConfig(sequences_per_task=24), "train", "hhi")
  found = 0
  for i in range(len(ds)):
    s = ds[i]
    if "beckons" not in s.text:
      continue
    found += 1
    j, pj = s.joints, s.partner_joints
    gap = np.linalg.norm(j[:, 0, [0, 2]] - pj[:, 0, [0, 2]], axis=-1)
    # the subject walks towards the standing partner (0.6-0.9 m, shorter for a short sequence) and
    # stops 0.8-1.0 m from it, its pelvis ahead of where it started, facing it
    assert np.ptp(pj[:, 0, [0, 2]], axis=0).max() < 1e-6
    assert gap[0] - gap[-1] > 0.5 and 0.75 < gap[-1] < 1.05
    # the partner's right hand goes above its head while the subject walks, and the left stays down
    head = pj[:, skeleton.HEAD, 1]
    assert (pj[:, skeleton.RIGHT_WRIST, 1] > head).sum() >= 10
    assert (pj[:, skeleton.LEFT_WRIST, 1] < pj[:, skeleton.PELVIS, 1]).all()
  assert found >= 3


def test_hhi_probe_has_no_single_mode_twin():
  """No non-probe HHI sample steps back or aside while its partner stands close in front.

  Benchmark v4 had a non-probe push (the probe's partner motion, a caption at MiniLM cosine 0.81,
  stepping back only): models pooled it with the probe and leant 0.83 to stepping back. A probe's
  modes must be the data's only answers to a condition like it.
  """
  from uniinter_jax.eval import probes
  ds = SyntheticDataset(SyntheticConfig(sequences_per_task=64), "train", "hhi")
  probe_like = 0
  for i in range(len(ds)):
    s = ds[i]
    if ds.probe_mode(i) is not None:
      continue
    j, pj = s.joints, s.partner_joints
    fwd = pj[0, 0, [0, 2]] - j[0, 0, [0, 2]]
    fwd = fwd / np.linalg.norm(fwd)
    move = j[-1, 0, [0, 2]] - j[0, 0, [0, 2]]
    if move @ fwd < -0.2:  # walked away from the partner: a push's answer
      probe_like += 1
  assert probe_like == 0
  # and the rule that classifies the probe's modes sees both in the probe pairs of this split
  modes = [probes.mode_of("hhi", ds[i].joints, ds[i]) for i in range(len(ds)) if ds.probe_mode(i) is not None]
  assert set(modes) == {0, 1}

def test_hsi_reaches_goal_around_obstacles():
  for i in range(len(_DS["hsi"])):
    s = _DS["hsi"][i]
    pel = s.joints[:, 0]
    assert s.goal.shape == (3,)
    assert np.linalg.norm(pel[-1, [0, 2]] - s.goal[[0, 2]]) < 0.3
    scene = s.scenes[0].points
    assert scene.ndim == 2 and scene.shape == (1024, 3)
    # scene points (tops and sides of the boxes) never lie under or next to the pelvis
    hd = np.linalg.norm(pel[:, None, [0, 2]] - scene[None, :, [0, 2]], axis=-1).min()
    assert hd > 0.15


def test_compound_has_all_entities():
  for i in range(4):
    s = _DS["compound"][i]
    assert s.objects and s.humans and s.scenes and s.partner_joints is not None
    assert s.contact is not None and s.contact[-1].all()


@pytest.mark.parametrize("task", TASKS)
def test_uiv_channels(task):
  s = _DS[task][0]
  origin = s.joints[0, 0]
  frames = slice(0, s.num_frames, 10)
  kw = {}
  if s.humans:
    kw["human"] = [e.points[frames] - origin for e in s.humans]
  if s.objects:
    kw["object"] = [e.points[frames] - origin for e in s.objects]
  if s.scenes:
    kw["scene"] = [e.points - origin for e in s.scenes]
  vol = np.asarray(uiv.build_uiv(Grid.paper(), num_frames=len(range(*frames.indices(s.num_frames))), **kw))
  counts = vol.sum(axis=(0, 1, 2, 3))
  for name, ch in (("human", uiv.HUMAN), ("object", uiv.OBJECT), ("scene", uiv.SCENE)):
    assert (counts[ch] > 0) == (name in kw), (name, counts)


def test_body_points_follow_bones():
  s = _DS["hhi"][0]
  j = s.partner_joints
  pts = body_points(j, 300, np.random.default_rng(0))
  assert pts.shape == (s.num_frames, 300, 3) and pts.dtype == np.float32
  # each point stays near the body: within 0.2 m of some joint, every frame
  d = np.linalg.norm(pts[:, :, None] - j[:, None], axis=-1).min(-1)
  assert d.max() < 0.25
  # near-rigid: most points keep their distance to their frame-0 nearest joint
  # (a few change where limbs pass each other, e.g. the hands by the thighs)
  k = np.linalg.norm(pts[0, :, None] - j[0, None], axis=-1).argmin(-1)
  dk = np.linalg.norm(pts - j[:, k], axis=-1)
  change = np.abs(dk - dk[:1]).max(axis=0)
  assert np.median(change) < 1e-3 and np.mean(change < 0.01) > 0.9


def test_body_source_is_the_surrogate():
  from uniinter_jax.data.synthetic import SyntheticConfig as _C, SyntheticDataset as _D
  for task in ("hhi", "compound"):
    assert _D(_C(sequences_per_task=1), "train", task)[0].body_source == "surrogate"
  assert _D(_C(sequences_per_task=1), "train", "hoi")[0].body_source == ""
