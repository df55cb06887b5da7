from __future__ import annotations

import collections
import dataclasses

import jax
import numpy as np
import pytest
from helpers import walking_sequence

from uniinter_jax import Grid, heatmap, uiv
from uniinter_jax.data import pipeline
from uniinter_jax.data.loader import Loader
from uniinter_jax.data.mixing import MixedIndexStream, MixingConfig, Source
from uniinter_jax.data.sample import Entity, Sample
from uniinter_jax.text import HashTextEncoder, TextFeatureCache


def make_sample(task="hoi", dataset="manip", frames=60, seed=0, name=None):
  rng = np.random.default_rng(seed)
  joints = walking_sequence(frames, seed) + np.array([1.0, 0.9, -2.0], np.float32)
  kw = {}
  if task in ("hoi", "compound"):
    box = rng.uniform(-0.2, 0.2, (frames, 30, 3)).astype(np.float32) + joints[:, :1] + [0.5, 0, 0]
    kw["objects"] = (Entity(box, None, "box"),)
    kw["contact"] = np.zeros((frames, 2), bool)
    kw["contact"][frames // 2:] = True
  if task in ("hhi", "compound"):
    partner = joints + np.array([0.0, 0.0, 1.0], np.float32)
    kw["partner_joints"] = partner
    kw["humans"] = (Entity(np.repeat(partner, 3, axis=1), None, "partner"),)
    kw["subject_body"] = np.repeat(joints, 3, axis=1)
    kw["body_source"] = "surrogate"
  if task in ("hsi", "compound"):
    kw["scenes"] = (Entity(rng.uniform(-2, 2, (200, 3)).astype(np.float32) + joints[0, 0], None, "scene"),)
    kw["goal"] = joints[-1, 0] * [1, 0, 1]
  return Sample(joints=joints, text=f"a person does {task}", task=task, dataset=dataset,
                name=name or f"{dataset}_{seed}", **kw).validate()


CFG = pipeline.PipelineConfig(num_frames=16, max_human_points=100, max_object_points=40, max_scene_points=300)


def test_prepare_test_mode_is_the_official_protocol():
  s = make_sample("hoi", "manip")
  out = pipeline.prepare(s, CFG, None, train=False)
  assert out["start"] == 0 and out["yaw"] == 0
  np.testing.assert_allclose(out["joints"][0, 0], 0.0, atol=1e-6)  # grid frame: first pelvis at the origin
  np.testing.assert_allclose(out["origin"], s.joints[0, 0], atol=1e-6)
  np.testing.assert_allclose(out["joints"], s.joints[:16] - s.joints[0, 0], atol=1e-5)
  np.testing.assert_allclose(out["object_points"][:, :30], s.objects[0].points[:16] - s.joints[0, 0], atol=1e-5)
  assert out["object_mask"][:, :30].all() and not out["object_mask"][:, 30:].any()
  assert out["object_points"].shape == (16, 40, 3) and out["human_points"].shape == (16, 100, 3)
  np.testing.assert_array_equal(out["contact"], s.contact[:16])
  # Centre crop for ntu / chi3d.
  h = make_sample("hhi", "ntu", frames=60)
  assert pipeline.prepare(h, CFG, None, train=False)["start"] == 60 // 2 - 16 // 2
  assert pipeline.official_start_frame("chi3d", 101, 40) == 30
  assert pipeline.official_start_frame("trumans", 101, 40) == 0


def test_hhi_subject_choice():
  s = make_sample("hhi", "ntu")
  test = pipeline.prepare(s, CFG, None, train=False)  # official test: the second person
  start = test["start"]
  np.testing.assert_allclose(test["joints"] + test["origin"], s.partner_joints[start:start + 16], atol=1e-5)
  np.testing.assert_allclose(test["human_points"][:, :66] + test["origin"], s.subject_body[start:start + 16],
                             atol=1e-5)
  first = pipeline.prepare(s, pipeline.PipelineConfig(**{**CFG.__dict__, "test_second_subject": False}), None,
                           train=False)
  np.testing.assert_allclose(first["joints"] + first["origin"], s.joints[start:start + 16], atol=1e-5)
  picks = collections.Counter()
  for i in range(200):
    out = pipeline.prepare(s, CFG, np.random.default_rng(i), train=True)
    # Before the yaw the partner stands 1 m along +z of the first person: the sign of the
    # offset from the subject to the other body, along the rotated +z, tells who is who.
    offset = out["human_points"][:, :66].mean((0, 1)) - out["joints"].mean((0, 1))
    forward = pipeline.yaw_matrix(out["yaw"]) @ np.array([0.0, 0.0, 1.0])
    picks["second" if offset @ forward < 0 else "first"] += 1
  assert 70 < picks["second"] < 130, picks


def test_training_yaw_and_random_crop_keep_geometry():
  s = make_sample("compound", "synthetic")
  cfg = pipeline.PipelineConfig(**{**CFG.__dict__, "random_crop": True, "swap_prob": 0.0})
  starts, yaws = set(), set()
  for i in range(20):
    out = pipeline.prepare(s, cfg, np.random.default_rng(i), train=True)
    starts.add(int(out["start"]))
    yaws.add(round(float(out["yaw"]), 3))
    st = int(out["start"])
    R = pipeline.yaw_matrix(out["yaw"])
    want = s.joints[st:st + 16] @ R.T
    np.testing.assert_allclose(out["joints"], want - want[0, 0], atol=1e-4)
    # Every entity moves with the subject: relative positions are rotated, not changed.
    rel = s.objects[0].points[st:st + 16] - s.joints[st:st + 16, :1]
    np.testing.assert_allclose(out["object_points"][:, :30] - out["joints"][:, :1], rel @ R.T, atol=1e-4)
    goal = (s.goal @ R.T) - (s.joints[st, 0] @ R.T)
    np.testing.assert_allclose(out["goal"], goal, atol=1e-4)
    assert abs(out["joints"][:, :, 1].min() - (s.joints[st:st + 16, :, 1] - s.joints[st, 0, 1]).min()) < 1e-4
  assert len(starts) > 5 and len(yaws) == 20


def _handedness(joints):
  """sign of (left hip - right hip) x (neck - pelvis) . forward per frame: a person, not a mirror image."""
  from uniinter_jax import skeleton
  lr = joints[:, skeleton.LEFT_HIP] - joints[:, skeleton.RIGHT_HIP]
  up = joints[:, skeleton.JOINT_INDEX["neck"]] - joints[:, 0]
  fwd = joints[:, skeleton.JOINT_INDEX["left_foot"]] + joints[:, skeleton.JOINT_INDEX["right_foot"]] \
      - joints[:, skeleton.LEFT_ANKLE] - joints[:, skeleton.RIGHT_ANKLE]
  return np.sign(np.einsum("ti,ti->t", np.cross(lr, up), fwd))


def test_mirror_reflects_every_entity_and_relabels_the_subject():
  from uniinter_jax import skeleton
  s = dataclasses.replace(make_sample("compound", "synthetic"), text="a person raises the Left hand, then the RIGHT")
  cfg = pipeline.PipelineConfig(**{**CFG.__dict__, "yaw_augment": False, "swap_prob": 0.0, "mirror_prob": 1.0})
  out = pipeline.prepare(s, cfg, np.random.default_rng(0), train=True)
  plain = pipeline.prepare(s, dataclasses.replace(cfg, mirror_prob=0.0), np.random.default_rng(0), train=True)
  flip = np.array([-1.0, 1.0, 1.0])
  want = (s.joints[:16] * flip)[:, list(skeleton.MIRROR)]
  np.testing.assert_allclose(out["joints"], want - want[0, 0], atol=1e-5)
  # The reflected subject is still a person (the relabelling undoes the reflection's handedness).
  h = _handedness(s.joints[:16])
  assert abs(h.sum()) == 16 and np.array_equal(_handedness(out["joints"]), h)
  assert not np.array_equal(_handedness(s.joints[:16] * flip), h)  # unrelabelled: a mirror image
  # Every other entity is reflected about the same plane, in the same grid frame.
  origin = want[0, 0]
  np.testing.assert_allclose(out["object_points"][:, :30], s.objects[0].points[:16] * flip - origin, atol=1e-5)
  np.testing.assert_allclose(out["human_points"][:, :66], s.humans[0].points[:16] * flip - origin, atol=1e-5)
  np.testing.assert_allclose(out["scene_points"][:200], s.scenes[0].points * flip - origin, atol=1e-5)
  np.testing.assert_allclose(out["goal"], s.goal * flip - origin, atol=1e-5)
  np.testing.assert_array_equal(out["contact"], plain["contact"][:, ::-1])
  assert out["text"] == "a person raises the Right hand, then the LEFT" and plain["text"] == s.text
  # The pelvis, a midline joint, only reflects; bone lengths are kept.
  np.testing.assert_allclose(out["joints"][:, 0], (plain["joints"][:, 0]) * flip, atol=1e-5)
  bones = lambda j: np.linalg.norm(j[:, list(skeleton.BONE_PARENTS)] - j[:, [c for _, c in skeleton.BONES]], axis=-1)
  np.testing.assert_allclose(bones(out["joints"]), bones(plain["joints"])[:, [skeleton.BONES.index(
      (skeleton.MIRROR[p], skeleton.MIRROR[c])) for p, c in skeleton.BONES]], atol=1e-5)


def test_mirror_probability_and_the_official_draws_without_it():
  s = dataclasses.replace(make_sample("hoi", "synthetic"), text="reach with the left hand")
  base = dataclasses.replace(CFG, random_crop=True)
  half = dataclasses.replace(base, mirror_prob=0.5)
  texts = [pipeline.prepare(s, half, np.random.default_rng(i), train=True)["text"] for i in range(400)]
  frac = np.mean([t == "reach with the right hand" for t in texts])
  assert 0.40 < frac < 0.60, frac  # binomial sd at 400 draws: 0.025
  for i in range(3):  # mirror_prob 0 draws nothing: the yaw, then the crop, as the official order
    replay = np.random.default_rng(i)
    theta = replay.uniform(0.0, 2.0 * np.pi)
    start = int(replay.integers(0, s.num_frames - 16 + 1))
    a = pipeline.prepare(s, base, np.random.default_rng(i), train=True)
    assert np.isclose(a["yaw"], theta) and a["start"] == start
    want = s.joints[start:start + 16] @ pipeline.yaw_matrix(theta).T
    np.testing.assert_allclose(a["joints"], want - want[0, 0], atol=1e-5)
  test = pipeline.prepare(s, dataclasses.replace(base, mirror_prob=1.0), None, train=False)
  assert test["text"] == s.text  # never at test
  assert pipeline.mirror_text("leftover rights, left-handed") == "leftover rights, right-handed"
  with pytest.raises(ValueError, match=r"mirror_prob: expected in \[0, 1\], got 1.5"):
    pipeline.PipelineConfig(mirror_prob=1.5)


def test_first_frame_heading_reads_the_yaw_of_a_posed_body():
  from uniinter_jax.data import _motion as mo
  offsets = []
  for h in (-3.0, -1.2, 0.0, 0.4, 2.5):
    joints = mo.forward_kinematics(mo.Plan.standing(2, np.array([0.3, -1.0]), h), 1.0)
    got = pipeline.first_frame_heading(joints[0])
    offsets.append(np.angle(np.exp(1j * (got - h))))
    # yaw_matrix(-h) turns the body to face +z: its left hip is then on the +x side of its right
    turned = joints[0] @ pipeline.yaw_matrix(-got).T
    assert turned[1, 0] > turned[2, 0] and abs(pipeline.first_frame_heading(turned)) < 1e-6
  # rotation covariant (one offset for every yaw), and that offset is the rest pose's own
  # asymmetry (the SMPL rest offsets' hips and shoulders are 0.26 degrees off square)
  assert np.ptp(offsets) < 1e-9 and abs(offsets[0]) < np.radians(0.5), offsets
  with pytest.raises(ValueError, match=r"joints: expected shape \(22, 3\) \(one frame\), got \(2, 22, 3\)"):
    pipeline.first_frame_heading(joints)
  with pytest.raises(ValueError, match="joints: the hips and shoulders give no left-right direction"):
    pipeline.first_frame_heading(np.zeros((22, 3)))


def test_canonical_heading_faces_every_window_along_z_and_round_trips():
  from uniinter_jax.generate import Generator
  s = make_sample("compound", "synthetic")
  cfg = dataclasses.replace(CFG, random_crop=True, swap_prob=0.0, test_second_subject=False, canonical_heading=True)
  for i in range(6):
    for train in (True, False):
      out = pipeline.prepare(s, cfg, np.random.default_rng(i), train=train)
      st = int(out["start"])
      assert abs(pipeline.first_frame_heading(out["joints"][0])) < 1e-5
      assert np.isclose(out["yaw"], -pipeline.first_frame_heading(s.joints[st]), atol=1e-6)
      # the same rigid motion for every entity, and Generator.to_world undoes it
      R = pipeline.yaw_matrix(out["yaw"])
      rel = s.objects[0].points[st:st + 16] - s.joints[st:st + 16, :1]
      np.testing.assert_allclose(out["object_points"][:, :30] - out["joints"][:, :1], rel @ R.T, atol=1e-4)
      world = Generator.to_world(out["joints"][None], {"origin": out["origin"][None], "yaw": out["yaw"][None]})[0]
      np.testing.assert_allclose(world, s.joints[st:st + 16], atol=1e-4)
      frame = {"origin": out["origin"][None], "yaw": out["yaw"][None]}
      np.testing.assert_allclose(Generator.from_world(world[None], frame)[0], out["joints"], atol=1e-4)
  for f in (Generator.to_world, Generator.from_world):
    with pytest.raises(ValueError, match=r"joints: expected shape \(1, \.\.\., 3\) for a batch of 1, got \(2, 16, 22, 3\)"):
      f(np.zeros((2, 16, 22, 3)), frame)
  # it replaces the random yaw: yaw_augment draws nothing, so the crop follows the subject swap
  a = pipeline.prepare(s, cfg, np.random.default_rng(3), train=True)
  replay = np.random.default_rng(3)
  replay.uniform()  # the subject swap (two-person data)
  assert a["start"] == int(replay.integers(0, s.num_frames - 16 + 1))
  # with the mirror, a reflected window is the unreflected one with x -> -x and the joints relabelled
  from uniinter_jax import skeleton
  both = dataclasses.replace(cfg, random_crop=False, mirror_prob=1.0)
  m = pipeline.prepare(s, both, np.random.default_rng(0), train=True)
  p = pipeline.prepare(s, dataclasses.replace(both, mirror_prob=0.0), np.random.default_rng(0), train=True)
  flip = np.array([-1.0, 1.0, 1.0], np.float32)
  np.testing.assert_allclose(m["joints"], (p["joints"] * flip)[:, list(skeleton.MIRROR)], atol=1e-5)
  np.testing.assert_allclose(m["object_points"], p["object_points"] * flip, atol=1e-5)
  assert abs(pipeline.first_frame_heading(m["joints"][0])) < 1e-5
  # on a centred grid the reflection is a permutation of voxel columns (x index i <-> n - i about
  # the origin's column n / 2; column 0 has no partner inside the grid): what the UIV holds for the
  # subject's left in one window it holds for its right in the mirrored one
  grid = Grid.like_paper(16)
  vm, vp = (np.asarray(pipeline.model_inputs(grid, pipeline.collate([x]))["uiv"][0]) for x in (m, p))
  assert vp.sum() > 0
  np.testing.assert_array_equal(vm[:, 1:], vp[:, 1:][:, ::-1])


def test_canonical_heading_puts_the_probes_left_mode_on_plus_x():
  """The probes' modes share frame 0 (benchmark v6), so the canonical frame tells nothing of
  the mode, and the subject's left is +x of the grid in every condition."""
  from uniinter_jax.data import synthetic as sy
  cfg = dataclasses.replace(CFG, canonical_heading=True, max_object_points=512, max_scene_points=1024)
  for task in ("hoi", "hsi"):
    for i in range(3):
      left, right = sy.probe_modes(sy.SyntheticConfig(num_frames=40), task, i)
      np.testing.assert_array_equal(left.joints[0], right.joints[0])
      a, b = (pipeline.prepare(x, cfg, None, train=False) for x in (left, right))
      assert a["yaw"] == b["yaw"]
      np.testing.assert_array_equal(a["object_points"], b["object_points"])
      assert a["joints"][-1, 0, 0] > 0.1 and b["joints"][-1, 0, 0] < -0.1, (task, i)


def test_errors_name_the_problem():
  s = make_sample("hoi", "manip", frames=10)
  with pytest.raises(ValueError, match="10 frames"):
    pipeline.prepare(s, CFG, None, train=False)
  s = make_sample("hoi", "manip")
  small = pipeline.PipelineConfig(**{**CFG.__dict__, "max_object_points": 10})
  with pytest.raises(ValueError, match="max_object_points"):
    pipeline.prepare(s, small, None, train=False)
  with pytest.raises(ValueError, match="rng"):
    pipeline.prepare(s, CFG, None, train=True)
  with pytest.raises(ValueError, match="joints"):
    Sample(joints=np.zeros((5, 21, 3)), text="", task="hoi", dataset="x", name="y").validate()
  with pytest.raises(ValueError, match="task"):
    Sample(joints=np.zeros((5, 22, 3)), text="", task="dance", dataset="x", name="y").validate()
  partner = (Entity(np.zeros((5, 4, 3), np.float32)),)
  with pytest.raises(ValueError, match="body_source"):
    Sample(joints=np.zeros((5, 22, 3)), text="", task="hhi", dataset="x", name="y", humans=partner).validate()
  with pytest.raises(ValueError, match="body_source"):
    Sample(joints=np.zeros((5, 22, 3)), text="", task="hhi", dataset="x", name="y", humans=partner,
           body_source="mesh").validate()


def test_device_side_inputs_match_direct_construction():
  grid = Grid.like_paper(16)
  items = [pipeline.prepare(make_sample(t, "synthetic", seed=i), CFG, None, train=False)
           for i, t in enumerate(("hoi", "hhi", "hsi", "compound"))]
  batch = pipeline.collate(items)
  assert batch["joints"].shape == (4, 16, 22, 3) and batch["text"][1] == "a person does hhi"
  assert batch["body_source"] == ["", "surrogate", "", "surrogate"]
  out = jax.jit(lambda b: pipeline.model_inputs(grid, b))(
      {k: v for k, v in batch.items() if k in pipeline.ARRAY_KEYS})
  assert out["uiv"].shape == (4, 16, 16, 16, 16, 3)
  for b, it in enumerate(items):
    direct = uiv.build_uiv(grid, human=it["human_points"], object=it["object_points"], scene=it["scene_points"],
                           human_mask=it["human_mask"], object_mask=it["object_mask"], scene_mask=it["scene_mask"])
    np.testing.assert_array_equal(out["uiv"][b], direct)
    np.testing.assert_array_equal(out["mask"][b], heatmap.valid_mask(it["joints"], grid))
  occupied = np.asarray(out["uiv"]).sum(axis=(1, 2, 3, 4))  # [B, 3]
  assert occupied[0, 1] > 0 and occupied[0, 0] == 0  # hoi: object only
  assert occupied[1, 0] > 0 and occupied[1, 1] == 0  # hhi: partner only
  assert occupied[2, 2] > 0 and occupied[3].min() > 0  # hsi: scene; compound: all three


def test_task_mixing_ratios_and_official_repeats():
  sources = [Source("manip", "hoi", 100), Source("behave", "hoi", 300), Source("ntu", "hhi", 50),
             Source("trumans", "hsi", 20)]
  stream = MixedIndexStream(sources, MixingConfig.paper(), seed=0)
  draws = [stream.next() for _ in range(6000)]
  by_task = collections.Counter(sources[s].task for _, s, _ in draws)
  for t in ("hoi", "hhi", "hsi"):
    assert abs(by_task[t] / 6000 - 1 / 3) < 0.03, by_task
  by_ds = collections.Counter(sources[s].dataset for _, s, _ in draws)
  assert abs(by_ds["behave"] / by_ds["manip"] - 3.0) < 0.5  # uniform over the task's pool
  # Within a pool, each epoch is a permutation: the first 20 trumans items are all distinct.
  trumans = [i for _, s, i in draws if s == 3][:20]
  assert sorted(trumans) == list(range(20))
  official = MixedIndexStream([Source("manip", "hoi", 100), Source("ntu", "hhi", 100), Source("trumans", "hsi", 10)],
                              MixingConfig.official(), seed=1)
  c = collections.Counter(official.next()[1] for _ in range(6000))
  want = np.array([100, 300, 300]) / 700  # repeats x size: 1 x 100, 3 x 100, 30 x 10
  np.testing.assert_allclose(np.array([c[0], c[1], c[2]]) / 6000, want, atol=0.03)
  with pytest.raises(ValueError, match="hsi"):
    MixedIndexStream([Source("manip", "hoi", 10)], MixingConfig.paper(), seed=0)
  with pytest.raises(ValueError, match="mode"):
    MixingConfig("random")


class ListDataset:
  def __init__(self, samples, dataset, task):
    self.samples, self.dataset, self.task = samples, dataset, task

  def __len__(self):
    return len(self.samples)

  def __getitem__(self, i):
    return self.samples[i]


def _datasets():
  return [ListDataset([make_sample("hoi", "manip", seed=i, name=f"m{i}") for i in range(5)], "manip", "hoi"),
          ListDataset([make_sample("hhi", "ntu", seed=i, name=f"n{i}") for i in range(4)], "ntu", "hhi"),
          ListDataset([make_sample("hsi", "trumans", seed=i, name=f"t{i}") for i in range(3)], "trumans", "hsi")]


def _loader(datasets, **kw):
  args = dict(batch_size=4, seed=3, train=True, text=TextFeatureCache(HashTextEncoder(16)))
  args.update(kw)
  return Loader(datasets, MixingConfig.paper(), CFG, **args)


def test_loader_resumes_exactly_and_shards_without_overlap():
  ds = _datasets()
  straight = _loader(ds)
  batches = [next(straight) for _ in range(4)]
  assert batches[0]["text_features"].shape == (4, 16) and batches[0]["joints"].shape == (4, 16, 22, 3)
  resumed = _loader(ds)
  for _ in range(2):
    next(resumed)
  state = resumed.state()
  fresh = _loader(ds, num_workers=2)
  fresh.restore(state)
  for want in batches[2:]:
    got = next(fresh)
    assert got["name"] == want["name"]
    np.testing.assert_array_equal(got["joints"], want["joints"])  # augmentations too
  fresh.close()
  # Two processes with batch 2 see exactly the single process's batches of 4, split in halves.
  p0, p1 = _loader(ds, batch_size=2, process_index=0, process_count=2), _loader(ds, batch_size=2, process_index=1,
                                                                                  process_count=2)
  for want in batches[:2]:
    a, b = next(p0), next(p1)
    assert a["name"] + b["name"] == want["name"]
    np.testing.assert_array_equal(np.concatenate([a["joints"], b["joints"]]), want["joints"])
