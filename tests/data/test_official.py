"""Readers of the official Uni-Inter data layout (uniinter_jax.data.official).

Each test writes tiny files in exactly the official formats under tmp_path,
reads them back and checks the conventions of the official loaders (axis
swaps, left/right relabelling, floor fixes, captions, crop starts, contact)
and the errors for missing or malformed files.
"""
from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from uniinter_jax import skeleton
from uniinter_jax.data import official as off
from uniinter_jax.data.sample import Sample

RNG = np.random.default_rng(0)
T = 46  # frames per synthetic sequence (>= 40)


# ---------------------------------------------------------------------------
# Writers of the official formats
# ---------------------------------------------------------------------------
def _write_split(root: Path, cls: str, split: str, rows):
  d = root / "data_splits"
  d.mkdir(parents=True, exist_ok=True)
  (d / f"{cls}_{split}.json").write_text(json.dumps(
      [{"name": n, "dataset_class": cls, "sequence_length": L} for n, L in rows]))


def _joints(num_frames=T, seed=0, lift=0.0):
  """Distinct per-joint positions so any permutation is detectable."""
  rng = np.random.default_rng(seed)
  j = skeleton.rest_pose()[None] + 0.02 * rng.normal(size=(num_frames, 22, 3))
  j[..., 1] += lift
  return j.astype(np.float32)


def _manip(root: Path, split="train", key=0, seq_name="sub3_largebox_003", text="Lift the box."):
  base = root / "processed_data"
  (base / "object_motion" / split).mkdir(parents=True, exist_ok=True)
  (base / "omomo_text_anno_json_data").mkdir(parents=True, exist_ok=True)
  z_up = _joints(seed=1)[:, :, [0, 2, 1]]  # the z-up joints the window stores
  jpos24 = np.concatenate([z_up, np.zeros((T, 2, 3), np.float32)], axis=1)  # 24 joints
  motion = np.concatenate([jpos24.reshape(T, 72), np.zeros((T, 72)), np.zeros((T, 132))], axis=1)
  windows = {key: {"motion": motion.astype(np.float32), "seq_name": seq_name, "start_t_idx": 0,
                   "end_t_idx": T - 1, "betas": np.zeros((1, 16))}}
  with open(base / f"cano_{split}_diffusion_manip_window_120_joints24.p", "wb") as f:
    pickle.dump(windows, f)
  # Object: one point 5 cm from the stored right wrist (21), one far away (z up).
  obj = np.zeros((T, 2, 3), np.float32)
  obj[:, 0] = z_up[:, 21] + np.array([0.05, 0.0, 0.0])
  obj[:, 1] = np.array([3.0, 3.0, 3.0])
  np.save(base / "object_motion" / split / f"{key}.npy", obj)
  (base / "omomo_text_anno_json_data" / f"{seq_name}.json").write_text(json.dumps({seq_name: text}))
  _write_split(root, "manip", split, [(key, T)])
  return z_up, motion, obj


