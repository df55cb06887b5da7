"""SMPL / SMPL-X loading and the LBS forward pass."""
from __future__ import annotations

import pickle
import sys
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from body_helpers import NUM_BETAS, make_model_dict, numpy_lbs
from uniinter_jax import skeleton as sk
from uniinter_jax.body import smpl


def _inputs(seed=1, scale=0.4):
  rng = np.random.default_rng(seed)
  betas = rng.normal(0.0, 1.0, NUM_BETAS)
  pose = rng.normal(0.0, scale, (sk.NUM_JOINTS, 3))
  transl = rng.normal(0.0, 0.5, 3)
  return betas, pose, transl


@pytest.mark.parametrize("fmt", ["npz", "pkl"])
def test_forward_matches_numpy_lbs(fmt, npz_path, pkl_path, model_dict):
  model = smpl.load_model(npz_path if fmt == "npz" else pkl_path)
  assert model.num_joints == 22 and model.num_vertices == 66 and model.num_betas == NUM_BETAS
  assert model.parents == sk.PARENTS
  betas, pose, transl = _inputs()
  verts, joints = smpl.forward(model, jnp.asarray(betas, jnp.float32), jnp.asarray(pose, jnp.float32),
                               jnp.asarray(transl, jnp.float32))
  ref_v, ref_j = numpy_lbs(model_dict, betas, pose, transl)
  assert verts.shape == (66, 3) and joints.shape == (22, 3) and verts.dtype == jnp.float32
  np.testing.assert_allclose(verts, ref_v, atol=2e-5)
  np.testing.assert_allclose(joints, ref_j, atol=2e-5)
  np.testing.assert_allclose(smpl.forward_joints(model, betas, pose, transl), ref_j, atol=2e-5)


def test_fewer_betas_and_joints_are_zero_padded(npz_path, model_dict):
  model = smpl.load_model(npz_path)
  betas, pose, transl = _inputs()
  pose[15:] = 0.0
  v1, j1 = smpl.forward(model, betas[:3], pose[:15], transl)
  b = betas.copy()
  b[3:] = 0
  ref_v, ref_j = numpy_lbs(model_dict, b, pose, transl)
  np.testing.assert_allclose(v1, ref_v, atol=2e-5)
  np.testing.assert_allclose(j1, ref_j, atol=2e-5)


def test_vmap_and_jit_over_frames(npz_path, model_dict):
  model = smpl.load_model(npz_path)
  betas, _, _ = _inputs()
  rng = np.random.default_rng(5)
  poses = rng.normal(0, 0.4, (3, 22, 3)).astype(np.float32)
  transls = rng.normal(0, 0.5, (3, 3)).astype(np.float32)
  fwd = jax.jit(jax.vmap(smpl.forward, in_axes=(None, None, 0, 0)))
  verts, joints = fwd(model, betas, poses, transls)
  assert verts.shape == (3, 66, 3) and joints.shape == (3, 22, 3)
  v2, j2 = smpl.forward_sequence(model, betas, poses, transls)
  np.testing.assert_allclose(v2, verts, atol=1e-5)
  for t in range(3):
    ref_v, ref_j = numpy_lbs(model_dict, betas, poses[t].astype(np.float64), transls[t].astype(np.float64))
    np.testing.assert_allclose(verts[t], ref_v, atol=2e-5)
    np.testing.assert_allclose(joints[t], ref_j, atol=2e-5)


def test_rodrigues_small_angles_and_grads():
  from scipy.spatial.transform import Rotation
  with jax.enable_x64(True):
    r = np.array([[0.0, 0.0, 0.0], [1e-5, -2e-5, 3e-6], [4e-4, 1e-4, -2e-4], [0.3, -1.2, 2.0]])
    np.testing.assert_allclose(smpl.rodrigues(jnp.asarray(r)), Rotation.from_rotvec(r).as_matrix(), atol=1e-14)
    g = jax.jacfwd(smpl.rodrigues)(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g)))
    # dR/dr_x at 0 is the generator [e_x]_x
    np.testing.assert_allclose(g[:, :, 0], [[0, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-14)


def test_check_grads_wrt_pose(npz_path):
  """At a random pose and at pose = 0 (the small-angle path), with one compiled f."""
  with jax.enable_x64(True):
    model = smpl.load_model(npz_path)
    betas, pose, transl = _inputs(scale=0.3)

    def f(p):
      v, j = smpl.forward(model, jnp.asarray(betas), p, jnp.asarray(transl))
      return jnp.concatenate([v, j])

    f = jax.jit(f)
    for p in (pose, np.zeros_like(pose)):
      check_grads(f, (jnp.asarray(p, jnp.float64),), order=1, modes=["fwd", "rev"], atol=1e-5, rtol=1e-5)
      grads = jax.grad(lambda q: jnp.sum(f(q) ** 2))(jnp.asarray(p, jnp.float64))
      assert np.all(np.isfinite(np.asarray(grads)))


def test_smplx_style_shapedirs_split(tmp_path):
  """SMPL-X files: 300 shape + 100 expression components; posedirs in [P, V*3] layout."""
  rng = np.random.default_rng(0)
  J, V = 55, 30
  parents = list(sk.PARENTS) + [20] * 15 + [21] * 15 + [15, 15, 15]
  d = dict(v_template=rng.normal(size=(V, 3)), shapedirs=rng.normal(size=(V, 3, 400)) * 1e-3,
           posedirs=rng.normal(size=(9 * (J - 1), 3 * V)) * 1e-3,
           J_regressor=np.full((J, V), 1.0 / V), weights=np.full((V, J), 1.0 / J),
           kintree_table=np.stack([np.array(parents), np.arange(J)]), f=np.zeros((1, 3), np.int64))
  np.savez(tmp_path / "SMPLX_TEST.npz", **d)
  m = smpl.load_model(tmp_path / "SMPLX_TEST.npz", num_betas=10, num_expression=5)
  assert m.kind == "smplx" and m.num_betas == 10 and m.num_expression == 5
  np.testing.assert_allclose(m.shapedirs[:, :, 10:], d["shapedirs"][:, :, 300:305], rtol=1e-6)
  assert m.posedirs.shape == (V, 3, 9 * (J - 1))
  expr = np.zeros(5)
  expr[0] = 1.0
  v0, _ = smpl.forward(m, None, jnp.zeros((22, 3)))
  v1, _ = smpl.forward(m, None, jnp.zeros((22, 3)), expression=expr)
  np.testing.assert_allclose(v1 - v0, d["shapedirs"][:, :, 300], atol=1e-6)


# --------------------------------------------------------------------------- errors

@pytest.mark.parametrize("key", ["v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table"])
def test_missing_key_names_path_and_key(tmp_path, key):
  d = make_model_dict()
  del d[key]
  path = tmp_path / "broken.npz"
  np.savez(path, **d)
  with pytest.raises(ValueError, match=key) as e:
    smpl.load_model(path)
  assert str(path) in str(e.value)


def test_bad_shapes_and_files(tmp_path):
  d = make_model_dict()
  d["J_regressor"] = d["J_regressor"][:, :10]
  np.savez(tmp_path / "bad.npz", **d)
  with pytest.raises(ValueError, match="J_regressor"):
    smpl.load_model(tmp_path / "bad.npz")
  with pytest.raises(ValueError, match="path"):
    smpl.load_model(tmp_path / "nothing.npz")
  (tmp_path / "m.obj").write_text("x")
  with pytest.raises(ValueError, match=".npz or .pkl"):
    smpl.load_model(tmp_path / "m.obj")


def test_chumpy_pickle_gives_conversion_help(tmp_path):
  mod = types.ModuleType("chumpy")
  sub = types.ModuleType("chumpy.ch")

  class Ch:
    pass

  Ch.__module__ = "chumpy.ch"
  Ch.__qualname__ = "Ch"
  sub.Ch = Ch
  sys.modules["chumpy"], sys.modules["chumpy.ch"] = mod, sub
  try:
    d = make_model_dict()
    d["v_template"] = Ch()
    with open(tmp_path / "SMPL_CH.pkl", "wb") as fh:
      pickle.dump(d, fh)
  finally:
    del sys.modules["chumpy"], sys.modules["chumpy.ch"]
  with pytest.raises(ValueError, match="chumpy.*npz") as e:
    smpl.load_model(tmp_path / "SMPL_CH.pkl")
  assert "SMPL_CH.pkl" in str(e.value)


def test_forward_shape_errors(npz_path):
  model = smpl.load_model(npz_path)
  betas, pose, transl = _inputs()
  with pytest.raises(ValueError, match="pose"):
    smpl.forward(model, betas, pose[:, :2], transl)
  with pytest.raises(ValueError, match="pose"):
    smpl.forward(model, betas, np.zeros((23, 3)), transl)
  with pytest.raises(ValueError, match="betas"):
    smpl.forward(model, np.zeros(11), pose, transl)
  with pytest.raises(ValueError, match="betas"):
    smpl.forward(model, np.zeros((1, 10)), pose, transl)
  with pytest.raises(ValueError, match="transl"):
    smpl.forward(model, betas, pose, np.zeros(2))
  with pytest.raises(ValueError, match="model"):
    smpl.forward("model", betas, pose, transl)
  with pytest.raises(ValueError, match="num_betas"):
    smpl.load_model(npz_path, num_betas=11)


def test_convert_to_npz_round_trip(tmp_path, pkl_path):
  smpl.convert_to_npz(pkl_path, tmp_path / "converted.npz")
  a, b = smpl.load_model(pkl_path), smpl.load_model(tmp_path / "converted.npz")
  for name in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "faces"):
    np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
  assert a.parents == b.parents