def _behave(root: Path, name="Date03_Sub03_backpack_back_25"):
  base = root / "behave_t2m"
  for d in ("new_joints_local", "object_joints_local", "texts"):
    (base / d).mkdir(parents=True, exist_ok=True)
  j = _joints(seed=2)
  np.save(base / "new_joints_local" / f"{name}.npy", j[None])
  obj = np.zeros((T, 3, 3), np.float32)
  obj[:, 0] = j[:, 20] + np.array([0.09, 0.0, 0.0])  # left wrist within 0.10 m
  obj[:, 1] = j[:, 21] + np.array([0.0, 0.11, 0.0])  # right wrist just outside
  obj[:, 2] = np.array([5.0, 0.0, 5.0])
  obj[T // 2:, 0] = np.array([5.0, 0.0, 5.0])  # contact only in the first half
  np.save(base / "object_joints_local" / f"{name}.npy", obj)
  (base / "texts" / f"{name}.txt").write_text(
      "a person lifts the backpack#a/DET person/NOUN#0.0#0.0\n"
      "someone picks up a bag#someone/PRON#0.0#0.0\n")
  for split in ("train", "test"):
    _write_split(root, "behave", split, [(name, T)])
  return j, obj


def _two_person(root: Path, cls: str, name: str, split="train", joints_count=22, v_lift=(0.0, 0.0)):
  base = root / cls / split
  for d in ("person1", "person2", "person1_smplx", "person2_smplx"):
    (base / d).mkdir(parents=True, exist_ok=True)
  j1 = np.concatenate([_joints(seed=3), np.ones((T, joints_count - 22, 3), np.float32)], axis=1)
  j2 = np.concatenate([_joints(seed=4) + np.array([1.0, 0.0, 0.0], np.float32),
                       np.ones((T, joints_count - 22, 3), np.float32)], axis=1)
  v1 = (RNG.normal(size=(T, 10, 3)) * 0.1 + np.array([0.0, 0.9 + v_lift[0], 0.0])).astype(np.float32)
  v2 = (RNG.normal(size=(T, 12, 3)) * 0.1 + np.array([1.0, 0.9 + v_lift[1], 0.0])).astype(np.float32)
  np.save(base / "person1" / f"{name}.npy", j1)
  np.save(base / "person2" / f"{name}.npy", j2)
  np.save(base / "person1_smplx" / f"{name}.npy", v1)
  np.save(base / "person2_smplx" / f"{name}.npy", v2)
  _write_split(root, cls, split, [(name, T)])
  return j1, j2, v1, v2


def _trumans(root: Path, name="scene9_Pick up the cup with the right hand_0", scene_min=0.0, objects=2):
  base = root / "trumans"
  for d in ("subject", "object/object", "object/scene"):
    (base / d).mkdir(parents=True, exist_ok=True)
  j = _joints(seed=5, lift=-1.0)  # the human 1 m below the scene's floor
  np.save(base / "subject" / f"{name}.npy", j)
  obj = np.zeros((T, objects, 3), np.float32)
  if objects:
    obj[:, 0] = j[:, 21] + np.array([0.0, 1.0 + 0.05, 0.0])  # next to the raised right wrist
    obj[:, 1:] = np.array([4.0, 4.0, 4.0])
  np.save(base / "object" / "object" / f"{name}.npy", obj)
  scene = RNG.uniform(0.0, 2.0, size=(1, 30, 3)).astype(np.float32)
  scene[0, :, 1] -= scene[0, :, 1].min() - scene_min
  np.save(base / "object" / "scene" / f"{name}.npy", scene)
  for split in ("train", "test"):
    _write_split(root, "trumans", split, [(name, T)])
  return j, obj, scene


# ---------------------------------------------------------------------------
# Split index, start frames, subjects, data root
# ---------------------------------------------------------------------------
def test_read_split_locations_and_fields(tmp_path):
  _write_split(tmp_path, "ntu", "test", [("S001C001P003R001A001", 83), ("S001C001P003R001A002", 108)])
  for where in (tmp_path, tmp_path / "data_splits", tmp_path / "data_splits" / "ntu_test.json"):
    rows = off.read_split(where, "ntu", "test")
    assert rows == [off.SplitEntry("S001C001P003R001A001", "ntu", 83),
                    off.SplitEntry("S001C001P003R001A002", "ntu", 108)]
  _write_split(tmp_path, "manip", "train", [(0, 120), (5, 41)])
  assert [r.name for r in off.read_split(tmp_path, "manip", "train")] == [0, 5]  # int window ids kept


def test_read_split_missing_names_path_and_layout(tmp_path):
  with pytest.raises(FileNotFoundError) as e:
    off.read_split(tmp_path, "chi3d", "train")
  msg = str(e.value)
  assert str(tmp_path / "data_splits" / "chi3d_train.json") in msg
  assert "copy the official repository's data_splits/ folder" in msg


@pytest.mark.parametrize("content, field", [
    ('{"name": 1}', "top level"),
    ("[1, 2", "json"),
    ('[{"name": "a", "dataset_class": "ntu"}]', "row 0"),
    ('[{"name": "a", "dataset_class": "chi3d", "sequence_length": 50}]', "row 0.dataset_class"),
    ('[{"name": "a", "dataset_class": "ntu", "sequence_length": "50"}]', "row 0.sequence_length"),
    ('[{"name": [1], "dataset_class": "ntu", "sequence_length": 50}]', "row 0.name"),
])
def test_read_split_malformed(tmp_path, content, field):
  p = tmp_path / "data_splits" / "ntu_train.json"
  p.parent.mkdir()
  p.write_text(content)
  with pytest.raises(ValueError) as e:
    off.read_split(tmp_path, "ntu", "train")
  assert str(p) in str(e.value) and field in str(e.value)


def test_official_start_frame():
  for cls in ("manip", "behave", "trumans"):
    assert off.official_start_frame(cls, 120) == 0
  assert off.official_start_frame("ntu", 100) == 30
  assert off.official_start_frame("chi3d", 147) == 73 - 20
  assert off.official_start_frame("ntu", 40) == 0
  assert off.official_start_frame("chi3d", 61, num_frames=9) == 30 - 4
  with pytest.raises(ValueError, match="sequence_length"):
    off.official_start_frame("ntu", 39)
  with pytest.raises(ValueError, match="dataset_class"):
    off.official_start_frame("humanml", 100)


def test_official_subject():
  assert off.official_subject("test") == "person2"
  rng = np.random.default_rng(0)
  picks = {off.official_subject("train", rng) for _ in range(50)}
  assert picks == {"person1", "person2"}
  with pytest.raises(ValueError, match="rng"):
    off.official_subject("train")


def test_resolve_data_root(tmp_path, monkeypatch):
  monkeypatch.delenv(off.DATA_ROOT_ENV, raising=False)
  with pytest.raises(ValueError, match=off.DATA_ROOT_ENV):
    off.resolve_data_root()
  monkeypatch.setenv(off.DATA_ROOT_ENV, str(tmp_path))
  assert off.resolve_data_root() == tmp_path
  with pytest.raises(FileNotFoundError, match="nowhere"):
    off.resolve_data_root(tmp_path / "nowhere")


# ---------------------------------------------------------------------------
# MANIP
# ---------------------------------------------------------------------------
def test_manip_axes_mirror_text_contact(tmp_path):
  z_up, motion, obj = _manip(tmp_path)
  reader = off.ManipReader(tmp_path, "train")
  (s,) = list(reader)
  assert isinstance(s, Sample) and s.task == "hoi" and s.dataset == "manip" and s.name == "0"
  assert s.text == "Lift the box."
  assert s.joints.dtype == np.float32 and s.joints.shape == (T, 22, 3)
  # y/z swap, then left/right relabel: the y-up frame's left wrist is the stored right wrist.
  np.testing.assert_allclose(s.joints[:, 20], z_up[:, 21][:, [0, 2, 1]], atol=1e-6)
  np.testing.assert_allclose(s.joints[:, 1], z_up[:, 2][:, [0, 2, 1]], atol=1e-6)
  np.testing.assert_allclose(s.joints[:, 0], z_up[:, 0][:, [0, 2, 1]], atol=1e-6)
  np.testing.assert_allclose(s.joints, _joints(seed=1)[:, skeleton.MIRROR], atol=1e-6)
  assert s.joints[:, 0, 1].mean() > 0.5  # y is up: the pelvis is above the floor
  (o,) = s.objects
  assert o.name == "largebox"
  np.testing.assert_allclose(o.points, obj[:, :, [0, 2, 1]], atol=1e-6)
  # The point next to the stored right wrist is in contact with the relabelled *left* hand.
  assert s.contact.shape == (T, 2) and s.contact[:, 0].all() and not s.contact[:, 1].any()
  # Inverse map of scripts/gen_manip.py recovers the stored frame.
  np.testing.assert_allclose(off.official_prediction_frame("manip", s.joints), z_up, atol=1e-6)
  # Names as int or str.
  assert reader.read("0").name == "0" and reader.read(0).name == "0"
  assert reader.start_frame(0) == 0


def test_manip_missing_and_malformed(tmp_path):
  _manip(tmp_path)
  r = off.ManipReader(tmp_path, "train")
  with pytest.raises(ValueError, match="window 7"):
    r.read(7)
  # Missing object file: the exact path and the MANIP layout.
  p = tmp_path / "processed_data" / "object_motion" / "train" / "0.npy"
  p.unlink()
  with pytest.raises(FileNotFoundError) as e:
    r.read(0)
  assert str(p) in str(e.value) and "omomo_text_anno_json_data" in str(e.value)
  # Missing window pickle (test split).
  with pytest.raises(FileNotFoundError) as e:
    off.ManipReader(tmp_path, "test").read(0)
  assert "cano_test_diffusion_manip_window_120_joints24.p" in str(e.value)


@pytest.mark.parametrize("patch, field", [
    (lambda w: w[0].__setitem__("motion", np.zeros((T, 60))), "['motion']"),
    (lambda w: w[0].pop("seq_name"), "'seq_name'"),
    (lambda w: w.__setitem__(0, [1, 2]), "[0]"),
])
def test_manip_malformed_window(tmp_path, patch, field):
  _manip(tmp_path)
  path = tmp_path / "processed_data" / "cano_train_diffusion_manip_window_120_joints24.p"
  with open(path, "rb") as f:
    w = pickle.load(f)
  patch(w)
  with open(path, "wb") as f:
    pickle.dump(w, f)
  with pytest.raises(ValueError) as e:
    off.ManipReader(tmp_path, "train").read(0)
  assert str(path) in str(e.value) and field in str(e.value)


def test_manip_bad_object_and_text(tmp_path):
  _manip(tmp_path)
  op = tmp_path / "processed_data" / "object_motion" / "train" / "0.npy"
  np.save(op, np.zeros((T, 4), np.float32))
  with pytest.raises(ValueError) as e:
    off.ManipReader(tmp_path, "train").read(0)
  assert str(op) in str(e.value) and "(T, N, 3)" in str(e.value) and "(46, 4)" in str(e.value)
  np.save(op, np.zeros((T - 1, 4, 3), np.float32))
  with pytest.raises(ValueError, match="same number of frames"):
    off.ManipReader(tmp_path, "train").read(0)
  s = off.ManipReader(tmp_path, "train", truncate_to_shortest=True).read(0)
  assert s.num_frames == T - 1
  np.save(op, np.zeros((T, 4, 3), np.float32))
  tp = tmp_path / "processed_data" / "omomo_text_anno_json_data" / "sub3_largebox_003.json"
  tp.write_text(json.dumps({"other": "x"}))
  with pytest.raises(ValueError) as e:
    off.ManipReader(tmp_path, "train").read(0)
  assert str(tp) in str(e.value) and "sub3_largebox_003" in str(e.value)
  tp.unlink()
  with pytest.raises(FileNotFoundError, match="sub3_largebox_003.json"):
    off.ManipReader(tmp_path, "train").read(0)


def test_manip_joblib_file_without_joblib(tmp_path):
  try:
    import joblib  # noqa: F401
    pytest.skip("joblib is installed: joblib.load reads its own format")
  except ImportError:
    pass
  _manip(tmp_path)
  path = tmp_path / "processed_data" / "cano_train_diffusion_manip_window_120_joints24.p"
  # A pickle referencing joblib's array wrapper, as joblib.dump writes for numpy arrays.
  path.write_bytes(b"\x80\x02cjoblib.numpy_pickle\nNumpyArrayWrapper\n)\x81.")
  with pytest.raises(ValueError) as e:
    off.ManipReader(tmp_path, "train").read(0)
  assert str(path) in str(e.value) and "install joblib" in str(e.value)


# ---------------------------------------------------------------------------
# BEHAVE
# ---------------------------------------------------------------------------
def test_behave_fields_caption_contact(tmp_path):
  j, obj = _behave(tmp_path)
  for split in ("train", "test"):  # one folder for both splits
    (s,) = list(off.BehaveReader(tmp_path, split))
    np.testing.assert_array_equal(s.joints, j)  # no axis change
    np.testing.assert_array_equal(s.objects[0].points, obj)
    assert s.objects[0].name == "backpack" and s.task == "hoi"
    assert s.text == "a person lifts the backpack"  # first caption, part before '#'
  # Contact threshold 0.10 m from the wrists: left within (0.09), right outside (0.11).
  assert s.contact[: T // 2, 0].all() and not s.contact[T // 2:, 0].any()
  assert not s.contact[:, 1].any()
  r = off.BehaveReader(tmp_path, "train", caption_rng=np.random.default_rng(0))
  assert r.captions("Date03_Sub03_backpack_back_25") == ("a person lifts the backpack", "someone picks up a bag")
  assert {r.read("Date03_Sub03_backpack_back_25").text for _ in range(20)} == set(r.captions(
      "Date03_Sub03_backpack_back_25"))
  assert off.BehaveReader(tmp_path, "train", contact=False).read("Date03_Sub03_backpack_back_25").contact is None


def test_behave_malformed_and_missing(tmp_path):
  _behave(tmp_path)
  name = "Date03_Sub03_backpack_back_25"
  jp = tmp_path / "behave_t2m" / "new_joints_local" / f"{name}.npy"
  np.save(jp, _joints())  # (T, 22, 3) instead of (1, T, 22, 3)
  with pytest.raises(ValueError) as e:
    off.BehaveReader(tmp_path, "train").read(name)
  assert str(jp) in str(e.value) and "(1, T, 22, 3)" in str(e.value) and "(46, 22, 3)" in str(e.value)
  jp.write_bytes(b"not an npy file")
  with pytest.raises(ValueError, match="unreadable"):
    off.BehaveReader(tmp_path, "train").read(name)
  jp.unlink()
  with pytest.raises(FileNotFoundError) as e:
    off.BehaveReader(tmp_path, "train").read(name)
  assert str(jp) in str(e.value) and "behave_t2m/object_joints_local" in str(e.value)
  _behave(tmp_path)
  tp = tmp_path / "behave_t2m" / "texts" / f"{name}.txt"
  tp.write_text("\n\n")
  with pytest.raises(ValueError) as e:
    off.BehaveReader(tmp_path, "train").read(name)
  assert str(tp) in str(e.value) and "caption" in str(e.value)
  tp.unlink()
  with pytest.raises(FileNotFoundError, match="texts"):
    off.BehaveReader(tmp_path, "train").read(name)


def test_split_length_check(tmp_path):
  _behave(tmp_path)
  name = "Date03_Sub03_backpack_back_25"
  _write_split(tmp_path, "behave", "train", [(name, T + 2)])
  with pytest.raises(ValueError) as e:
    list(off.BehaveReader(tmp_path, "train"))
  assert f"sequence_length = {T + 2}" in str(e.value) and "check_length=False" in str(e.value)
  assert len(list(off.BehaveReader(tmp_path, "train", check_length=False))) == 1
  assert off.BehaveReader(tmp_path, "train").read(name).num_frames == T  # by name: no check


# ---------------------------------------------------------------------------
# NTU and CHI3D
# ---------------------------------------------------------------------------
def test_ntu_relabel_subject_partner_caption(tmp_path):
  name = "S001C001P001R001A005"
  j1, j2, v1, v2 = _two_person(tmp_path, "ntu", name, joints_count=24)  # extra joints are dropped
  reader = off.NTUReader(tmp_path, "train")
  (s,) = list(reader)
  assert s.task == "hhi" and s.text == "point finger at the other person" and s.objects == () and s.contact is None
  np.testing.assert_allclose(s.joints, j1[:, skeleton.MIRROR], atol=1e-6)  # labels only, no axis change
  np.testing.assert_allclose(s.partner_joints, j2[:, skeleton.MIRROR], atol=1e-6)
  np.testing.assert_array_equal(s.subject_body, v1)
  (h,) = s.humans
  assert h.name == "person2" and s.body_source == "smplx"
  np.testing.assert_array_equal(h.points, v2)
  s2 = off.NTUReader(tmp_path, "train", subject="person2").read(name)
  np.testing.assert_array_equal(s2.joints, s.partner_joints)
  np.testing.assert_array_equal(s2.partner_joints, s.joints)
  np.testing.assert_array_equal(s2.humans[0].points, v1)
  np.testing.assert_array_equal(s2.subject_body, v2)
  assert s2.humans[0].name == "person1"
  assert reader.start_frame(name) == T // 2 - 20
  # gen_ntu.py's inverse: relabel, then negate y.
  back = off.official_prediction_frame("ntu", s.joints)
  np.testing.assert_allclose(back, j1[:, :22] * np.array([1, -1, 1]), atol=1e-6)
  assert off.ntu_caption("S032C001P103R001A026") == "finger-guessing game (playing rock-paper-scissors)"
  assert off.ntu_caption("X_A001") == "punching or slapping other person"
  with pytest.raises(ValueError, match="001..026"):
    off.ntu_caption("S001C001P001R001A050")


def test_ntu_missing_and_mismatch(tmp_path):
  name = "S001C001P001R001A001"
  _two_person(tmp_path, "ntu", name, split="test")
  vp = tmp_path / "ntu" / "test" / "person2_smplx" / f"{name}.npy"
  np.save(vp, np.zeros((T + 3, 12, 3), np.float32))
  with pytest.raises(ValueError) as e:
    off.NTUReader(tmp_path, "test").read(name)
  assert "same number of frames" in str(e.value) and str(vp) in str(e.value)
  assert off.NTUReader(tmp_path, "test", truncate_to_shortest=True).read(name).num_frames == T
  vp.unlink()
  with pytest.raises(FileNotFoundError) as e:
    off.NTUReader(tmp_path, "test").read(name)
  assert str(vp) in str(e.value) and "person1_smplx" in str(e.value)
  jp = tmp_path / "ntu" / "test" / "person1" / f"{name}.npy"
  np.save(jp, np.zeros((T, 21, 3)))
  with pytest.raises(ValueError) as e:
    off.NTUReader(tmp_path, "test").read(name)
  assert str(jp) in str(e.value) and "J >= 22" in str(e.value)
  with pytest.raises(ValueError, match="subject"):
    off.NTUReader(tmp_path, "test", subject="person3")


def test_chi3d_floor_fixes_and_caption(tmp_path):
  name = "s02_Grab12_0"
  j1, j2, v1, v2 = _two_person(tmp_path, "chi3d", name, v_lift=(0.3, 0.5))
  f1, f2 = v1[..., 1].min(), v2[..., 1].min()
  floor = min(f1, f2)
  s = off.Chi3dReader(tmp_path, "train").read(name)  # default: one common floor for everything
  assert s.text == "Grab" and s.task == "hhi"
  down = np.array([0.0, floor, 0.0])
  np.testing.assert_allclose(s.joints, j1[:, skeleton.MIRROR] - down, atol=1e-5)
  np.testing.assert_allclose(s.partner_joints, j2[:, skeleton.MIRROR] - down, atol=1e-5)
  np.testing.assert_allclose(s.subject_body, v1 - down, atol=1e-5)
  np.testing.assert_allclose(s.humans[0].points, v2 - down, atol=1e-5)
  assert min(s.subject_body[..., 1].min(), s.humans[0].points[..., 1].min()) == pytest.approx(0.0, abs=1e-6)
  # Relative geometry between the subject's joints and the partner's body is kept.
  np.testing.assert_allclose(s.humans[0].points - s.joints[:, :1], v2 - j1[:, :1], atol=1e-5)
  o = off.Chi3dReader(tmp_path, "train", floor_fix="official").read(name)  # per person, vertices only
  np.testing.assert_allclose(o.joints, j1[:, skeleton.MIRROR], atol=1e-6)
  np.testing.assert_allclose(o.partner_joints, j2[:, skeleton.MIRROR], atol=1e-6)
  np.testing.assert_allclose(o.subject_body, v1 - np.array([0, f1, 0]), atol=1e-5)
  np.testing.assert_allclose(o.humans[0].points, v2 - np.array([0, f2, 0]), atol=1e-5)
  n = off.Chi3dReader(tmp_path, "train", floor_fix="none").read(name)
  np.testing.assert_array_equal(n.humans[0].points, v2)
  with pytest.raises(ValueError, match="floor_fix"):
    off.Chi3dReader(tmp_path, "train", floor_fix="lowest")
  assert off.chi3d_caption("s04_HoldingHands3_7") == "HoldingHands"
  assert off.official_start_frame("chi3d", T) == T // 2 - 20


# ---------------------------------------------------------------------------
# TRUMANS
# ---------------------------------------------------------------------------
def test_trumans_floor_fix_scene_text_goal_contact(tmp_path):
  name = "scene9_Pick up the cup with the right hand_0"
  j, obj, scene = _trumans(tmp_path, name)
  (s,) = list(off.TrumansReader(tmp_path, "test"))
  assert s.task == "hsi" and s.text == "Pick up the cup with the right hand"
  np.testing.assert_allclose(s.joints, j + np.array([0, 1.0, 0]), atol=1e-6)  # raised by 1 m
  np.testing.assert_array_equal(s.objects[0].points, obj)  # objects not moved (official)
  (sc,) = s.scenes
  assert sc.static and sc.name == "scene"
  np.testing.assert_array_equal(sc.points, scene[0])  # scene not moved
  np.testing.assert_allclose(s.goal, s.joints[-1, 0])
  assert s.contact[:, 1].all() and not s.contact[:, 0].any()  # right wrist next to the raised object point
  so = off.TrumansReader(tmp_path, "test", shift_objects=True).read(name)
  np.testing.assert_allclose(so.objects[0].points, obj + np.array([0, 1.0, 0]), atol=1e-6)
  assert off.TrumansReader(tmp_path, "test").start_frame(name) == 0


def test_trumans_floor_test_is_exact_unless_tolerance(tmp_path):
  name = "scene18_Sit down_0"
  j, _, scene = _trumans(tmp_path, name, scene_min=1e-4, objects=0)
  s = off.TrumansReader(tmp_path, "train").read(name)
  np.testing.assert_array_equal(s.joints, j)  # min != 0 exactly: no shift (official)
  assert s.objects == () and not s.contact.any()
  s = off.TrumansReader(tmp_path, "train", floor_atol=1e-3).read(name)
  np.testing.assert_allclose(s.joints, j + np.array([0, 1.0, 0]), atol=1e-6)
  _trumans(tmp_path, name, scene_min=-0.5)
  np.testing.assert_array_equal(off.TrumansReader(tmp_path, "train").read(name).joints, j)
  # An (N, 3) scene is accepted; (2, N, 3) is not.
  sp = tmp_path / "trumans" / "object" / "scene" / f"{name}.npy"
  np.save(sp, np.zeros((5, 3), np.float32))
  assert off.TrumansReader(tmp_path, "train").read(name).scenes[0].points.shape == (5, 3)
  np.save(sp, np.zeros((2, 5, 3), np.float32))
  with pytest.raises(ValueError) as e:
    off.TrumansReader(tmp_path, "train").read(name)
  assert str(sp) in str(e.value) and "(1, N, 3)" in str(e.value)
  sp.unlink()
  with pytest.raises(FileNotFoundError) as e:
    off.TrumansReader(tmp_path, "train").read(name)
  assert str(sp) in str(e.value) and "trumans/object/scene" in str(e.value)


def test_trumans_nonfinite(tmp_path):
  name = "scene9_Sit down_0"
  _trumans(tmp_path, name)
  op = tmp_path / "trumans" / "object" / "object" / f"{name}.npy"
  bad = np.zeros((T, 2, 3), np.float32)
  bad[3, 1, 2] = np.nan
  np.save(op, bad)
  with pytest.raises(ValueError) as e:
    off.TrumansReader(tmp_path, "train").read(name)
  assert str(op) in str(e.value) and "finite" in str(e.value)


# ---------------------------------------------------------------------------
# Generic entry points and contact
# ---------------------------------------------------------------------------
def test_make_reader_and_read_samples(tmp_path, monkeypatch):
  _manip(tmp_path)
  _behave(tmp_path)
  _two_person(tmp_path, "ntu", "S001C001P001R001A009")
  _two_person(tmp_path, "chi3d", "s03_Hug1_2")
  _trumans(tmp_path)
  monkeypatch.setenv(off.DATA_ROOT_ENV, str(tmp_path))
  tasks = {}
  for cls in off.DATASET_CLASSES:
    r = off.make_reader(cls, split="train")
    assert len(r) == 1 and r.task == off.TASK_OF_DATASET[cls]
    (s,) = list(off.read_samples(cls, split="train"))
    tasks[cls] = s.task
    assert s.validate() is s
  assert tasks == {"manip": "hoi", "behave": "hoi", "ntu": "hhi", "chi3d": "hhi", "trumans": "hsi"}
  (s,) = list(off.read_samples("chi3d", tmp_path, "train", names=["s03_Hug1_2"]))
  assert s.text == "Hug"
  with pytest.raises(ValueError, match="dataset_class"):
    off.make_reader("omomo", tmp_path)
  with pytest.raises(ValueError, match="split"):
    off.make_reader("ntu", tmp_path, "val")
  with pytest.raises(KeyError, match="nope"):
    off.make_reader("ntu", tmp_path).entry("nope")


def test_hand_contact():
  joints = np.zeros((3, 22, 3), np.float32)
  joints[:, 20] = [0.0, 1.0, 0.0]
  joints[:, 21] = [1.0, 1.0, 0.0]
  pts = np.zeros((3, 2, 3), np.float32)
  pts[:, 0] = [0.0, 1.0, 0.099]
  pts[:, 1] = [1.0, 1.0, 0.101]
  c = off.hand_contact(joints, pts)
  assert c.dtype == bool and c.shape == (3, 2)
  assert c[:, 0].all() and not c[:, 1].any()
  assert off.hand_contact(joints, pts, threshold=0.2).all()
  mask = np.array([[True, True], [False, True], [True, True]])
  np.testing.assert_array_equal(off.hand_contact(joints, pts, mask, threshold=0.2)[:, 0], [True, False, True])
  assert not off.hand_contact(joints, np.zeros((3, 0, 3))).any()
  assert off.CONTACT_THRESHOLD_M == 0.10 and off.CONTACT_JOINTS == (20, 21)
  with pytest.raises(ValueError, match="points"):
    off.hand_contact(joints, np.zeros((2, 4, 3)))


def test_expected_layout_and_prediction_frame():
  for cls in off.DATASET_CLASSES:
    assert cls in off.expected_layout(cls).lower()
  j = _joints(num_frames=2)
  np.testing.assert_array_equal(off.official_prediction_frame("trumans", j), j)
  with pytest.raises(ValueError, match="no prediction script"):
    off.official_prediction_frame("behave", j)
  assert len(off.NTU_CAPTIONS) == 26
  assert off.OFFICIAL_REPEATS == {"manip": 1, "behave": 1, "ntu": 3, "chi3d": 3, "trumans": 30}
